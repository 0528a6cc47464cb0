"""FAP smoothing: jitter reduction per channel, step lag, untrusted frames, gain/offset/dead-zone."""

import numpy as np
import pytest

from facecore.fap import filter as ff
from facecore.fap.clip import N_FAPS, FapClip


def _motion(F=300, fps=30.0, seed=0):
    """Smooth per-channel motion (slow sinusoids, within range) + white tracking jitter."""
    rng = np.random.default_rng(seed)
    t = np.arange(F) / fps
    nums = [3, 5, 12, 13, 19, 20, 31, 32, 48, 49]
    spans = ff.default_spans(nums)
    clean = np.stack([0.2 * sp * (1 + np.sin(2 * np.pi * rng.uniform(0.2, 0.6) * t + rng.uniform(0, 6)))
                      for sp in spans], axis=1)
    noisy = clean + rng.normal(0, 1, clean.shape) * 0.006 * spans
    return nums, spans, clean, noisy


def test_jitter_reduced_on_every_channel():
    nums, spans, clean, noisy = _motion()
    out = ff.smooth_values(noisy, 30.0, nums)
    before, after = ff.jitter(noisy), ff.jitter(out)
    # moving channels (up to 0.75 range/s): the One-Euro filter opens up, still about 2x less jitter
    assert np.all(after < before / 1.8), (before / after).round(2)
    # the smoothed curve is not jitter-free by going flat: it still follows the motion
    corr = [np.corrcoef(out[:, j], clean[:, j])[0, 1] for j in range(len(nums))]
    assert min(corr) > 0.99


@pytest.mark.parametrize("height", [0.05, 0.1, 0.3])
def test_step_lag_at_most_two_frames(height):
    s = ff.SmoothSettings()
    lags = []
    for seed in range(10):
        clean, noisy = ff.synthetic_step(height=height, seed=seed)
        out = ff.smooth_values(noisy[:, None], 30.0, [3], settings=s)[:, 0]
        lags.append(ff.step_lag(clean, out))
        assert ff.jitter(out[:55]) < ff.jitter(noisy[:55]) / 3
    assert max(lags) <= 2, lags
    # a plain exponential smoother with the same still-part smoothing would lag far more
    clean, noisy = ff.synthetic_step(height=height)
    plain = ff.one_euro(noisy, 30.0, min_cutoff_hz=1.0, beta=0.0)
    assert ff.step_lag(clean, plain) > 2


def test_untrusted_frames_are_interpolated_not_used():
    F = 40
    x = np.linspace(0, 390, F)[:, None]
    bad = x.copy()
    bad[10:15] = 5000.0  # garbage from a lost track
    bad[20, 0] = np.nan
    trusted = np.ones(F, bool)
    trusted[10:15] = False
    out = ff.smooth_values(bad, 30.0, [3], trusted=trusted, settings=ff.SmoothSettings(enabled=False))
    np.testing.assert_allclose(out, x, atol=1e-9)
    # leading untrusted frames hold the first trusted value
    v = ff.interpolate_untrusted(np.arange(6.0)[:, None], np.array([0, 0, 1, 1, 1, 0], bool))
    np.testing.assert_array_equal(v[:, 0], [2, 2, 2, 3, 4, 4])


def test_gain_offset_dead_zone_and_unidirectional_clamp():
    s = ff.SmoothSettings(enabled=False)
    s.set_channel("open_jaw", gain=2.0, offset=10.0, dead_zone=5.0)
    s.set_channel(19, dead_zone=3.0)
    x = np.array([[0.0, -2.0], [14.0, 2.5], [20.0, 10.0], [115.0, -10.0]])
    out = ff.smooth_values(x, 30.0, [3, 19], settings=s)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.0, 10.0, 200.0])  # 2*dz(x-10, 5), clamped >= 0
    np.testing.assert_allclose(out[:, 1], [0.0, 0.0, 7.0, -7.0])


def test_smooth_clip_keeps_mask_and_interpolates_low_confidence():
    nums, spans, clean, noisy = _motion(F=120)
    values = np.zeros((120, N_FAPS))
    mask = np.zeros((120, N_FAPS), bool)
    for j, n in enumerate(nums):
        values[:, n - 1] = noisy[:, j]
        mask[:, n - 1] = True
    conf = np.ones(120)
    conf[50:60] = 0.1
    values[50:60, 2] = 9999.0
    clip = FapClip("t", 30.0, np.arange(120), values, mask, confidence=conf)
    out = ff.smooth_clip(clip)
    assert np.array_equal(out.mask, clip.mask) and np.array_equal(out.confidence, conf)
    assert out.values[50:60, 2].max() < 1024
    assert np.all(ff.jitter(out.values[:, [n - 1 for n in nums]]) < ff.jitter(noisy))
    assert clip.values[50, 2] == 9999.0  # input untouched


def test_settings_parse():
    assert not ff.SmoothSettings.parse("off").enabled
    s = ff.SmoothSettings.parse("min_cutoff=0.7, beta=4")
    assert s.min_cutoff_hz == 0.7 and s.beta == 4 and s.enabled
    for bad in ("beta", "speed=3", "beta=x", "min_cutoff=0"):
        with pytest.raises(ValueError):
            ff.SmoothSettings.parse(bad)

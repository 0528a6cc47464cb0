"""The OpenCV FAP plot: curves drawn where the data are, low-confidence stretches shaded, edge cases."""

import numpy as np
import pytest

from facecore.fap import plot
from facecore.fap.clip import N_FAPS, FapClip


def _clip(F=200, low=(80, 120)):
    t = np.arange(F)
    v = np.zeros((F, N_FAPS))
    v[:, 2] = 500 * np.exp(-0.5 * ((t - 50) / 8.0) ** 2)  # a jaw opening at frame 50
    v[:, 18] = 1000 * (np.abs(t - 150) < 3)  # a blink at frame 150
    v[:, 48] = 0.2 / 1e-5 * np.sin(t / 30.0)  # head yaw, AU
    m = np.zeros((F, N_FAPS), bool)
    m[:, [2, 4, 11, 12, 18, 19, 30, 31, 34, 35, 47, 48, 49]] = True
    c = np.ones(F)
    c[low[0]:low[1]] = 0.0
    return FapClip("t", 25.0, t, v, m, confidence=c)


def test_plot_shades_low_confidence_and_draws_the_curves(tmp_path):
    img = plot.render(_clip())
    H, W = img.shape[:2]
    assert W == 1600 and H > 900
    shade = np.all(img == plot.SHADE, axis=2)
    cols = np.flatnonzero(shade.any(axis=0))
    # frames 80..119 of 0..199 map to x = 90 + t / 199 * (1600 - 90 - 230)
    x0, x1 = 90 + 79.5 / 199 * 1280, 90 + 119.5 / 199 * 1280
    assert abs(cols.min() - x0) <= 2 and abs(cols.max() - x1) <= 2
    # the jaw curve (first colour) peaks near frame 50 in the first panel
    blue = np.all(np.abs(img.astype(int) - plot.COLOURS[0]) < 30, axis=2)
    top_panel = blue[50:240, 90:1370]
    ys, xs = np.nonzero(top_panel)
    x_peak = xs[np.argmin(ys)] + 90
    assert abs(x_peak - (90 + 50 / 199 * 1280)) < 12
    p = plot.save(_clip(), tmp_path / "c.png")
    assert p.stat().st_size > 10000


@pytest.mark.parametrize("F", [1, 2])
def test_plot_tiny_and_empty_clips(F):
    clip = FapClip("t", 30.0, np.arange(F), np.zeros((F, N_FAPS)), np.zeros((F, N_FAPS), bool))
    assert plot.render(clip).shape[1] == 1600
    c = _clip(F=F, low=(0, F))
    assert plot.render(c).shape[1] == 1600


def test_plot_bad_path(tmp_path):
    with pytest.raises(OSError, match="could not write"):
        plot.save(_clip(), tmp_path / "c.unknownext")

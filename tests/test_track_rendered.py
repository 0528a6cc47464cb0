"""The tracker on clips rendered from the head model with known head pose and expression (issue 5, rendered
ground truth), against per-frame landmarks + PnP.

Clips: ``groundtruth.rendered_clips.motion(96, seed)`` (yaw +-25, pitch +-10, roll +-6 deg; a jaw opening, a blink, a
smile) rendered with Cycles (``groundtruth.render_cycles``: painted skin texture, brows, lashes, iris/pupil eyes, key/fill/
rim light) in a subprocess (cached by content hash under ``facecore.paths.cache_dir("renders")``; a clip not
cached is rendered first, which is slow). Identities: ``groundtruth.heldout.heldout_identity(seed)`` (seeds 201-203), made only of identity
targets held out of the tracker's identity basis (``tests/test_heldout.py`` checks they lie outside it).

The levels reached are printed per seed (``pytest -s``; rotation error median / p95 for the tracker and for
per-frame landmarks + PnP, pitch bias and pitch gain (least-squares slope of the tracked on the true pitch), FAP
and expression trajectory correlations). The thresholds below are those levels with a margin (the p95 of a clip
moves with the tracker's RANSAC seed). The targets are asserted as non-strict xfail so that reaching them shows
up: issue 12 item 6 (p95 < 5 deg on every clip; beating per-frame PnP is asserted above), and the earlier issue 5
targets (median < 2 deg, every FAP/expression trajectory r > 0.8).
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
SEEDS = (201, 202, 203)
N = 96


RENDERER = "cycles"  # groundtruth.render_cycles: painted skin, brows, lashes, iris/pupil eyes, 3-point light
IDENTITY = "heldout"  # groundtruth.heldout.heldout_identity(seed): identity targets held out of the tracker's basis


@pytest.fixture(scope="module")
def runs():
    from groundtruth import fap_truth
    from groundtruth import rendered_clips as C

    out = {}
    for seed in SEEDS:
        rot, arkit = C.motion(N, seed)
        try:
            clip = C.render_clip(seed, rot, arkit, renderer=RENDERER, identity=IDENTITY) \
                if _cached(C, seed, rot, arkit) else None
        except FileNotFoundError:
            clip = None
        if clip is None:
            r = subprocess.run([sys.executable, "-m", "groundtruth.rendered_clips", str(seed), str(N), "--renderer", RENDERER,
                                "--identity", IDENTITY], cwd=ROOT, capture_output=True, text=True, timeout=900)
            assert r.returncode == 0, r.stderr[-2000:]
            clip = C.render_clip(seed, rot, arkit, renderer=RENDERER, identity=IDENTITY)
        est, exp, names = C.track_clip(clip)
        base = C.pnp_baseline(clip)
        out[seed] = dict(clip=clip, err=C.rotation_errors(est, clip.rot_deg),
                         err_pnp=C.rotation_errors(base, clip.rot_deg), est=est, exp=exp, names=names,
                         corr=C.expression_correlations(exp, names, clip.arkit),
                         fap=fap_truth.correlations(exp, names, clip.arkit))
        e = out[seed]
        print(f"seed {seed}: rotation error median {np.nanmedian(e['err']):.2f} p95 {np.nanpercentile(e['err'], 95):.2f}"
              f" deg (PnP baseline {np.nanmedian(e['err_pnp']):.2f} / {np.nanpercentile(e['err_pnp'], 95):.2f});"
              f" pitch bias {np.nanmean(est[:, 0] - clip.rot_deg[:, 0]):+.2f} deg, gain {_gain(est[:, 0], clip.rot_deg[:, 0]):.2f};"
              " correlations "
              + ", ".join(f"{k} {v:.2f}" for k, v in e["corr"].items())
              + "; FAPs " + ", ".join(f"{k} {v:.2f}" for k, v in e["fap"].items()))
    return out


def _gain(est, true):
    """Least-squares slope of ``est`` on ``true`` (finite frames): 1 = the tracked angle follows the true one's range."""
    ok = np.isfinite(est) & np.isfinite(true)
    return float(np.polyfit(true[ok], est[ok], 1)[0])


def _cached(C, seed, rot, arkit):
    return (C.clip_dir(seed, rot, arkit, RENDERER, IDENTITY) / "meta.json").exists()


def test_rendered_clips_rotation(runs):
    for seed, e in runs.items():
        assert np.isfinite(e["err"]).mean() >= 0.95, f"seed {seed}: tracker lost frames"
        assert np.nanmedian(e["err"]) < 4.0, f"seed {seed}"
        assert np.nanpercentile(e["err"], 95) < 6.5, f"seed {seed}"
        dyaw = e["est"][:, 1] - e["clip"].rot_deg[:, 1]
        assert np.nanmean(np.abs(dyaw)) < 2.0, f"seed {seed}"


def test_rendered_clips_beat_per_frame_pnp(runs):
    # p95 on every clip; the median over all clips' frames (one clip alone can tie with PnP on the median)
    for seed, e in runs.items():
        assert np.nanpercentile(e["err"], 95) < np.nanpercentile(e["err_pnp"], 95), f"seed {seed}"
    err = np.concatenate([e["err"] for e in runs.values()])
    err_pnp = np.concatenate([e["err_pnp"] for e in runs.values()])
    assert np.nanmedian(err) < 0.8 * np.nanmedian(err_pnp)


def test_rendered_clips_fap_trajectories(runs):
    for seed, e in runs.items():
        f = e["fap"]
        assert f["open_jaw"] > 0.5, f"seed {seed}: {f}"
        # a symmetric smile: both mouth corners rise (FAPs 59/60)
        assert min(f["raise_l_cornerlip_o"], f["raise_r_cornerlip_o"]) > 0.5, f"seed {seed}: {f}"
        # the blink: both upper eyelids close (FAPs 19/20)
        assert min(f["close_t_l_eyelid"], f["close_t_r_eyelid"]) > 0.7, f"seed {seed}: {f}"


def test_rendered_clips_blinks_follow_each_eye(runs):
    # the tracked blink of each eye against the rendered one (the lid stage, facecore.track.lids)
    for seed, e in runs.items():
        for n in ("eyeBlinkLeft", "eyeBlinkRight"):
            assert e["corr"][n] > 0.9, f"seed {seed}: {n} r {e['corr'][n]:.2f}"


@pytest.mark.xfail(strict=False, reason="issue 12 item 3: a rendered closed eye (blink 1) is tracked about half closed: "
                                        "the model's eyeBlink unit carries the lids past contact (the rendered truth's "
                                        "lid gap turns negative), which no landmark gap can show, so a closed eye reads "
                                        "at most the unit's contact value; and at a rendered closed eye the landmark "
                                        "cascade leaves the lid points apart (the lash lines)")
def test_rendered_clips_closed_eye_reaches_08(runs):
    for seed, e in runs.items():
        for n in ("eyeBlinkLeft", "eyeBlinkRight"):
            closed = e["clip"].arkit[n] >= 0.99
            assert closed.any(), f"seed {seed}: the clip never closes {n}"
            assert np.nanmax(e["exp"][closed, e["names"].index(n)]) >= 0.8, f"seed {seed}: {n}"


@pytest.mark.xfail(strict=False, reason="issue 12 item 6: seed 202 above p95 5 deg (pitch offset and a pitch gain below "
                                        "1 while the head is pitched down and turned in the first second)")
def test_rendered_clips_p95_acceptance(runs):
    for seed, e in runs.items():
        assert np.nanpercentile(e["err"], 95) < 5.0, f"seed {seed}"


@pytest.mark.xfail(strict=False, reason="issue 5 targets not reached on every clip (median > 2 deg on 202, mouth-corner stretch FAPs)")
def test_rendered_clips_issue_targets(runs):
    for seed, e in runs.items():
        assert np.nanmedian(e["err"]) < 2.0 and np.nanpercentile(e["err"], 95) < 5.0
        assert np.nanmedian(e["err"]) < np.nanmedian(e["err_pnp"])
        assert all(v > 0.8 for v in e["fap"].values())

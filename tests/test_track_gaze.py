"""The gaze stage (facecore.track.gaze): eyeball yaw/pitch from the iris between the lids, against known gaze.

* A drawn eye (fast): the model's lid landmarks projected at a frontal pose outline a white eye on skin, a dark
  iris disc drawn where the model's eyeball puts the iris centre for a known gaze (clipped to the eye opening);
  the stage recovers yaw and pitch, with the signs of FAPs 23-26, and flags a closed eye.
* A rendered clip (slow): ``groundtruth.gaze_clips`` renders the held-out performer (Cycles) with the iris turned
  on the eyeball by a known gaze per frame (yaw +-22, pitch +-12 deg) while the head moves, and one blink. The
  stage on the true landmarks and pose, the whole tracker, and the FAP stage's FAPs 23-26 / ARKit eyeLook* are
  compared with the truth (printed with ``pytest -s``). The thresholds are the levels reached with a margin.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from facecore import model as hm
from facecore.track import gaze as G
from facecore.track.camera import Camera
from facecore.track.pose import R0

ROOT = Path(__file__).resolve().parent.parent


def _drawn_eye(yaw_deg: float, pitch_deg: float, closed: bool = False):
    """A 640x480 picture of the model's eyes at a frontal pose 450 mm away, irises at the given gaze; returns
    (gray, landmarks (68, 2), R, T, camera, stage)."""
    m = hm.load("tracking")
    cam = Camera.for_image(640, 480)
    R, T = R0, np.array([0.0, 0.0, 450.0])
    lm = np.full((68, 2), np.nan)
    lm3 = m.landmarks_3d()
    lm[36:48] = cam.project_head(R, T, lm3[36:48])
    if closed:  # lids together on the corner line
        for c0, c1, rows in ((36, 39, (37, 38, 40, 41)), (42, 45, (43, 44, 46, 47))):
            for r in rows:
                t = np.dot(lm[r] - lm[c0], lm[c1] - lm[c0]) / np.sum((lm[c1] - lm[c0]) ** 2)
                lm[r] = lm[c0] + t * (lm[c1] - lm[c0])
    img = np.full((480, 640), 150, np.uint8)
    stage = G.GazeStage(m.eye_centres, m.pupils)
    g = G.directions(np.radians(yaw_deg), np.radians(pitch_deg))
    for e, rows in enumerate(G.EYE_ROWS):
        eye = np.zeros_like(img)
        cv2.fillPoly(eye, [np.round(lm[list(rows)] * 16).astype(np.int32)], 255, shift=4)
        c = stage.centres[e]
        ctr = cam.project_head(R, T, (c + stage.radii[e] * g)[None])[0]
        r_px = cam.focal_px * stage.radii[e] * np.sin(G.IRIS_HALF_ANGLE) / T[2]
        iris = np.zeros_like(img)
        cv2.circle(iris, tuple(np.round(ctr * 16).astype(int)), int(round(r_px * 16)), 255, -1, shift=4)
        img[eye > 0] = 215
        img[(eye > 0) & (iris > 0)] = 45
    return img, lm, R, T, cam, stage


@pytest.mark.parametrize("yaw, pitch", [(0.0, 0.0), (20.0, 0.0), (-20.0, 5.0), (10.0, 12.0), (-8.0, -10.0)])
def test_drawn_eye_gaze_is_recovered(yaw, pitch):
    img, lm, R, T, cam, stage = _drawn_eye(yaw, pitch)
    a, conf = stage.estimate(img, lm, R, T, cam)
    err = np.degrees(a) - [yaw, pitch]
    assert (conf > 0.5).all()
    assert np.abs(err).max() < 4.0, (np.degrees(a), err)


def test_closed_or_missing_eye_is_flagged_not_guessed():
    img, lm, R, T, cam, stage = _drawn_eye(10.0, 0.0, closed=True)
    a, conf = stage.estimate(img, lm, R, T, cam)
    assert np.isnan(a).all() and (conf == 0).all()
    img, lm, R, T, cam, stage = _drawn_eye(10.0, 0.0)
    lm[36] = np.nan  # one eye's corner unknown: that eye only is flagged
    a, conf = stage.estimate(img, lm, R, T, cam)
    assert np.isnan(a[1]).all() and conf[1] == 0 and np.isfinite(a[0]).all() and conf[0] > 0.5
    a, conf = stage.estimate(np.full_like(img, 120), lm, R, T, cam)  # a blank picture: nothing to see
    assert np.isnan(a).all() and (conf == 0).all()


# ------------------------------------------------------------------------------------------- rendered clip
SEED, N = 201, 72


@pytest.fixture(scope="module")
def gaze_run():
    from groundtruth import gaze_clips as GC
    from groundtruth import rendered_clips as C

    rot, gaze, arkit = GC.gaze_motion(N, SEED)
    if not (GC.gaze_clip_dir(SEED, rot, gaze, arkit) / "meta.json").exists():
        r = subprocess.run([sys.executable, "-m", "groundtruth.gaze_clips", str(SEED), str(N)], cwd=ROOT,
                           capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
    clip = GC.render_gaze_clip(SEED, rot, gaze, arkit)
    return clip, gaze, arkit, C


def _stats(est_deg, true_deg, ok):
    e = est_deg[ok] - true_deg[ok]
    return float(np.median(np.abs(e))), float(np.corrcoef(est_deg[ok], true_deg[ok])[0, 1])


@pytest.mark.slow
def test_rendered_gaze(gaze_run):
    from facecore.fap import arkit as fa
    from facecore.fap.estimate import EstimateOptions, estimate
    from facecore.model import barycentric
    from facecore.track.trackfile import Track
    from facecore.track.tracker import Tracker, TrackerConfig

    clip, gaze, arkit, C = gaze_run
    m, mf = hm.load("tracking"), hm.load()
    cam = Camera.for_image(*C.SIZE, focal_px=clip.focal_px)
    stage = G.GazeStage(m.eye_centres, m.pupils)
    # the true eye shift of the performer: its eye landmarks' mean offset from the mean head's (the rule the
    # tracker applies to its fitted identity)
    V = C.identity_vertices(SEED, "heldout")
    shift = np.array([(barycentric(V, mf.lm_vertices[list(r)], mf.lm_bary[list(r)])
                       - barycentric(mf.mean, mf.lm_vertices[list(r)], mf.lm_bary[list(r)])).mean(0)
                      for r in G.EYE_ROWS])
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in clip.images]
    est = np.array([np.degrees(stage.estimate(g, clip.lm2d[i], clip.R[i], clip.T[i], cam, shift)[0])
                    for i, g in enumerate(grays)])
    blink = arkit["eyeBlinkLeft"]
    open_ = blink < 0.3
    closed = blink > 0.8
    assert closed.any() and np.isnan(est[closed]).all(), "a closed eye must be flagged"
    # the tracker end to end, then the FAP stage
    tr = Tracker(*C.SIZE, config=TrackerConfig(focal_px=clip.focal_px))
    res = [tr.process(im, index=i, time=i / 24.0) for i, im in enumerate(clip.images)]
    tracked = np.degrees(np.array([r.gaze for r in res]))
    assert np.isnan(tracked[closed]).all()
    rows = {}
    for e, side in enumerate(("left", "right")):
        for k, name in enumerate(("yaw", "pitch")):
            ok = open_ & np.isfinite(est[:, e, k])
            okt = open_ & np.isfinite(tracked[:, e, k])
            rows[side, name] = (ok.mean(), *_stats(est[:, e, k], gaze[:, k], ok), okt.mean(),
                                *_stats(tracked[:, e, k], gaze[:, k], okt))
            print(f"{side} {name}: stage on true landmarks: measured {rows[side, name][0]:.2f}, median |err| "
                  f"{rows[side, name][1]:.1f} deg, r {rows[side, name][2]:.2f}; tracker: measured "
                  f"{rows[side, name][3]:.2f}, median |err| {rows[side, name][4]:.1f} deg, r {rows[side, name][5]:.2f}")
    for side in ("left", "right"):
        y, p = rows[side, "yaw"], rows[side, "pitch"]
        assert y[0] > 0.9 and y[1] < 5.0 and y[2] > 0.95, (side, y)
        assert p[1] < 8.0 and p[2] > 0.6, (side, p)
        assert y[3] > 0.9 and y[4] < 6.0 and y[5] > 0.9, (side, y)
        assert p[4] < 9.0 and p[5] > 0.35, (side, p)
    # FAPs 23-26 and the ARKit eyeLook* keys by the rule of facecore.fap.arkit
    from facecore.track import driver
    from facecore.track.trackfile import columns

    rows_ = [driver.frame_values(r) for r in res]
    arrays = {k: np.array([row[k] for row in rows_], dt).reshape((len(rows_),) + shape)
              for k, (shape, dt) in columns(tr.model.k_exp).items()}
    track = Track(**driver._header("gaze", 24.0, *C.SIZE, tr), identity=np.asarray(tr.identity, np.float32),
                  meta={}, **arrays)
    fap, _ = estimate(track, options=EstimateOptions(arkit=True, neutral="first"))
    assert fap.mask[:, 22:26].all()
    yaw_l = np.degrees(fap.values[:, 22] * 1e-5)
    r_fap = float(np.corrcoef(yaw_l[open_], gaze[open_, 0])[0, 1])
    look = fap.arkit[:, fa.NAMES.index("eyeLookOutLeft")] - fap.arkit[:, fa.NAMES.index("eyeLookInLeft")]
    r_look = float(np.corrcoef(look[open_], gaze[open_, 0])[0, 1])
    print(f"FAP 23 (yaw_l_eyeball) r {r_fap:.2f}; eyeLookOutLeft - eyeLookInLeft vs true yaw r {r_look:.2f}")
    assert r_fap > 0.9 and r_look > 0.85


def test_eyeball_faps_are_relative_to_the_resting_gaze():
    """FAPs 23-26 (AU) from a track's gaze: each angle less its median over the named rows (all measured rows
    when none is named), NaN where the eye was not measured or the frame is not trusted; an eye never measured
    gives no FAPs."""
    from types import SimpleNamespace

    from facecore.fap.estimate import eyeball_au

    F = 9
    g = np.zeros((F, 2, 2))
    g[:, 0, 0] = 0.1 + 0.05 * np.arange(F)  # left yaw: a rest of 0.1 rad plus a sweep
    g[:, 0, 1] = -0.2  # left pitch: constant
    c = np.zeros((F, 2))
    c[:, 0] = 0.9
    c[4, 0] = 0.0  # not measured there
    g[:, 1] = np.nan  # the right eye is never measured
    track = SimpleNamespace(gaze=g, gaze_confidence=c, n_frames=F)
    trusted = np.ones(F, bool)
    trusted[7] = False
    faps, v = eyeball_au(track, trusted, neutral_rows=[0, 1])
    assert faps == [23, 25]
    ok = np.array([i not in (4, 7) for i in range(F)])
    assert np.isnan(v[~ok]).all()
    assert np.allclose(v[ok, 0], (g[ok, 0, 0] - 0.125) / 1e-5) and np.allclose(v[ok, 1], 0.0)
    _, v_all = eyeball_au(track, trusted)
    assert np.isclose(np.nanmedian(v_all[:, 0]), 0.0)
    assert eyeball_au(SimpleNamespace(gaze=None, gaze_confidence=None, n_frames=F), trusted)[0] == []


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="on the demo clip (Workbench render, eyes fixed in the head) the measured yaw "
                   "follows the head yaw even when the stage is given the true pose, eyeball centre, lid outline "
                   "and iris size: the stage's picture of an eye (a uniform dark iris cap between the lids) does "
                   "not describe this render's low-contrast iris, dark pupil and lid shadows, and no flag catches it")
def test_demo_clip_gaze_is_ahead_or_flagged():
    """The demo clip (``facecore demo``'s default input) shows the project's head with its eyes fixed in the head:
    the true gaze is 0 on every frame. Tracked end to end, each eye's measured yaw and pitch stay near 0 (median
    and 90th percentile of |angle| over the measured open-eye frames), or the frame is flagged; the open, nearly
    frontal frames (head yaw within 5 deg) are measured, as they are on the rendered gaze clip."""
    import json

    from facecore.cli.demo import DEFAULT_CLIP
    from facecore.track.tracker import Tracker, TrackerConfig

    truth = json.loads(DEFAULT_CLIP.with_suffix(".json").read_text())
    cap = cv2.VideoCapture(str(DEFAULT_CLIP))
    images = []
    while True:
        ok, im = cap.read()
        if not ok:
            break
        images.append(im)
    assert len(images) == truth["frames"]
    tr = Tracker(*truth["size"], config=TrackerConfig(focal_px=truth["focal_px"]))
    res = [tr.process(im, index=i, time=i / truth["fps"]) for i, im in enumerate(images)]
    g = np.degrees(np.array([r.gaze for r in res]))
    head_yaw = np.asarray(truth["rotation_deg"], float)[:, 1]
    open_ = np.maximum(np.asarray(truth["arkit"]["eyeBlinkLeft"]), np.asarray(truth["arkit"]["eyeBlinkRight"])) < 0.3
    tracked = np.array([r.status != "lost" for r in res])
    frontal = open_ & tracked & (np.abs(head_yaw) <= 5.0)
    assert frontal.sum() >= 5
    rows = []
    for e, side in enumerate(("left", "right")):
        assert np.isfinite(g[frontal, e]).all(), f"{side} eye not measured on open frontal frames"
        for k, name in enumerate(("yaw", "pitch")):
            m = open_ & np.isfinite(g[:, e, k])
            a = np.abs(g[m, e, k])
            rows.append((side, name, float(np.median(a)), float(np.percentile(a, 90))))
            print(f"demo clip {side} {name}: measured {m.mean():.2f}, median |angle| {rows[-1][2]:.1f} deg, p90 "
                  f"{rows[-1][3]:.1f} deg (true 0), r with head yaw {np.corrcoef(g[m, e, k], head_yaw[m])[0, 1]:.2f}")
    assert all(med < 5.0 and p90 < 10.0 for _, _, med, p90 in rows), rows

"""The lid stage (facecore.track.lids) on projections of the head model with known lid units."""

import numpy as np
import pytest

from facecore import model as hm
from facecore.track.camera import Camera
from facecore.track.deformable import DeformableModel, SurfacePoints
from facecore.track.lids import EYES, UNITS, LidStage
from facecore.track.pose import euler_to_matrix


@pytest.fixture(scope="module")
def setup():
    dm = DeformableModel.from_head_model(hm.load(resolution="tracking"))
    pts = SurfacePoints(dm.lm_tri, dm.lm_bary)
    cam = Camera.for_image(640, 480, focal_px=600.0)
    return dm, pts, LidStage(dm, pts), cam


def _observe(dm, pts, cam, a, R, T):
    return cam.project_head(R, T, pts.eval(dm.shape(a_exp=a)))


def _k(dm, name):
    return dm.exp_names.index(name)


@pytest.mark.parametrize("angles,blink,wide", [((0, 0, 0), (0.7, 0.0), (0.0, 0.0)),
                                               ((8, -20, 5), (0.3, 0.9), (0.0, 0.0)),
                                               ((-6, 15, -4), (0.0, 0.0), (0.5, 0.2))])
def test_lid_units_are_recovered_from_the_lid_gap(setup, angles, blink, wide):
    dm, pts, stage, cam = setup
    R, T = euler_to_matrix(np.array(angles, float)), np.array([10.0, -5.0, 550.0])
    truth = np.zeros(dm.k_exp)
    truth[_k(dm, "jawOpen")] = 0.4  # other units held as given
    truth[_k(dm, "browInnerUp")] = 0.3
    for e, (kb, kw) in enumerate(UNITS):
        truth[_k(dm, kb)], truth[_k(dm, kw)] = blink[e], wide[e]
    uv = _observe(dm, pts, cam, truth, R, T)
    start = truth.copy()
    for kb, kw in UNITS:  # the fit's lids: wrong both ways
        start[_k(dm, kb)], start[_k(dm, kw)] = 0.1, 0.1
    out = stage.solve(start, dm.neutral(), R, T, cam, uv, np.ones(68, bool))
    for e, (kb, kw) in enumerate(UNITS):
        assert out[_k(dm, kb)] == pytest.approx(blink[e], abs=0.03), (kb, out[_k(dm, kb)])
        assert out[_k(dm, kw)] == pytest.approx(wide[e], abs=0.03), (kw, out[_k(dm, kw)])
    lid_units = {_k(dm, n) for pair in UNITS for n in pair}
    others = [k for k in range(dm.k_exp) if k not in lid_units]
    assert np.array_equal(out[others], start[others])


def test_a_shift_of_the_whole_eye_does_not_change_its_opening(setup):
    # the gap is a difference of two points of one eye: an eye located a few pixels off (pose, brows) reads the same
    dm, pts, stage, cam = setup
    R, T = euler_to_matrix(np.array([5.0, 10.0, 0.0])), np.array([0.0, 0.0, 600.0])
    truth = np.zeros(dm.k_exp)
    truth[_k(dm, "eyeBlinkLeft")] = 0.6
    uv = _observe(dm, pts, cam, truth, R, T)
    a = stage.solve(np.zeros(dm.k_exp), dm.neutral(), R, T, cam, uv, np.ones(68, bool))
    for (c0, c1), _ in EYES:
        uv[c0:c1 + 3] += np.array([2.5, -3.0])  # all six points of each eye
    b = stage.solve(np.zeros(dm.k_exp), dm.neutral(), R, T, cam, uv, np.ones(68, bool))
    assert a[_k(dm, "eyeBlinkLeft")] == pytest.approx(0.6, abs=0.03)
    np.testing.assert_allclose(a, b, atol=1e-9)


def _both_eyes_at(dm, pts, cam, blink):
    """A frontal head at 600 mm with both eyes at ``blink``: ``(R, T, uv)`` of its 68 landmarks."""
    R, T = euler_to_matrix(np.zeros(3)), np.array([0.0, 0.0, 600.0])
    truth = np.zeros(dm.k_exp)
    truth[_k(dm, "eyeBlinkRight")] = truth[_k(dm, "eyeBlinkLeft")] = blink
    return R, T, _observe(dm, pts, cam, truth, R, T)


def test_an_eye_with_a_point_outside_the_picture_keeps_the_fit(setup):
    dm, pts, stage, cam = setup
    R, T, uv = _both_eyes_at(dm, pts, cam, 0.8)
    valid = np.ones(68, bool)
    valid[38] = False  # an upper lid point of dlib's 36-41 eye (the face's right)
    start = np.zeros(dm.k_exp)
    start[_k(dm, "eyeBlinkRight")] = 0.25
    out = stage.solve(start, dm.neutral(), R, T, cam, uv, valid)
    assert out[_k(dm, "eyeBlinkRight")] == 0.25
    assert out[_k(dm, "eyeBlinkLeft")] == pytest.approx(0.8, abs=0.03)


class _Shift:
    """A predictor whose second run moves the given landmark rows by ``d`` pixels (and leaves the rest)."""

    def __init__(self, rows, d):
        self.rows, self.d = list(rows), np.asarray(d, float)

    def predict_from_shape(self, gray, shape, mode="subpixel", first_stage=0):
        out = np.array(shape, float)
        out[self.rows] += self.d
        return out


def test_a_second_run_that_leaves_the_eye_keeps_the_fitted_lids(setup):
    # the second cascade run takes dlib's 36-41 eye half an eye width up (the whole eye: corners too): that eye is
    # left as fitted, the other one is re-solved from its lids
    dm, pts, stage, cam = setup
    R, T, uv = _both_eyes_at(dm, pts, cam, 0.8)
    width = np.linalg.norm(uv[39] - uv[36])
    gray = np.zeros((480, 640), np.uint8)
    lids = LidStage.relocate(_Shift(range(36, 42), [0.0, -0.5 * width]), gray, uv)
    assert np.isnan(lids[36:42]).all() and np.array_equal(lids[42:48], uv[42:48])
    start = np.zeros(dm.k_exp)
    start[_k(dm, "eyeBlinkRight")] = start[_k(dm, "eyeBlinkLeft")] = 0.25
    out = stage.solve(start, dm.neutral(), R, T, cam, lids, np.ones(68, bool))
    assert out[_k(dm, "eyeBlinkRight")] == 0.25 and out[_k(dm, "eyeWideRight")] == 0.0
    assert out[_k(dm, "eyeBlinkLeft")] == pytest.approx(0.8, abs=0.03)
    # a run that moves only the lids (an eye closing) is used as it is
    moved = LidStage.relocate(_Shift([37, 38], [0.0, 0.3 * width]), gray, uv)
    assert np.array_equal(moved[37:39], uv[37:39] + [0.0, 0.3 * width]) and np.isfinite(moved).all()


@pytest.mark.slow
def test_each_eye_follows_the_demo_clips_blink():
    """The embedded demo clip (rendered, with ground truth; ``facecore demo``'s track settings): each eye's reported
    blink follows the rendered blink, and the closed eye is not read as a wide-open one (the second cascade run took
    the closed eyes up towards the brows with the lids apart, which gave eyeWide 1 and eyeBlink 0 there)."""
    import argparse
    import json

    from facecore.cli import demo
    from facecore.cli import track as cli_track
    from facecore.track.driver import track_video

    truth = json.loads(demo.DEFAULT_CLIP.with_suffix(".json").read_text())
    p = argparse.ArgumentParser()
    cli_track.add_arguments(p)
    args = p.parse_args([str(demo.DEFAULT_CLIP), "-o", "unused.npz", *demo._track_args(truth["focal_px"], None)])
    track = track_video(demo.DEFAULT_CLIP, config=cli_track.config_from_args(args))
    acc = demo._accuracy(track, truth)
    assert acc["frames_tracked"] >= 115, acc
    names = list(track.expression_names)
    for eye in ("Left", "Right"):
        assert acc[f"eyeBlink{eye}_correlation"] > 0.85, acc
        closed = np.asarray(truth["arkit"][f"eyeBlink{eye}"]) >= 0.9
        wide = np.asarray(track.expression[:, names.index(f"eyeWide{eye}")], float)[closed]
        assert np.all(wide < 0.5), (eye, wide)

"""Fidelity on real performers (issue 12): the acceptance targets of ``bench/bench_fidelity.py``, per clip x metric.

The metric functions are checked on synthetic data with known answers (fast). The slow part runs facecore with the
defaults on cap12, cap13 and carphone (tracks cached by facecore's source hash) and both real-face peers in
``.venv-peers`` (``make peers``, which ``make test`` builds; outputs cached by clip hash) and asserts every target.
Targets not met yet are marked xfail (strict=False) one by one, so the report shows exactly which pass.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import fidelity  # noqa: E402


# ---------------------------------------------------------------------------------------------- metrics, synthetic
def _rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = (-s, s) if axis != 1 else (s, -s)
    return R


def test_euler_reads_the_composition_it_documents():
    H = _rot(2, 7.0) @ _rot(1, -12.0) @ _rot(0, 20.0)  # Rz(roll) Ry(yaw) Rx(pitch)
    np.testing.assert_allclose(fidelity.euler(H[None])[0], [20.0, -12.0, 7.0], atol=1e-9)


def test_offset_recovers_a_constant_head_frame_rotation():
    rng = np.random.default_rng(3)
    Ha = np.stack([_rot(0, p) @ _rot(1, y) @ _rot(2, r) for p, y, r in rng.uniform(-20, 20, (200, 3))])
    Q = _rot(0, 9.0) @ _rot(1, 2.0)
    noise = np.stack([_rot(0, e[0]) @ _rot(1, e[1]) for e in rng.normal(0, 0.5, (200, 2))])
    Hb = Ha @ noise @ Q.T  # Hb Q = Ha noise
    a = fidelity.pose_agreement(Ha, Hb)
    assert abs(a["offset_deg"] - fidelity.geodesic_deg(Q)) < 0.2
    assert 0.3 < a["after_deg"] < 1.0  # the noise level (median of |N(0, 0.5)| in 2D ~ 0.59 deg)
    assert a["absolute_deg"] > 8.0


def test_onset_lag_finds_a_known_delay_and_jitter_a_known_level():
    t = np.arange(300, dtype=float)
    ref = sum(np.tanh((t - c) / 2.0) for c in (40, 110, 180, 250))
    for delay in (0, 2, 3):
        sig = np.interp(t - delay, t, ref)
        lag, lags = fidelity.onset_lags(ref, sig, n=4)
        assert len(lags) == 4
        assert abs(lag - delay) < 0.15 and max(abs(x - delay) for x in lags) < 0.15, lags
    p = np.zeros((50, 6, 2))
    p[::2, :, 0] = 1.0  # alternating +-1 px: second difference 2 px every frame
    j = fidelity.jitter_pct({"a": p, "b": np.zeros_like(p)}, iod_px=50.0)
    assert j["a"] == pytest.approx(4.0) and j["b"] == 0.0


def test_slope_and_pearson():
    x = np.linspace(0, 1, 50)
    assert fidelity.slope(0.5 * x + 0.3, x) == pytest.approx(0.5)
    assert fidelity.pearson(x, -x) == pytest.approx(-1.0)
    assert np.isnan(fidelity.pearson(x, np.zeros(50)))


def test_brow_info_rows_carry_each_channel_without_a_target():
    from facecore.fap import arkit

    rng = np.random.default_rng(5)
    mp = rng.uniform(0, 1, (40, len(fidelity.BROWS)))
    fc = 0.5 * mp + 0.2  # perfectly correlated, half the spread
    fc[:, -1] = -mp[:, -1]
    chan = {n: {"name": n, "r": fidelity.pearson(fc[:, k], mp[:, k]), "fc_median": float(np.median(fc[:, k])),
                "mp_median": float(np.median(mp[:, k])), "fc_std": float(fc[:, k].std()),
                "mp_std": float(mp[:, k].std())} for k, n in enumerate(fidelity.BROWS)}
    rows = fidelity.info_rows("clip", chan, fidelity.BROWS)
    assert set(fidelity.BROWS) <= set(arkit.NAMES)
    assert [r.metric for r in rows] == [f"r_{n}" for n in fidelity.BROWS]
    assert all(r.passed is None and r.target == "" for r in rows)
    assert [round(r.value, 6) for r in rows] == [1.0] * (len(rows) - 1) + [-1.0]
    assert rows[0].peers == f"med {np.median(fc[:, 0]):.2f}/{np.median(mp[:, 0]):.2f} " \
                           f"std {fc[:, 0].std():.2f}/{mp[:, 0].std():.2f}"


def test_brow_chain_heights_in_the_eye_frame():
    """bench/brow_chain.py: brow heights above the outer-eye-corner line, in that distance, whatever the roll,
    scale and position of the face in the image."""
    import brow_chain

    rng = np.random.default_rng(7)
    face = rng.normal(0, 1, (68, 2))  # face frame: x to the performer's left, y up, eye corners at (-/+0.5, 0)
    face[36], face[45] = (-0.5, 0.0), (0.5, 0.0)
    face[17:27, 1] = np.linspace(0.1, 0.4, 10)
    P = []
    for roll, scale, shift in ((0.0, 80.0, (200, 150)), (25.0, 40.0, (50, 90)), (-40.0, 120.0, (300, 20))):
        a = np.radians(roll)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        P.append((face * [1.0, -1.0]) @ R.T * scale + shift)  # image y down
    h = brow_chain.brow_heights(np.array(P))
    np.testing.assert_allclose(h, np.tile(face[17:27, 1], (3, 1)), atol=1e-12)


def test_benchmark_pnp_recovers_a_known_pose_on_each_subset():
    """The benchmarks' PnP (fidelity.pnp) on each of bench/pitch_subsets.py's subsets: a layout projected at a known pose gives that pose back."""
    import pitch_subsets

    from facecore import model as fm

    L = fm.load().landmarks_3d()
    f, cx, cy = 300.0, 199.5, 149.5
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    H_true = _rot(2, 3.0) @ _rot(1, 10.0) @ _rot(0, -15.0)  # Rz(roll) Ry(yaw) Rx(pitch): pitch -15 = head up
    R = fidelity.C_FLIP @ H_true
    Xc = L @ R.T + np.array([5.0, -10.0, 600.0])
    uv = Xc[:, :2] / Xc[:, 2:] * f + [cx, cy]
    for idx in pitch_subsets.SUBSETS.values():
        H = fidelity.C_FLIP @ fidelity.pnp(L[idx], uv[idx], K)[0]
        np.testing.assert_allclose(fidelity.euler(H[None])[0], [-15.0, 10.0, 3.0], atol=1e-4)


def test_blink_chain_lid_gap_and_slope_split():
    """bench/blink_chain.py's lid gap on points with known answers (a rolled eye reads the same; the gap is along the
    corner line's normal, in corner distances), and its split of a slope between frames."""
    import blink_chain

    P = np.zeros((1, 68, 2))
    P[0, 36], P[0, 39] = (100.0, 100.0), (140.0, 100.0)  # corner distance 40 px
    P[0, 37], P[0, 41] = (112.0, 94.0), (112.0, 106.0)  # 12 px apart
    P[0, 38], P[0, 40] = (128.0, 95.0), (129.0, 103.0)  # 8 px along the normal (the 1 px along the line drops out)
    corners, pairs = (36, 39), ((37, 41), (38, 40))
    np.testing.assert_allclose(blink_chain.lid_gap(P, corners, pairs), [10.0 / 40.0])
    a = np.radians(25.0)
    Rm = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(blink_chain.lid_gap((P - 120.0) @ Rm.T + 300.0, corners, pairs), [10.0 / 40.0])
    # y = 2x: each half carries the slope by its share of x's spread (here half each)
    x = np.array([0.0, 1.0, 2.0, 3.0, 10.0, 11.0, 12.0, 13.0])
    part = np.arange(8) >= 4
    assert blink_chain.split(2.0 * x, x, part) == pytest.approx((0.5, 0.5))
    # a first half held flat at 0: covariance by hand, 120 of 235 from the second half
    y = np.where(part, x, 0.0)
    assert blink_chain.split(y, x, part) == pytest.approx((120.0 / 235.0, 0.5))


def test_mouth_chain_measures_width_lift_and_inner_lips():
    """bench/mouth_chain.py's per-frame mouth figures on points with known answers."""
    import mouth_chain

    P = np.zeros((2, 68, 2))
    P[:, 36], P[:, 45] = (100.0, 100.0), (200.0, 100.0)
    P[:, 48], P[:, 54] = (120.0, 180.0), (180.0, 180.0)  # 60 px wide
    P[:, 60], P[:, 64] = (126.0, 181.0), (174.0, 181.0)  # 48 px: inner/outer 0.8
    P[:, 62], P[:, 66] = (150.0, 182.0), (150.0, 188.0)  # lip middle at y 185: corners 5 px above it
    P[1, 54] = (190.0, 170.0)  # the left corner out 10 px and up 10 px
    w, lift, io = mouth_chain.measure(P, np.array([100.0, 50.0]))
    np.testing.assert_allclose(w, [0.6, np.hypot(70.0, 10.0) / 50.0])
    np.testing.assert_allclose(lift, [0.05, 10.0 / 50.0])
    np.testing.assert_allclose(io[0], 0.8)


def test_pitch_sfm_bundle_adjustment_recovers_a_known_layout_and_poses():
    """bench/pitch_sfm.py's bundle adjustment: a layout unlike the prior (nose 4 mm further ahead), seen by a head
    turning +-20 deg, is recovered up to the gauge, and the poses in the gauge of that layout aligned onto the
    prior; started from the prior layout and poses 3 deg off."""
    import pitch_sfm

    from facecore import model as fm

    rows = pitch_sfm.EYE_CORNERS + pitch_sfm.NOSE
    M = fm.load().landmarks_3d()[rows]
    L = M.copy()
    L[4:, 2] += 4.0  # the nose points 27-35 ahead
    f, cx, cy = 300.0, 199.5, 149.5
    n = 40
    yaw = 20.0 * np.sin(np.linspace(0, 2 * np.pi, n))
    pitch = -8.0 + 4.0 * np.cos(np.linspace(0, 3 * np.pi, n))
    R = np.array([fidelity.C_FLIP @ _rot(1, y) @ _rot(0, p) for y, p in zip(yaw, pitch)])
    T = np.tile([5.0, -10.0, 600.0], (n, 1))
    Xc = np.einsum("fab,nb->fna", R, L) + T[:, None]
    uv = Xc[..., :2] / Xc[..., 2:] * f + [cx, cy]
    R_start = R @ _rot(0, 3.0)
    S, R_ba, _, rms = pitch_sfm.bundle_adjust(uv, np.ones((n, len(rows)), bool), R_start, T, M, f, cx, cy,
                                              sigma_mm=1e3)
    assert rms < 0.01
    s, Q, t = pitch_sfm.similarity(L, S)
    np.testing.assert_allclose(s * L @ Q.T + t, S, atol=0.02)
    err = fidelity.geodesic_deg(np.einsum("fji,fjk->fik", R @ Q.T, R_ba))
    assert err.max() < 0.05
    # a firmer prior sets the gauge: the recovered layout sits where the true one aligns onto the prior
    S, R_ba, _, _ = pitch_sfm.bundle_adjust(uv, np.ones((n, len(rows)), bool), R_start, T, M, f, cx, cy,
                                            sigma_mm=10.0)
    tilt = fidelity.geodesic_deg(pitch_sfm.similarity(L, S)[1].T @ pitch_sfm.similarity(L, M)[1])
    assert tilt < 0.1


def test_smile_ceiling_head_offsets_undo_the_pose():
    """bench/smile_ceiling.py's head-frame offsets: points of a 3D face seen turned and pitched, two mouth corners
    moved in the head's x-y plane, come back as those moves (units of the face's outer-eye distance), the rest 0."""
    import smile_ceiling

    from facecore import model as fm

    face = fm.load().landmarks_3d()
    unit = np.linalg.norm(face[45] - face[36])
    moved = face.copy()
    moved[48, :2] += (-3.0, 2.0)  # the right corner out and up, mm
    moved[54, :2] += (0.0, 4.0)  # the left corner up
    f, W, H = 500.0, 640, 480
    K = np.array([[f, 0, (W - 1) / 2.0], [0, f, (H - 1) / 2.0], [0, 0, 1.0]])
    P = []
    for yaw, pitch in ((0.0, 0.0), (15.0, -10.0), (-20.0, 8.0)):
        X = moved @ (fidelity.C_FLIP @ _rot(1, yaw) @ _rot(0, pitch)).T + [10.0, -5.0, 600.0]
        P.append(f * X[:, :2] / X[:, 2:] + K[:2, 2])
    D = smile_ceiling.head_offsets(np.array(P), face, tuple(range(17, 36)) + (36, 39, 42, 45), K)
    want = np.zeros((68, 2))
    want[48], want[54] = np.array([-3.0, 2.0]) / unit, np.array([0.0, 4.0]) / unit
    np.testing.assert_allclose(D, np.broadcast_to(want, D.shape), atol=2e-3)


def test_smile_ceiling_heights_in_the_eye_frame():
    """bench/smile_ceiling.py's 2D heights: nose base, upper lip above it, corners, up positive in units of the outer
    eye-corner distance; a rolled, scaled copy reads the same."""
    import smile_ceiling

    P = np.zeros((1, 68, 2))
    P[0, 36], P[0, 45] = (100.0, 100.0), (200.0, 100.0)
    P[0, 33], P[0, 51] = (150.0, 160.0), (150.0, 175.0)  # nose base 60 px below the eye line, upper lip 15 px lower
    P[0, 48], P[0, 54] = (120.0, 180.0), (180.0, 170.0)
    np.testing.assert_allclose(smile_ceiling.heights(P)[0], [-0.6, -0.15, -0.8, -0.7], atol=1e-12)
    a = np.radians(-25.0)
    Rm = 1.5 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(smile_ceiling.heights(P @ Rm.T + [7.0, 3.0]), smile_ceiling.heights(P), atol=1e-12)


def test_smile_ceiling_held_out_r_tells_a_shared_read_out_from_none():
    """bench/smile_ceiling.py's read-out: a linear relation shared by two clips is found on the held-out one; a target
    that the features do not carry is not."""
    import smile_ceiling

    rng = np.random.default_rng(7)

    def clip(n):
        X = np.cumsum(rng.normal(0, 1, (n, 6)), axis=0)  # slow, episode-like features
        return X, X @ [0.5, -0.2, 0.0, 0.1, 0.0, 0.3] + rng.normal(0, 0.5, n)

    (Xa, ya), (Xb, yb) = clip(400), clip(300)
    assert smile_ceiling.held_out_r([(Xa, ya)], (Xb, yb)) > 0.95
    assert abs(smile_ceiling.held_out_r([(Xa, ya)], (Xb, rng.normal(0, 1, 300)))) < 0.3


def test_mouth_chain_corners_in_the_eye_frame():
    """bench/mouth_chain.py's corner positions: in the frame of the reference's outer eye corners, so that a rolled
    and scaled copy of a face gives the same figures, and each corner on its own."""
    import mouth_chain

    P = np.zeros((1, 68, 2))
    P[0, 36], P[0, 45] = (100.0, 100.0), (200.0, 100.0)
    P[0, 48], P[0, 54] = (120.0, 180.0), (190.0, 170.0)
    np.testing.assert_allclose(mouth_chain.corners(P, P)[0], [[-0.3, 0.8], [0.4, 0.7]], atol=1e-12)
    a = np.radians(20.0)
    Rm = 2.0 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])  # rolled by 20 deg, twice the size
    Q = P @ Rm.T + np.array([30.0, -5.0])
    np.testing.assert_allclose(mouth_chain.corners(Q, Q), mouth_chain.corners(P, P), atol=1e-12)
    # the reference's eye frame, not the points' own: points 10 px right of the reference's move 0.1 along x
    np.testing.assert_allclose(mouth_chain.corners(P + [10.0, 0.0], P) - mouth_chain.corners(P, P),
                               np.broadcast_to([0.1, 0.0], (1, 2, 2)), atol=1e-12)


def test_mouth_chain_unit_changes_rank_the_smile_minus_rest_change():
    """bench/mouth_chain.py's unit_changes: the units whose mean moves most between the rest and the smile frames,
    by magnitude (a unit that falls counts as much as one that rises), a unit constant over both not at all."""
    import mouth_chain

    rng = np.random.default_rng(3)
    F = 40
    smile = np.zeros(F, bool)
    smile[:10] = True
    rest = np.zeros(F, bool)
    rest[20:] = True
    A = np.tile([0.1, 0.5, 0.2, 0.3], (F, 1)) + 0.001 * rng.standard_normal((F, 4))
    A[smile, 1] -= 0.30  # falls at the smile
    A[smile, 3] += 0.10  # rises less
    A[10:20, 2] += 5.0  # moves only in frames that are neither smile nor rest: not counted
    ch = mouth_chain.unit_changes(A, ["a", "b", "c", "d"], smile, rest, n=2)
    assert [k for k, _ in ch] == ["b", "d"]
    np.testing.assert_allclose([v for _, v in ch], [-0.30, 0.10], atol=0.002)


def test_mouth_chain_pose_shift_is_the_smile_minus_rest_difference():
    """bench/mouth_chain.py's pose_shift: a constant offset between two trackers cancels, a tilt only at the smile
    frames shows with its sign, per angle."""
    import mouth_chain

    rng = np.random.default_rng(0)
    ref = rng.normal(0.0, 5.0, (10, 3))
    smile = np.arange(10) < 4
    rest = np.arange(10) >= 6
    E = ref + [10.0, -3.0, 1.0]  # a constant offset
    E[smile, 0] -= 2.5  # pitched up by 2.5 deg at the smile only
    np.testing.assert_allclose(mouth_chain.pose_shift(E, ref, smile, rest), [-2.5, 0.0, 0.0], atol=1e-12)


# ---------------------------------------------------------------------------------------------- real clips
PEERS_MISSING = not fidelity.PEERS_PY.exists()
needs_peers = pytest.mark.skipif(PEERS_MISSING, reason=f"{fidelity.PEERS_PY} missing: run `make peers` "
                                                       "(make test builds it)")

TARGETS = ("pose_offset", "pose_after", "r_pitch", "r_jawOpen", "r_eyeBlinkLeft", "r_eyeBlinkRight",
           "r_mouthSmileLeft", "r_mouthSmileRight", "idle", "median_r", "slope_jawOpen", "slope_eyeBlinkLeft",
           "slope_eyeBlinkRight", "jitter", "lag_yaw_mp", "lag_yaw_dl", "lag_blink_mp", "lag_blink_dl", "sign_test")

_POSE = ("head pitch bias against MediaPipe (issue 12 item 2): from dlib's points alone a pitched head and a nose "
         "placed higher cannot be told apart, so the mean head's nose proportions set the absolute pitch, and dlib's "
         "points sit elsewhere on a real face than MediaPipe's; dlib+PnP on MediaPipe's own canonical face is "
         "biased the same way on cap12 and cap13 (bench/pitch_subsets.py)")
_SMILE = ("cap13: the landmark cascade widens the mouth at a smile as much as dlib does, the fitted mouth about half as "
          "much: the model's zero-expression mouth is wider than real ones with its inner lip corners almost at the "
          "outer ones, so the fit spends mouth units (pursing, pucker) on the resting mouth and the smile goes into "
          "releasing them and into units that part the lips; and the fit keeps little of the performer's left corner "
          "motion that the cascade sees, so the corner FAPs of that side hardly move and no FAP -> ARKit reading "
          "finds the smile there; bench/mouth_chain.py measures both, per corner; bench/smile_ceiling.py: a read-out "
          "learned on cap12 follows cap13's smile from the cascade's mouth points, not from the fit's; the cue that "
          "carries it is the upper lip rising from the nose base (the corners themselves rise little, in MediaPipe's "
          "own points too), which the fit turns into a nose base rising with the lip (item 3)")
_MEDR = "most ARKit channels do not follow MediaPipe's (item 3)"
_AFTER = "pose motion after offset removal not <= 1.2 deg and below dlib+PnP's (item 2/4)"
# (clip, metric) -> reason: the targets not met (baseline c66c900; rows that have passed since are asserted)
KNOWN_FAILING = {
    **{(c, "pose_offset"): _POSE for c in fidelity.CLIPS},
    ("cap12", "pose_after"): _AFTER, ("carphone", "pose_after"): _AFTER,
    **{("cap13", m): _SMILE for m in ("r_mouthSmileLeft", "r_mouthSmileRight")},
    **{(c, "median_r"): _MEDR for c in fidelity.CLIPS},
}


def _cases():
    for c in fidelity.CLIPS:
        for m in TARGETS:
            marks = [pytest.mark.slow, needs_peers]
            if (c, m) in KNOWN_FAILING:
                marks.append(pytest.mark.xfail(strict=False, reason=KNOWN_FAILING[(c, m)]))
            yield pytest.param(c, m, marks=marks, id=f"{c}-{m}")


@pytest.fixture(scope="module")
def results():
    return {r.name: r for r in fidelity.run(fidelity.CLIPS)}


@pytest.mark.slow
@needs_peers
@pytest.mark.timeout(1800)
def test_peers_see_the_face(results):
    """The instrument itself: both peers find the face on (nearly) every frame and agree on the head motion."""
    for name, cr in results.items():
        pe = fidelity.peers(fidelity.clip_path(name))
        assert pe["mp_ok"].mean() >= 0.98, name
        assert pe["dlib_ok"].mean() >= 0.95, name
        assert len(cr.channels) == 52
        # yaw and roll of the two peers agree (r of dlib+PnP against MediaPipe, shown beside facecore's)
        for ax in ("yaw", "roll"):
            r_dl = float(cr.row(f"r_{ax}").peers.split()[-1])
            assert r_dl >= 0.9, (name, ax, r_dl)


@pytest.mark.parametrize("clip,metric", list(_cases()))
@pytest.mark.timeout(1800)
def test_acceptance(results, clip, metric):
    row = results[clip].row(metric)
    if row.passed is None:
        pytest.skip(f"{clip}: {row.label}: not applicable ({row.target})")
    assert row.passed, f"{clip}: {row.label} = {row.value:.3f}, target {row.target} ({row.peers})"

"""bench/pose_drift.py: the arithmetic of the head-pose residual diagnostic, on rotations and data built with known
answers (no clips, no peers)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))

import fidelity  # noqa: E402
import pose_drift  # noqa: E402
from face68 import MP_FOR_DLIB68  # noqa: E402  (bench/peers, on the path through pose_drift)


def _axis_angle(axis, deg):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(deg)
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def test_rotvec_is_axis_times_angle_at_small_and_large_angles():
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(6, 3))
    angles = np.array([0.0, 0.3, 2.0, 45.0, 120.0, 170.0])
    R = np.stack([_axis_angle(a, d) for a, d in zip(axes, angles)])
    v = pose_drift.rotvec_deg(R)
    want = axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]
    np.testing.assert_allclose(v, want, atol=1e-7)


def test_residual_removes_a_constant_offset_and_keeps_the_per_frame_error():
    rng = np.random.default_rng(4)
    F = 40
    H_ref = np.stack([_axis_angle(rng.normal(size=3), rng.uniform(0, 20)) for _ in range(F)])
    Q = _axis_angle([1.0, 0.2, 0.0], 9.0)  # a constant offset, as facecore's pitch bias
    # per-frame error: pitch only, alternating +-1 deg (its mean is 0, so the offset fit leaves it whole)
    E = np.stack([_axis_angle([1, 0, 0], 1.0 if i % 2 else -1.0) for i in range(F)])
    H = H_ref @ E @ Q.T
    v = pose_drift.residual(H_ref, H, np.ones(F, bool))
    np.testing.assert_allclose(np.abs(v[:, 0]), 1.0, atol=1e-6)
    np.testing.assert_allclose(v[:, 1:], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.sign(v[:, 0]), [1.0 if i % 2 else -1.0 for i in range(F)])


def test_view_angles_and_rescale_view():
    T = np.array([[100.0, 0.0, 1000.0], [0.0, -200.0, 1000.0], [0.0, 0.0, 500.0]])
    va = pose_drift.view_angles(T)
    np.testing.assert_allclose(va[:, 0], np.degrees(np.arctan([0.1, 0.0, 0.0])), atol=1e-12)
    np.testing.assert_allclose(va[:, 1], np.degrees(np.arctan([0.0, -0.2, 0.0])), atol=1e-12)
    H = np.stack([_axis_angle([0.3, 1.0, 0.1], 12.0)] * 3)
    # k = 1: the same ray, nothing changes; on the optical axis any k changes nothing
    np.testing.assert_allclose(pose_drift.rescale_view(H, T, 1.0), H, atol=1e-12)
    np.testing.assert_allclose(pose_drift.rescale_view(H, T, 0.0)[2], H[2], atol=1e-12)
    # k = 0 on the first frame: the rotation changes by the ray's angle, about the camera's vertical axis
    d = pose_drift.rescale_view(H, T, 0.0)[0] @ H[0].T
    assert abs(fidelity.geodesic_deg(d[None])[0] - np.degrees(np.arctan(0.1))) < 1e-9
    v = pose_drift.rotvec_deg(d[None])[0]
    assert abs(v[0]) < 1e-9 and abs(v[2]) < 1e-9
    # rotation_between takes a onto b
    a = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    b = np.array([[0.6, 0.0, 0.8], [0.0, 0.6, 0.8]])
    S = pose_drift.rotation_between(a, b)
    np.testing.assert_allclose(np.einsum("fij,fj->fi", S, a), b, atol=1e-12)


def test_heldout_r2_sees_a_linear_cause_and_not_noise():
    rng = np.random.default_rng(5)
    n = 400
    X = rng.normal(size=(n, 3))
    y = 2.0 * X[:, 0] - 1.0 * X[:, 2] + 0.1 * rng.normal(size=n)
    assert pose_drift.heldout_r2(y, X) > 0.95
    assert pose_drift.heldout_r2(rng.normal(size=n), X) < 0.05
    # a regressor constant on a training fold is dropped, not extrapolated
    Xc = np.column_stack([X[:, 0], np.where((np.arange(n) // 50) % 2 == 0, 0.0, rng.normal(size=n))])
    assert pose_drift.heldout_r2(2.0 * X[:, 0] + 0.1 * rng.normal(size=n), Xc) > 0.9
    assert np.isnan(pose_drift.heldout_r2(y[:100], X[:100]))


def test_box_and_binned_median():
    x = np.arange(10.0)
    b = pose_drift.box(x, 3)
    np.testing.assert_allclose(b[1:-1], x[1:-1])
    assert b[0] == 0.5 and b[-1] == 8.5
    bins = pose_drift.binned_median(np.array([1.0, 2.0, 3.0, 10.0]), np.array([1.0, 2.0, 7.0, 30.0]), (0, 5, 10, 20))
    assert bins == [(0, 5, 2, 1.5), (5, 10, 1, 3.0), (10, 20, 0, bins[2][3])] and np.isnan(bins[2][3])


def test_pnp_on_mediapipe_points_recovers_a_known_pose():
    """A generic face projected at a known pose into MediaPipe's landmark slots: the PnP gives that pose back, in
    the frame of the runner's ``pnp_H`` (read off a dlib frame: here ``pnp_H = C pnp_R``)."""
    rng = np.random.default_rng(6)
    X68 = rng.normal(scale=30.0, size=(68, 3))
    W, H, f = 400, 300, 350.0
    F = 4
    Rs = np.stack([_axis_angle([1.0, 0.3 * i, 0.1], 180.0 + 5 * i) for i in range(F)])
    Ts = np.array([[10.0 * i, -5.0, 500.0 + 20 * i] for i in range(F)])
    mp = np.zeros((F, 478, 2))
    for i in range(F):
        Xc = X68 @ Rs[i].T + Ts[i]
        uv = f * Xc[:, :2] / Xc[:, 2:] + [(W - 1) / 2, (H - 1) / 2]
        for d in pose_drift.RIGID_POINTS:
            mp[i, list(MP_FOR_DLIB68[d])] = uv[d]
    pe = {"face68_mm": X68, "focal_px": f, "width": W, "height": H, "mp_landmarks": mp,
          "dlib_ok": np.ones(F, bool), "pnp_R": Rs, "pnp_H": fidelity.C_FLIP @ Rs}
    Hs, T = pose_drift.pnp_on_mediapipe_points(pe, np.arange(F), np.ones(F, bool))
    np.testing.assert_allclose(Hs, fidelity.C_FLIP @ Rs, atol=1e-6)
    np.testing.assert_allclose(T, Ts, atol=1e-4)

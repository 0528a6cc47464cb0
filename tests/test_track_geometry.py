"""Geometry core of the tracker on synthetic data with exact ground truth."""

import numpy as np
import pytest

from facecore.track import pose, posit
from facecore.track.camera import Camera
from facecore.track.confidence import confidence
from facecore.track.trackfile import LOW_CONFIDENCE
from facecore.track.deformable import SurfacePoints
from facecore.track.fit import KIND_INTEREST, KIND_SEMANTIC, Correspondences, FitConfig, fit_frame
from facecore.track.ransac import ransac_pose
from facecore.track.shape import fit_shape, linear_system, solve
from groundtruth import synthetic_head


@pytest.fixture(scope="module")
def model():
    return synthetic_head.make_model()


@pytest.fixture(scope="module")
def cam():
    return Camera.for_image(640, 480)


def test_camera_focal_from_fov_and_override():
    c = Camera.for_image(640, 480)
    assert c.focal_source == "fov" and c.fov_deg == 60.0
    assert c.focal_px == pytest.approx(320 / np.tan(np.radians(30)))
    assert (c.cx, c.cy) == (319.5, 239.5)
    u = Camera.for_image(640, 480, focal_px=800.0, principal_point=(300, 200))
    assert u.focal_source == "user" and u.principal_source == "user" and u.focal_px == 800.0
    uv = u.project(np.array([[10.0, -20.0, 400.0]]))
    np.testing.assert_allclose(uv, [[300 + 800 * 10 / 400, 200 - 800 * 20 / 400]])
    with pytest.raises(ValueError):
        Camera.for_image(0, 480)
    with pytest.raises(ValueError):
        Camera.for_image(640, 480, focal_px=-1)


def test_frontal_pose_and_mpeg4_signs():
    R = pose.euler_to_matrix([0, 0, 0])
    np.testing.assert_allclose(R, np.diag([1, -1, -1]))
    nose = np.array([0.0, 0.0, 1.0])  # head +z forward
    top = np.array([0.0, 1.0, 0.0])  # head +y up
    # pitch > 0: head down -> the nose points down in the image (camera +y)
    assert (pose.euler_to_matrix([20, 0, 0]) @ nose)[1] > 0.3
    # yaw > 0: head turns to its own left -> nose towards head +x = the image's right (camera +x)
    assert (pose.euler_to_matrix([0, 20, 0]) @ nose)[0] > 0.3
    # roll > 0: towards its right -> top of the head towards head -x = the image's left (camera -x)
    assert (pose.euler_to_matrix([0, 0, 20]) @ top)[0] < -0.3


def test_euler_quaternion_round_trips():
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = rng.uniform([-89, -89, -179], [89, 89, 179])
        R = pose.euler_to_matrix(e)
        np.testing.assert_allclose(pose.matrix_to_euler(R), e, atol=1e-8)
        q = pose.matrix_to_quat(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(pose.quat_to_matrix(q), R, atol=1e-12)
        np.testing.assert_allclose(pose.quat_to_euler(pose.euler_to_quat(e)), e, atol=1e-8)
    # gimbal lock still returns a rotation that reproduces R
    R = pose.euler_to_matrix([30, 90, 0])
    np.testing.assert_allclose(pose.euler_to_matrix(pose.matrix_to_euler(R)), R, atol=1e-9)


def test_pnp_exact_and_noisy(model, cam):
    X = SurfacePoints(model.lm_tri[17:], model.lm_bary[17:]).eval(model.mean)
    rng = np.random.default_rng(2)
    for e in ([0, 0, 0], [15, -40, 10], [-25, 60, -20]):
        Rt, Tt = pose.euler_to_matrix(e), np.array([30.0, -20.0, 650.0])
        uv = cam.project_head(Rt, Tt, X)
        R, T, inl, _ = posit.solve_pnp(X, uv, cam)
        assert pose.rotation_angle_deg(R, Rt) < 1e-3 and np.linalg.norm(T - Tt) < 1e-2
        R, T, _, _ = posit.solve_pnp(X, uv + rng.normal(0, 0.5, uv.shape), cam)
        assert pose.rotation_angle_deg(R, Rt) < 2.0 and np.linalg.norm(T - Tt) / 650 < 0.02


def test_ransac_with_40_percent_outliers(model, cam):
    rng = np.random.default_rng(3)
    V = model.mean
    ti = rng.choice(len(model.triangles), 150)
    pts = SurfacePoints(model.triangles[ti], rng.dirichlet(np.ones(3), 150))
    X = pts.eval(V)
    Rt, Tt = pose.euler_to_matrix([10, 35, -5]), np.array([0.0, 10.0, 600.0])
    uv = cam.project_head(Rt, Tt, X) + rng.normal(0, 0.5, (150, 2))
    bad = rng.random(150) < 0.4
    uv[bad] += rng.uniform(15, 80, (bad.sum(), 2)) * rng.choice([-1, 1], (bad.sum(), 2))
    res = ransac_pose(X, uv, cam, n_hypotheses=128, rng=rng)
    assert pose.rotation_angle_deg(res.R, Rt) < 1.0
    assert np.linalg.norm(res.T - Tt) / 600 < 0.01
    # inliers are (almost exactly) the uncorrupted points
    assert (res.inliers == ~bad).mean() > 0.95
    with pytest.raises(ValueError):
        ransac_pose(X[:3], uv[:3], cam)


def test_linear_shape_system_recovers_coefficients(model, cam):
    rng = np.random.default_rng(4)
    a_true = rng.uniform(0, 1, model.k_exp)
    V = model.shape(a_exp=a_true)
    pts = SurfacePoints(model.triangles[::3], np.full((len(model.triangles[::3]), 3), 1 / 3))
    R, T = pose.euler_to_matrix([5, 20, 0]), np.array([0.0, 0.0, 600.0])
    uv = cam.project_head(R, T, pts.eval(V))
    M, b, tz = linear_system(R, T, cam.focal_px, cam.cx, cam.cy, pts.eval(model.mean), pts.basis(model.exp_basis), uv)
    # the thesis system with a tiny prior recovers the exact coefficients from noise-free projections
    a = solve(M, b, model.exp_sigma, 1e-9)
    np.testing.assert_allclose(a, a_true, atol=1e-6)
    # ... and the residual M a - b vanishes at the truth (the linearisation is exact, not approximate)
    np.testing.assert_allclose(M @ a_true - b, 0, atol=1e-6 * np.abs(b).max())
    # progressive rejection removes gross outliers and keeps the rest
    uv2 = uv + rng.normal(0, 0.3, uv.shape)
    bad = rng.random(len(uv)) < 0.2
    uv2[bad] += 40
    a2, act, _ = fit_shape(R, T, cam, pts.eval(model.mean), pts.basis(model.exp_basis), uv2, model.exp_sigma, 0.05,
                           lower=model.exp_lower, upper=model.exp_upper)
    assert not act[bad].any() and act[~bad].mean() > 0.95
    assert np.abs(a2 - a_true).max() < 0.1


def test_confidence_function():
    assert confidence(np.zeros(10)) == 1.0
    assert confidence(np.full(10, 100.0)) == pytest.approx(np.exp(-12))
    assert confidence(np.array([])) == 0.0
    good = confidence(np.full(100, 0.5))
    occluded = confidence(np.r_[np.full(60, 0.5), np.full(40, 50.0)])
    assert good > 0.6 > LOW_CONFIDENCE > occluded


def test_hierarchical_fit_single_frame(model, cam):
    rng = np.random.default_rng(5)
    a_exp = np.array([0.8, 0.3, 0.0, 0.6, 0.0, 0.0, 0.9, 0.2])
    V = model.shape(a_exp=a_exp)
    Rt, Tt = pose.euler_to_matrix([-10, 25, 8]), np.array([15.0, 5.0, 620.0])
    sem, suv, inter, iuv, bad, _ = synthetic_head.observe(model, V, Rt, Tt, cam, rng, n_interest=200, noise_px=0.5,
                                                    outlier_frac=0.2, occluder_frac=0.0)
    corr = Correspondences.concat([Correspondences.make(sem, suv, KIND_SEMANTIC),
                                   Correspondences.make(inter, iuv, KIND_INTEREST)])
    # the pipeline: robust initial pose (4-point RANSAC, neutral shape, a previous pose 12 deg away as the
    # candidate), then the hierarchical fit
    R0_, T0_ = pose.euler_to_matrix([-5, 15, 3]), np.array([0.0, 0.0, 600.0])
    rr = ransac_pose(corr.points.eval(model.mean), corr.uv, cam, candidates=[(R0_, T0_)], rng=rng)
    res = fit_frame(model, corr, cam, rr.R, rr.T, np.zeros(model.k_exp), cfg=FitConfig())
    assert res.iterations <= 10
    assert pose.rotation_angle_deg(res.R, Rt) < 1.0
    assert np.abs(res.a_exp - a_exp).max() < 0.35  # the prior shrinks the small eye-closure basis
    # outliers are not kept, inliers are
    assert res.active[bad].mean() < 0.1 and res.active[~bad].mean() > 0.9
    assert res.confidence < 0.35 or res.active.mean() > 0.7


@pytest.mark.slow
def test_synthetic_sequences_acceptance(model, cam):
    """Issue 5 acceptance on synthetic ground truth: random identities, smooth motion up to +-70 deg yaw and
    +-30 deg pitch/roll, expression trajectories, 1 px noise, 20 % gross outliers and an occluder."""
    rot, tr, est, true = [], [], [], []
    for seed in range(4):
        r = synthetic_head.run_sequence(model, cam, n_frames=60, seed=seed, n_interest=200, noise_px=1.0,
                                   outlier_frac=0.2, occluder_frac=0.15, cfg=FitConfig(beta_id=2.0))
        assert np.abs(r["euler_true"][:, 1]).max() > 50  # the motion really reaches far yaws
        rot.append(r["rot_err_deg"])
        tr.append(r["trans_err_rel"])
        ob = r["observable"][3:]
        est.append(r["exp_est"][3:][ob])
        true.append(r["exp_true"][3:][ob])
    rot, tr = np.concatenate(rot), np.concatenate(tr)
    corr = np.corrcoef(np.concatenate(est), np.concatenate(true))[0, 1]
    print(f"rotation error median {np.median(rot):.2f} deg, p95 {np.percentile(rot, 95):.2f} deg; "
          f"translation error max {100 * tr.max():.2f} %; expression correlation {corr:.3f}")
    assert np.median(rot) < 1.0
    assert np.percentile(rot, 95) < 3.0
    assert np.percentile(tr, 95) < 0.02
    assert corr > 0.9

"""The tracker's fast paths give what the straightforward computations give (issue 5, speed): cropped mesh maps,
corners on the face's box, LK on a sub-image, the basis at the points, the downdated shape solve, jaw points."""

import cv2
import numpy as np
import pytest

from facecore.track import pose
from facecore.track.deformable import SurfacePoints
from facecore.track.fit import basis_at
from facecore.track.interest import LK_MARGIN_PX, backproject, detect_corners, face_corners, match_lk
from facecore.track.meshmap import render
from facecore.track.shape import fit_shape, linear_system, reprojection_sq, solve
from test_track_geometry import cam, model  # noqa: F401  (fixtures: the synthetic model, a 640x480 camera)


def _texture(h=480, w=640, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 256, (h // 8, w // 8), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (5, 5), 1.0)


POSES = [([5, 20, 0], [0.0, 0.0, 600.0]), ([-10, -35, 8], [40.0, -30.0, 500.0]),
         ([0, 10, 0], [330.0, 0.0, 600.0])]  # the last one half out of the picture


@pytest.mark.parametrize("euler,T", POSES)
def test_cropped_mesh_map_is_the_full_map_in_its_box(model, cam, euler, T):
    R, T = pose.euler_to_matrix(euler), np.array(T)
    allowed = np.arange(len(model.triangles)) % 3 != 0
    for scale, alw in ((1.0, allowed), (0.5, None)):
        full = render(model.mean, model.triangles, R, T, cam, scale=scale, allowed=alw)
        crop = render(model.mean, model.triangles, R, T, cam, scale=scale, allowed=alw, crop=True)
        assert full.origin == (0, 0) and (full.ids > 0).sum() > 100
        ox, oy = crop.origin
        h, w = crop.ids.shape
        assert h * w < full.ids.size
        inside = np.zeros_like(full.ids)
        inside[oy:oy + h, ox:ox + w] = crop.ids
        np.testing.assert_array_equal(inside, full.ids)  # same ids in the box, nothing drawn outside it
        pts = np.random.default_rng(1).uniform([0, 0], [cam.width - 1, cam.height - 1], (500, 2))
        np.testing.assert_array_equal(crop.triangle_at(pts), full.triangle_at(pts))


@pytest.mark.parametrize("euler,T", POSES)
def test_face_corners_match_the_full_frame_path(model, cam, euler, T):
    R, T = pose.euler_to_matrix(euler), np.array(T)
    gray = _texture()
    allowed = np.ones(len(model.triangles), bool)
    full = render(model.mean, model.triangles, R, T, cam, allowed=allowed)
    mask = cv2.erode((full.ids > 0).astype(np.uint8), np.ones((5, 5), np.uint8))
    pts = detect_corners(gray, mask, 80, min_distance=6.0)
    surf, hit = backproject(pts, full, model.triangles)
    p2, s2 = face_corners(gray, model.mean, model.triangles, R, T, cam, allowed, 80, 6.0)
    assert len(p2) > 20
    np.testing.assert_array_equal(p2, pts[hit])
    np.testing.assert_array_equal(s2.tri, surf.tri)
    np.testing.assert_array_equal(s2.bary, surf.bary)


def test_lk_on_the_face_region_matches_lk_on_the_whole_image():
    a = _texture(seed=2)
    M = np.float32([[1, 0, 3.3], [0, 1, -2.1]])  # the picture moved by (3.3, -2.1) px
    b = cv2.warpAffine(a, M, (640, 480), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    pts = cv2.goodFeaturesToTrack(a[150:330, 230:410], 60, 0.01, 6).reshape(-1, 2) + np.float32([230, 150])
    q_full, ok_full = match_lk(a, b, pts, margin=None)
    q_roi, ok_roi = match_lk(a, b, pts, margin=LK_MARGIN_PX)
    assert ok_full.mean() > 0.9
    np.testing.assert_array_equal(ok_roi, ok_full)
    assert np.abs(q_roi - q_full)[ok_full].max() < 0.05
    assert np.abs(q_roi[ok_roi] - (pts[ok_roi] + [3.3, -2.1])).max() < 0.2  # and both found the motion
    # with initial guesses (the key-frame path) the region covers them too
    q_init, ok_init = match_lk(a, b, pts, init=pts + [3.0, -2.0], margin=LK_MARGIN_PX)
    assert ok_init.mean() > 0.9 and np.abs(q_init - q_full)[ok_init & ok_full].max() < 0.05


def test_lk_auto_region_only_on_a_small_face_in_a_large_picture():
    """margin="auto" (the tracker's default): the region when it is at most LK_AUTO_MAX_AREA of the picture, else
    exactly the whole-image result."""
    a = _texture(seed=4)
    M = np.float32([[1, 0, 2.4], [0, 1, 1.7]])
    b = cv2.warpAffine(a, M, (640, 480), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    small = cv2.goodFeaturesToTrack(a[200:280, 280:360], 30, 0.01, 6).reshape(-1, 2) + np.float32([280, 200])
    q_auto, ok_auto = match_lk(a, b, small)
    q_roi, ok_roi = match_lk(a, b, small, margin=LK_MARGIN_PX)
    q_full, _ = match_lk(a, b, small, margin=None)
    np.testing.assert_array_equal(q_auto, q_roi)  # a small part of the picture: the region
    np.testing.assert_array_equal(ok_auto, ok_roi)
    assert not np.array_equal(q_auto, q_full)  # (it is a different computation, not the whole images again)
    wide = cv2.goodFeaturesToTrack(a[60:420, 80:560], 60, 0.01, 6).reshape(-1, 2) + np.float32([80, 60])
    q_auto, ok_auto = match_lk(a, b, wide)
    q_full, ok_full = match_lk(a, b, wide, margin=None)
    np.testing.assert_array_equal(q_auto, q_full)  # the region would be most of the picture: whole images
    np.testing.assert_array_equal(ok_auto, ok_full)
    assert ok_full.mean() > 0.9 and np.abs(q_full[ok_full] - (wide[ok_full] + [2.4, 1.7])).max() < 0.2


def test_basis_at_is_the_surface_points_basis(model):
    rng = np.random.default_rng(3)
    t = rng.integers(0, len(model.triangles), 40)
    p3 = SurfacePoints(model.triangles[t], rng.dirichlet(np.ones(3), 40))
    p6 = SurfacePoints(np.concatenate([model.triangles[t[:10]], model.triangles[t[10:20]]], axis=1),
                       rng.dirichlet(np.ones(6), 10))
    pts = SurfacePoints.concat([p3, p6])  # mixed widths, zero-weight padding
    for name in ("exp_basis", "id_basis"):
        ref = pts.basis(getattr(model, name))  # (N, K, 3)
        np.testing.assert_allclose(basis_at(model, name, pts), np.swapaxes(ref, 1, 2), rtol=0, atol=1e-12)


def _fit_shape_reference(R, T, cam, mean_pts, basis_pts, uv, sigma, beta, w, iters, T_rho=6.0):
    """fit_shape as first written: a full solve of the active rows every iteration."""
    N = len(uv)
    act = np.ones(N, bool)
    M, b, tz = linear_system(R, T, cam.focal_px, cam.cx, cam.cy, mean_pts, basis_pts, uv)
    for k in range(iters):
        rw = np.repeat(np.where(act, w, 0.0) / np.square(tz), 2)
        a = solve(M, b, sigma, beta, rw)
        r2 = reprojection_sq(R, T, cam.focal_px, cam.cx, cam.cy, mean_pts, basis_pts, a, uv)
        newly = act & (r2 > T_rho * max(1.0, 2.0 * 0.5 ** k))
        if not newly.any() and k > 0:
            break
        act &= ~newly
    return a, act, r2


def test_downdated_shape_solve_equals_full_solves(model, cam):
    rng = np.random.default_rng(4)
    a_true = rng.uniform(0, 0.8, model.k_exp)
    pts = SurfacePoints(model.triangles[::2], np.full((len(model.triangles[::2]), 3), 1 / 3))
    R, T = pose.euler_to_matrix([5, 20, 0]), np.array([0.0, 0.0, 600.0])
    uv = cam.project_head(R, T, pts.eval(model.shape(a_exp=a_true))) + rng.normal(0, 0.5, (len(pts), 2))
    bad = rng.random(len(uv)) < 0.15
    uv[bad] += rng.uniform(20, 60, (bad.sum(), 2))
    w = rng.uniform(0.5, 1.0, len(uv))
    mean_pts, basis_pts = pts.eval(model.mean), pts.basis(model.exp_basis)
    for iters in (1, 2, 4):
        a, act, r2 = fit_shape(R, T, cam, mean_pts, basis_pts, uv, model.exp_sigma, 0.5, weights=w, iters=iters)
        a0, act0, r20 = _fit_shape_reference(R, T, cam, mean_pts, basis_pts, uv, model.exp_sigma, 0.5, w, iters)
        np.testing.assert_array_equal(act, act0)
        np.testing.assert_allclose(a, a0, rtol=0, atol=1e-8)
        np.testing.assert_allclose(r2, r20, rtol=1e-9, atol=1e-9)
    assert not act[bad].any() and np.abs(a - a_true).max() < 0.15


def _jaw_points_one_chain_at_a_time(m, V, R, T, tau=0.03):
    Xc = V @ R.T + T
    p = Xc[:, :2] / np.maximum(Xc[:, 2], 1e-6)[:, None]
    c = SurfacePoints(m.lm_tri[27:31], m.lm_bary[27:31]).eval(Xc)
    c = (c[:, :2] / np.maximum(c[:, 2:3], 1e-6)).mean(axis=0)
    tri, bary = np.empty((17, 3), np.int64), np.zeros((17, 3))
    for j, chain in enumerate(m.jaw_chains):
        if len(chain) == 1:
            tri[j], bary[j, 0] = chain[0], 1.0
            continue
        u = p[chain[0]] - c
        r = float(np.linalg.norm(u))
        score = (p[chain] - c) @ (u / max(r, 1e-12))
        order = np.argsort(-score, kind="stable")[:3]
        wgt = np.exp((score[order] - score[order[0]]) / max(tau * r, 1e-12))
        tri[j] = np.resize(chain[order], 3)
        bary[j, :len(order)] = wgt / wgt.sum()
    return tri, bary


def test_jaw_outline_all_chains_at_once(model):
    rng = np.random.default_rng(5)
    for _ in range(50):
        R = pose.euler_to_matrix(rng.uniform([-30, -60, -30], [30, 60, 30]))
        T = np.array([rng.uniform(-80, 80), rng.uniform(-80, 80), rng.uniform(300, 1200)])
        V = model.shape(a_exp=rng.uniform(0, 0.5, model.k_exp))
        Xc = V @ R.T + T
        p = Xc[:, :2] / Xc[:, 2:3]
        c = SurfacePoints(model.lm_tri[27:31], model.lm_bary[27:31]).eval(Xc)
        c = (c[:, :2] / c[:, 2:3]).mean(axis=0)
        tri, bary = model._jaw_outline(p, c, 0.03)
        tri0, bary0 = _jaw_points_one_chain_at_a_time(model, V, R, T)
        np.testing.assert_array_equal(tri, tri0)
        np.testing.assert_allclose(bary, bary0, rtol=0, atol=1e-12)

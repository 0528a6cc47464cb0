"""Head model benchmarks: load time, package size, and the numbers behind the tracking resolution.

Figures:

* ``facecore.model.load()`` / ``load("tracking")`` / ``facecore.fdt.load()`` cold load time (file caches of
  the OS warm, the module's own cache cleared) and the package data size (target: < 0.2 s, < 10 MB);
* tracking mesh: vertex/triangle counts; one Gauss-Newton normal-equation build + solve over all vertices
  (2 image residuals per vertex, 6 pose + all identity + all expression unknowns) at full vs tracking
  resolution; the outline (silhouette) difference between the full and the tracking mesh of the mean head
  rendered at 0/20/45 deg yaw (mean and max distance in mm of the tracking outline to the full one);
  the surface deviation of the full-resolution face vertices from the tracking surface; landmark/FP error
  of the tracking model vs full (0 by construction: the tracking mesh keeps every correspondence vertex).
"""

from __future__ import annotations

import numpy as np

from facecore import fdt as ffdt
from facecore import model as fm
from facecore.paths import PACKAGE_DATA


def _cold(loader):
    fm._read.cache_clear()
    ffdt._read.cache_clear()
    return loader()


def _outline(m, yaw, scale=4.0):
    import cv2

    from fdt.raster import Camera, render

    cam = Camera(size=(1100, 900), scale=scale, centre=(0, 0, 0), yaw=yaw)
    _, zb = render(cam, [(m.mean, m.triangles, (200, 200, 200))])
    mask = np.isfinite(zb).astype(np.uint8)
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return np.concatenate([c[:, 0, :] for c in cs]).astype(float) / scale, mask


def _point_to_surface(points, v, tris):
    from fdt.meshops import closest_point_on_triangles

    return np.array([closest_point_on_triangles(p, v, tris)[2] for p in points])


def run(ctx):
    rows = []
    t_full = ctx.timeit(lambda: _cold(fm.load), repeat=3 if ctx.quick else 7)
    t_trk = ctx.timeit(lambda: _cold(lambda: fm.load("tracking")), repeat=3 if ctx.quick else 7)
    t_fdt = ctx.timeit(lambda: _cold(ffdt.load), repeat=3 if ctx.quick else 7)
    rows.append(dict(figure="facecore.model.load() cold", value=t_full * 1e3, unit="ms", note="target < 200 ms"))
    rows.append(dict(figure="facecore.model.load('tracking') cold", value=t_trk * 1e3, unit="ms"))
    rows.append(dict(figure="facecore.fdt.load() cold", value=t_fdt * 1e3, unit="ms"))
    size = sum((PACKAGE_DATA / f).stat().st_size for f in ("head_model.npz", "fdt_table.npz"))
    rows.append(dict(figure="package data (head_model + fdt_table)", value=size / 1e6, unit="MB",
                     note="target < 10 MB"))

    full, trk = fm.load(), fm.load("tracking")
    rows.append(dict(figure="tracking mesh vertices", value=trk.n_vertices, unit="vertices",
                     peer="full resolution", peer_value=full.n_vertices))
    rows.append(dict(figure="tracking mesh triangles", value=len(trk.triangles), unit="triangles",
                     peer="full resolution", peer_value=len(full.triangles)))

    # one Gauss-Newton step over all vertices: J (2V x P), J^T J, solve
    rng = np.random.default_rng(0)
    P = 6 + full.n_id + full.n_exp

    def gn(m):
        J = rng.standard_normal((2 * m.n_vertices, P))
        r = rng.standard_normal(2 * m.n_vertices)
        return lambda: np.linalg.solve(J.T @ J + np.eye(P), J.T @ r)

    g_full = ctx.timeit(gn(full), repeat=5)
    g_trk = ctx.timeit(gn(trk), repeat=5)
    rows.append(dict(figure="Gauss-Newton normal equations, tracking mesh", value=g_trk * 1e3, unit="ms",
                     peer="full mesh", peer_value=g_full * 1e3, note=f"{P} unknowns, 2 residuals per vertex"))
    # the basis evaluation S = mean + B a that every iteration needs
    a = np.concatenate([full.sample_identity(rng), rng.uniform(0, 0.3, full.n_exp)])

    def shape(m):
        return lambda: m.shape(a[: m.n_id], a[m.n_id:])

    s_full = ctx.timeit(shape(full), repeat=5)
    s_trk = ctx.timeit(shape(trk), repeat=5)
    rows.append(dict(figure="shape evaluation mean + B a, tracking mesh", value=s_trk * 1e3, unit="ms",
                     peer="full mesh", peer_value=s_full * 1e3))

    # outline difference full vs tracking
    for yaw in (0, 20, 45):
        of, _ = _outline(full, yaw)
        ot, _ = _outline(trk, yaw)
        from scipy.spatial import cKDTree

        d = cKDTree(of).query(ot)[0]
        rows.append(dict(figure=f"outline of tracking vs full mesh, yaw {yaw}", value=float(np.mean(d)), unit="mm",
                         note=f"max {np.max(d):.2f} mm (includes neck cut and scalp)"))
    # surface deviation of the face vertices (not artificial contour) from the tracking surface
    face = np.setdiff1d(np.arange(full.n_vertices), full.artificial_contour)
    sel = face[:: 2 if ctx.quick else 1]
    dev = _point_to_surface(full.mean[sel], trk.mean, trk.triangles)
    rows.append(dict(figure="face surface deviation full -> tracking mesh", value=float(np.mean(dev)), unit="mm",
                     note=f"95th percentile {np.percentile(dev, 95):.2f} mm, max {dev.max():.2f} mm, "
                          f"{len(sel)} face vertices"))
    lm_err = np.abs(trk.landmarks_3d(trk.shape(a[: trk.n_id], a[trk.n_id:])) -
                    full.landmarks_3d(full.shape(a[: full.n_id], a[full.n_id:]))).max()
    rows.append(dict(figure="landmark error tracking vs full (random identity+expression)", value=float(lm_err),
                     unit="mm", note="exact by construction (correspondence vertices are kept)"))
    # independent check of the 68 correspondences: dlib's predictor on a painted frontal render (reference only)
    try:
        from fdt import dlib_check
    except ImportError as exc:  # dlib-bin / face_recognition_models missing
        ctx.log(f"dlib check skipped: {exc}")
        return rows
    err, _ = dlib_check.check(0.0, ctx.out_dir / "dlib_check.png")
    if err is None:
        rows.append(dict(figure="dlib landmarks on the painted mean-head render", value=float("nan"), unit="%IOD",
                         note="dlib found no face"))
        return rows
    groups = ", ".join(f"{g} {err[list(i)].mean():.1f}" for g, i in dlib_check.GROUPS.items())
    rows.append(dict(figure="model landmarks 17-67 vs dlib on a painted frontal render", value=float(err[17:].mean()),
                     unit="%IOD", note=f"per group: {groups}; lips/brows painted from MPFB2 masks/targets"))
    return rows

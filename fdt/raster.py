"""A small NumPy z-buffer rasteriser with Lambert shading, for inspection sheets only.

Input geometry is in the facecore head frame (mm, +x face-left, +y up, +z forward). ``view_matrix`` rotates
the head by yaw (degrees, positive = the head turns to its own left, i.e. about +y) and pitch; the camera looks
along -z at the head (orthographic). A viewer facing the head sees the face's left (+x) on the image RIGHT, so
image u grows with head +x and image v grows with head -y.
"""

from __future__ import annotations

import numpy as np


def rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


class Camera:
    """Orthographic camera looking at the head from +z. ``scale`` px/mm, ``centre`` head-frame point at the image centre."""

    def __init__(self, size=(480, 400), scale=1.6, centre=(0.0, -20.0, 0.0), yaw=0.0, pitch=0.0):
        self.h, self.w = size
        self.scale = scale
        self.centre = np.asarray(centre, float)
        self.R = rot_x(pitch) @ rot_y(yaw)

    def project(self, p: np.ndarray) -> np.ndarray:
        """(n,3) head-frame mm -> (n,3): u, v pixels and depth (larger = nearer the camera)."""
        q = (np.asarray(p, float) - self.centre) @ self.R.T
        u = self.w / 2 + self.scale * q[:, 0]
        v = self.h / 2 - self.scale * q[:, 1]
        return np.stack([u, v, q[:, 2]], 1)


def render(cam: Camera, meshes, light=(0.3, 0.4, 1.0), background=255):
    """Render [(vertices, triangles, rgb), ...]; returns (H,W,3) uint8 and the depth buffer."""
    img = np.full((cam.h, cam.w, 3), background, np.float64)
    zbuf = np.full((cam.h, cam.w), -np.inf)
    L = np.asarray(light, float)
    L /= np.linalg.norm(L)
    for verts, tris, rgb in meshes:
        p = cam.project(verts)
        vv = (np.asarray(verts, float) - cam.centre) @ cam.R.T
        n = np.cross(vv[tris[:, 1]] - vv[tris[:, 0]], vv[tris[:, 2]] - vv[tris[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        shade = 0.25 + 0.75 * np.abs(n @ L)
        col = np.asarray(rgb, float)
        for t, s in zip(tris, shade):
            a, b, c = p[t[0]], p[t[1]], p[t[2]]
            x0 = max(int(np.floor(min(a[0], b[0], c[0]))), 0)
            x1 = min(int(np.ceil(max(a[0], b[0], c[0]))), cam.w - 1)
            y0 = max(int(np.floor(min(a[1], b[1], c[1]))), 0)
            y1 = min(int(np.ceil(max(a[1], b[1], c[1]))), cam.h - 1)
            if x1 < x0 or y1 < y0:
                continue
            den = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
            if abs(den) < 1e-12:
                continue
            xs, ys = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
            w0 = ((b[1] - c[1]) * (xs - c[0]) + (c[0] - b[0]) * (ys - c[1])) / den
            w1 = ((c[1] - a[1]) * (xs - c[0]) + (a[0] - c[0]) * (ys - c[1])) / den
            w2 = 1 - w0 - w1
            inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
            if not inside.any():
                continue
            z = w0 * a[2] + w1 * b[2] + w2 * c[2]
            sub = zbuf[y0:y1 + 1, x0:x1 + 1]
            upd = inside & (z > sub)
            sub[upd] = z[upd]
            img[y0:y1 + 1, x0:x1 + 1][upd] = col * s
    return np.clip(img, 0, 255).astype(np.uint8), zbuf


def visible(cam: Camera, zbuf: np.ndarray, pts: np.ndarray, tol_mm: float = 1.5) -> np.ndarray:
    """Boolean (n,) whether each head-frame point is not hidden by the rendered surface."""
    p = cam.project(pts)
    u = np.clip(np.round(p[:, 0]).astype(int), 0, cam.w - 1)
    v = np.clip(np.round(p[:, 1]).astype(int), 0, cam.h - 1)
    return p[:, 2] >= zbuf[v, u] - tol_mm

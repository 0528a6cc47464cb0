"""Mesh map: per-pixel index of the nearest visible model triangle (z-buffer by painter's order).

The model at pose ``X_cam = R X + T`` (head frame mm -> OpenCV camera mm) is projected with the pinhole camera;
its front-facing triangles are filled far-to-near with ``cv2.fillConvexPoly`` into an int32 image whose value is
the triangle index + 1 (0 = background), so every pixel ends up with the nearest triangle covering it. For
speed the map may be rendered at a ``scale`` < 1 of the image (pixel (x, y) of the image maps to
``(x * scale, y * scale)`` of the map), and with ``crop=True`` only over the bounding box of the drawn triangles
(``origin``: the map pixel of ``ids[0, 0]``; ``ids`` then covers a part of the picture only).
"""

from __future__ import annotations

import collections
import itertools
from dataclasses import dataclass

import cv2
import numpy as np

_SHIFT = 4  # fixed-point sub-pixel bits for cv2 drawing


@dataclass
class MeshMap:
    ids: np.ndarray  # (h, w) int32: triangle index + 1, 0 = background
    scale: float  # map pixels per image pixel
    uv: np.ndarray  # (V, 2) projected vertices, image pixels
    depth: np.ndarray  # (V,) camera z, mm
    front: np.ndarray  # (F,) bool front-facing triangles
    origin: tuple = (0, 0)  # (x, y) map pixel of ids[0, 0] (non-zero for a cropped map)

    @property
    def mask(self) -> np.ndarray:
        return self.ids > 0

    def triangle_at(self, pts: np.ndarray) -> np.ndarray:
        """(N,) triangle index under image points (N, 2) px, -1 where background / outside."""
        p = np.rint(np.asarray(pts, float).reshape(-1, 2) * self.scale).astype(np.int64)
        if self.origin != (0, 0):
            p -= np.array(self.origin, np.int64)
        h, w = self.ids.shape
        ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
        out = np.full(len(p), -1, np.int64)
        out[ok] = self.ids[p[ok, 1], p[ok, 0]] - 1
        return out


def render(V: np.ndarray, triangles: np.ndarray, R, T, camera, scale: float = 1.0,
           allowed: np.ndarray | None = None, crop: bool = False, margin: int = 4) -> MeshMap:
    """Render the mesh map of shape ``V`` (V, 3) mm at pose (R, T); ``allowed`` (F,) bool limits the triangles.

    ``crop``: allocate and fill only the bounding box of the drawn triangles grown by ``margin`` map pixels (the
    same ids there as the full map; ``MeshMap.origin`` says where the box is).
    """
    Xc = np.asarray(V, float) @ np.asarray(R, float).T + T
    z = Xc[:, 2]
    zs = np.maximum(z, 1e-6)
    uv = np.empty((len(Xc), 2))
    np.multiply(camera.focal_px, Xc[:, 0], out=uv[:, 0])
    uv[:, 0] /= zs
    uv[:, 0] += camera.cx
    np.multiply(camera.focal_px, Xc[:, 1], out=uv[:, 1])
    uv[:, 1] /= zs
    uv[:, 1] += camera.cy
    tri = np.asarray(triangles)
    e = uv[tri]  # (F, 3, 2)
    e = e[:, 1:] - e[:, :1]  # b - a, c - a
    # image y points down: a triangle counter-clockwise seen from outside has negative signed area in pixels
    area = e[:, 0, 0] * e[:, 1, 1] - e[:, 0, 1] * e[:, 1, 0]
    zt = z[tri]
    front = (area < 0) & (zt > 1.0).all(axis=1)
    if allowed is not None:
        front &= allowed
    h = max(1, int(round(camera.height * scale)))
    w = max(1, int(round(camera.width * scale)))
    idx = np.flatnonzero(front)
    origin = (0, 0)
    if len(idx):
        zi = zt[idx]
        order = idx[np.argsort(-((zi[:, 0] + zi[:, 1] + zi[:, 2]) / 3.0), kind="stable")]  # far to near
        pts = np.rint(uv[tri[order]] * scale * (1 << _SHIFT)).astype(np.int64)
        if crop:
            lo = np.maximum(np.floor(pts.min(axis=(0, 1)) / (1 << _SHIFT)).astype(np.int64) - margin, 0)
            hi = np.minimum(np.ceil(pts.max(axis=(0, 1)) / (1 << _SHIFT)).astype(np.int64) + margin + 1, [w, h])
            if (hi > lo).all():
                origin = (int(lo[0]), int(lo[1]))
                w, h = int(hi[0] - lo[0]), int(hi[1] - lo[1])
                pts -= lo << _SHIFT  # exact: a whole-pixel shift of the fixed-point vertices
            else:  # nothing inside the picture
                w = h = 1
        lim = (1 << 30)
        pts = np.clip(pts, -lim, lim).astype(np.int32)
        ids = np.zeros((h, w), np.int32)
        n = len(order)
        # one fill per triangle, far to near (map: the calls without a Python loop body)
        collections.deque(map(cv2.fillConvexPoly, itertools.repeat(ids, n), pts, (order + 1).tolist(),
                              itertools.repeat(cv2.LINE_8, n), itertools.repeat(_SHIFT, n)), maxlen=0)
    else:
        ids = np.zeros((1, 1) if crop else (h, w), np.int32)
    return MeshMap(ids, scale, uv, z, front, origin)


def barycentric_in(uv_tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (N, 3) of points ``p`` (N, 2) in 2D triangles ``uv_tri`` (N, 3, 2), clamped to the
    triangle (points slightly outside because of map quantisation are moved onto it)."""
    a, b, c = uv_tri[:, 0], uv_tri[:, 1], uv_tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bary = np.stack([1 - l1 - l2, l1, l2], axis=1)
    bary = np.clip(bary, 0.0, 1.0)
    return bary / np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)

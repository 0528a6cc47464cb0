"""Silhouette features: outer contour of the rendered model matched to image edges by a 1-D normal search.

Steps (thesis): render the mesh map of the model at the current pose (``facecore.track.meshmap``), binarise
it, extract the outer contour, sample it with a fixed step (``step_px`` image pixels), drop samples whose nearest
vertex of the triangle under them is on the artificial contour (neck cut, scalp, ears) or is not a silhouette
candidate, and search the image along the contour normal (+-``search_px``) for the strongest intensity edge. Each
match is a 2D-3D correspondence: the surface point under the sample (barycentric in its projected triangle) <->
the image edge point.
Units: image pixels; vertices of the tracker's model.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .deformable import DeformableModel, SurfacePoints
from .meshmap import MeshMap


@dataclass
class SilhouetteMatches:
    points: SurfacePoints  # the surface points under the contour samples
    uv: np.ndarray  # (N, 2) matched image edge positions, px
    model_uv: np.ndarray  # (N, 2) contour sample positions of the model, px
    normal: np.ndarray  # (N, 2) outward unit normals
    strength: np.ndarray  # (N,) edge strength (grey levels / px)
    n_samples: int = 0  # contour samples searched (matched or not)


def contour_samples(mm: MeshMap, step_px: float = 6.0):
    """Outer contour samples of the mesh map: positions (N, 2) image px, outward normals (N, 2), triangle ids.

    A cropped map (``MeshMap.origin``) gives the same samples as the whole map when its margin holds the outward
    probes (``render(..., crop=True)``'s default margin does)."""
    mask = (mm.ids > 0).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64)
    c = max(contours, key=len)[:, 0, :].astype(np.float64)  # map px
    n = len(c)
    if n < 12:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64)
    step = max(1, int(round(step_px * mm.scale)))
    idx = np.arange(0, n, step)
    k = max(2, step)
    tang = c[(idx + k) % n] - c[(idx - k) % n]
    tang /= np.linalg.norm(tang, axis=1, keepdims=True) + 1e-12
    nrm = np.stack([tang[:, 1], -tang[:, 0]], axis=1)
    p = c[idx]
    # orient outwards: the point a little along the normal should be background
    h, w = mask.shape
    probe = np.rint(p + 2.5 * nrm).astype(np.int64)
    probe[:, 0] = np.clip(probe[:, 0], 0, w - 1)
    probe[:, 1] = np.clip(probe[:, 1], 0, h - 1)
    inside = mask[probe[:, 1], probe[:, 0]] > 0
    nrm[inside] *= -1
    tri = mm.ids[p[:, 1].astype(np.int64), p[:, 0].astype(np.int64)].astype(np.int64) - 1
    if mm.origin != (0, 0):
        p = p + np.array(mm.origin, np.float64)
    return p / mm.scale, nrm, tri


def _nearest_vertices(mm: MeshMap, model: DeformableModel, p: np.ndarray, tri: np.ndarray):
    """For contour samples ``p`` (N, 2) px on triangles ``tri`` (N,): the triangles' vertex ids (N, 3) and whether
    the nearest of them in the image is a silhouette candidate off the artificial contour (N,) bool."""
    tv = model.triangles[tri]
    d = np.linalg.norm(mm.uv[tv] - p[:, None, :], axis=2)
    vert = tv[np.arange(len(tv)), np.argmin(d, axis=1)]
    allowed = np.zeros(model.n_vertices, bool)
    allowed[model.silhouette_vertices] = True
    allowed &= ~model.artificial
    return tv, allowed[vert]


def match_silhouette(gray: np.ndarray, mm: MeshMap, model: DeformableModel, *, step_px: float = 6.0,
                     search_px: float = 8.0, min_strength: float = 6.0) -> SilhouetteMatches:
    """Silhouette correspondences in the grey image ``gray`` (H, W) uint8 for the mesh map ``mm``; the 3D side of
    a match is the surface point under the contour sample."""
    p, nrm, tri = contour_samples(mm, step_px)
    empty = SilhouetteMatches(SurfacePoints.vertices([]), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                              np.zeros(0))
    ok = tri >= 0
    if not ok.any():
        return empty
    p, nrm, tri = p[ok], nrm[ok], tri[ok]
    tv, keep = _nearest_vertices(mm, model, p, tri)
    # the image border is not an edge of the face
    H, W = gray.shape[:2]
    margin = search_px + 2
    keep &= (p[:, 0] > margin) & (p[:, 0] < W - 1 - margin) & (p[:, 1] > margin) & (p[:, 1] < H - 1 - margin)
    if not keep.any():
        return empty
    p, nrm, tv_keep = p[keep], nrm[keep], tv[keep]
    L = max(2, int(np.ceil(search_px)))
    t = np.arange(-L, L + 1, dtype=np.float32)
    xs = (p[:, 0:1] + nrm[:, 0:1] * t).astype(np.float32)
    ys = (p[:, 1:2] + nrm[:, 1:2] * t).astype(np.float32)
    prof = cv2.remap(gray, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    prof = cv2.GaussianBlur(prof, (3, 1), 0)
    grad = np.abs(prof[:, 2:] - prof[:, :-2]) * 0.5  # at t[1:-1]
    # prefer edges near the predicted contour (a mild distance penalty)
    tt = t[1:-1]
    score = grad * (1.0 - 0.3 * (np.abs(tt) / L))[None, :]
    j = np.argmax(score, axis=1)
    strength = grad[np.arange(len(j)), j]
    good = strength >= min_strength
    off = tt[j]
    uv = p + nrm * off[:, None]
    # the surface point under the contour sample (barycentric in its projected triangle), so the 2D residual of a
    # match is along the contour normal only; the nearest vertex instead adds its tangential offset from the
    # sample (several px on the tracking mesh) to every residual
    pts = _surface_points(mm, tv_keep[good], p[good])
    return SilhouetteMatches(pts, uv[good], p[good], nrm[good], strength[good], int(len(good)))


def _surface_points(mm: MeshMap, tv: np.ndarray, p: np.ndarray) -> SurfacePoints:
    """Barycentric surface points of the contour samples ``p`` (N, 2) px in their projected triangles ``tv``
    (N, 3), clipped to the triangle. Not ``meshmap.barycentric_in``: triangles on the outline are often seen
    edge-on (near-zero projected area), and those fall back to their first vertex here instead of being
    divided by a clamped area (which moves the rendered-clip rotation errors, ``tests/test_track_rendered.py``)."""
    a, b, c = mm.uv[tv[:, 0]], mm.uv[tv[:, 1]], mm.uv[tv[:, 2]]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    ok = np.abs(den) > 1e-9
    den = np.where(ok, den, 1.0)
    w1 = np.where(ok, (d11 * d20 - d01 * d21) / den, 0.0)
    w2 = np.where(ok, (d00 * d21 - d01 * d20) / den, 0.0)
    bary = np.clip(np.stack([1.0 - w1 - w2, w1, w2], axis=1), 0.0, None)
    bary /= np.maximum(bary.sum(1, keepdims=True), 1e-12)
    bary[~ok] = [1.0, 0.0, 0.0]
    return SurfacePoints(np.asarray(tv, np.int64), bary)

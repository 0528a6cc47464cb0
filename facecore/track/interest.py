"""Interest points: minimum-eigenvalue corners on the face, pyramidal Lucas-Kanade matching, back-projection.

* ``detect_corners``: ``cv2.goodFeaturesToTrack`` (Shi-Tomasi minimum-eigenvalue criterion, non-maximum
  suppression, minimum spacing) inside the face region of the mesh map.
* ``track``: ``cv2.calcOpticalFlowPyrLK`` with a forward-backward check (a point is kept when tracking it back
  lands within ``fb_px`` of where it started).
* ``backproject``: the 3D position of an image point on the fitted mesh: the triangle under it in the mesh map
  and its barycentric coordinates in the triangle's projection (a surface point, head frame).
All positions in image pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from .deformable import SurfacePoints
from .meshmap import MeshMap, barycentric_in

LK_PARAMS = dict(winSize=(15, 15), maxLevel=3,
                 criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))


def detect_corners(gray: np.ndarray, mask: np.ndarray, max_corners: int = 120, quality: float = 0.01,
                   min_distance: float = 6.0) -> np.ndarray:
    """(N, 2) float32 corners of ``gray`` inside ``mask`` (same size, nonzero = face).

    Only the bounding box of the mask is searched (the face is a small part of the picture), which gives the
    same corners as a full-image search up to the quality threshold being relative to the strongest corner in
    the box instead of the whole image.
    """
    m = mask.astype(np.uint8) * 255 if mask.dtype != np.uint8 else mask
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return np.zeros((0, 2), np.float32)
    x0, x1 = max(0, xs.min() - 3), min(gray.shape[1], xs.max() + 4)
    y0, y1 = max(0, ys.min() - 3), min(gray.shape[0], ys.max() + 4)
    pts = cv2.goodFeaturesToTrack(np.ascontiguousarray(gray[y0:y1, x0:x1]), maxCorners=int(max_corners),
                                  qualityLevel=quality, minDistance=float(min_distance),
                                  mask=np.ascontiguousarray(m[y0:y1, x0:x1]), blockSize=5, useHarrisDetector=False)
    if pts is None:
        return np.zeros((0, 2), np.float32)
    return (pts.reshape(-1, 2) + np.array([x0, y0], np.float32)).astype(np.float32)


def track(prev_gray: np.ndarray, gray: np.ndarray, pts: np.ndarray, init: np.ndarray | None = None,
          fb_px: float = 1.0):
    """Match ``pts`` (N, 2) of ``prev_gray`` into ``gray``. Returns ``(new_pts (N, 2), ok (N,) bool)``.

    ``init``: optional initial guesses (N, 2) in ``gray`` (e.g. projections under a predicted pose).
    """
    p0 = np.ascontiguousarray(pts, np.float32).reshape(-1, 1, 2)
    n = len(p0)
    if n == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    a, b = prev_gray, gray  # (OpenCV's Python binding does not accept prebuilt pyramids)
    if init is not None:
        p1 = np.ascontiguousarray(init, np.float32).reshape(-1, 1, 2).copy()
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, p1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK_PARAMS)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **LK_PARAMS)
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK_PARAMS)
    fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
    ok = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb < fb_px)
    h, w = gray.shape[:2]
    q = p1.reshape(-1, 2)
    ok &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return q, ok


def backproject(pts: np.ndarray, mm: MeshMap, triangles: np.ndarray):
    """Surface points under image points ``pts`` (N, 2) px. Returns ``(SurfacePoints of the hits, hit (N,) bool)``."""
    t = mm.triangle_at(pts)
    hit = t >= 0
    tv = triangles[t[hit]]
    bary = barycentric_in(mm.uv[tv], np.asarray(pts, float)[hit])
    return SurfacePoints(tv, bary), hit

"""Interest points: minimum-eigenvalue corners on the face, pyramidal Lucas-Kanade matching, back-projection.

* ``detect_corners``: ``cv2.goodFeaturesToTrack`` (Shi-Tomasi minimum-eigenvalue criterion, non-maximum
  suppression, minimum spacing) inside the face region of the mesh map.
* ``track``: ``cv2.calcOpticalFlowPyrLK`` with a forward-backward check (a point is kept when tracking it back
  lands within ``fb_px`` of where it started); on a large picture with a small face, on the face's region only.
* ``backproject``: the 3D position of an image point on the fitted mesh: the triangle under it in the mesh map
  and its barycentric coordinates in the triangle's projection (a surface point, head frame).
All positions in image pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from .deformable import SurfacePoints
from .meshmap import MeshMap, barycentric_in, render

# (a smaller window is cheaper per point but loses blink amplitude at 640x480: bench/bench_fidelity.py)
LK_PARAMS = dict(winSize=(15, 15), maxLevel=3,
                 criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))


def detect_corners(gray: np.ndarray, mask: np.ndarray, max_corners: int = 120, quality: float = 0.01,
                   min_distance: float = 6.0, origin: tuple = (0, 0)) -> np.ndarray:
    """(N, 2) float32 corners of ``gray`` inside ``mask`` (nonzero = face).

    ``mask`` covers ``gray[oy:oy + h, ox:ox + w]`` for ``origin = (ox, oy)`` (the whole image by default; a mask
    of the face's bounding box is enough).
    Only the bounding box of the mask is searched (the face is a small part of the picture), which gives the
    same corners as a full-image search up to the quality threshold being relative to the strongest corner in
    the box instead of the whole image.
    """
    m = mask.astype(np.uint8) * 255 if mask.dtype != np.uint8 else mask
    bx, by, bw, bh = cv2.boundingRect(m)
    if bw == 0 or bh == 0:
        return np.zeros((0, 2), np.float32)
    ox, oy = int(origin[0]), int(origin[1])
    H, W = gray.shape[:2]
    x0, x1 = max(0, ox + bx - 3), min(W, ox + bx + bw + 3)
    y0, y1 = max(0, oy + by - 3), min(H, oy + by + bh + 3)
    mh, mw = m.shape
    if x0 >= ox and y0 >= oy and x1 <= ox + mw and y1 <= oy + mh:
        sub = m[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
    else:  # the search box reaches beyond the mask: pad it with background
        sub = np.zeros((y1 - y0, x1 - x0), np.uint8)
        sx0, sy0 = max(x0, ox), max(y0, oy)
        sx1, sy1 = min(x1, ox + mw), min(y1, oy + mh)
        sub[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = m[sy0 - oy:sy1 - oy, sx0 - ox:sx1 - ox]
    pts = cv2.goodFeaturesToTrack(np.ascontiguousarray(gray[y0:y1, x0:x1]), maxCorners=int(max_corners),
                                  qualityLevel=quality, minDistance=float(min_distance),
                                  mask=np.ascontiguousarray(sub), blockSize=5, useHarrisDetector=False)
    if pts is None:
        return np.zeros((0, 2), np.float32)
    return (pts.reshape(-1, 2) + np.array([x0, y0], np.float32)).astype(np.float32)


def face_corners(gray: np.ndarray, V: np.ndarray, triangles: np.ndarray, R, T, camera, allowed=None,
                 max_corners: int = 100, min_distance: float = 6.0, erode_px: int = 5):
    """Corners on the face at pose (R, T) and their surface points: ``(pts (N, 2) float32, SurfacePoints)``.

    The mesh map of the ``allowed`` triangles is rendered over the face's bounding box only, eroded by
    ``erode_px``, searched by ``detect_corners`` and the corners back-projected onto it (``backproject``); the
    same corners and points as with a full-frame map.
    """
    mm = render(V, triangles, R, T, camera, scale=1.0, allowed=allowed, crop=True, margin=erode_px)
    mask = cv2.erode((mm.ids > 0).astype(np.uint8), np.ones((erode_px, erode_px), np.uint8))
    pts = detect_corners(gray, mask, max_corners, min_distance=min_distance, origin=mm.origin)
    surf, hit = backproject(pts, mm, triangles)
    return pts[hit], surf


#: Margin (px) of the LK region (``match_lk(..., margin=...)``) around the points and their initial guesses, for the
#: motion between the frames and the window. Matches on the region differ from whole-image LK only by the pyramid's
#: border handling at the region's edge (hundredths of a pixel at most; ``tests/test_track_fastpaths.py``).
LK_MARGIN_PX = 64
#: ``margin="auto"`` uses the region when it is at most this fraction of the picture (a small face in a large frame,
#: where building the whole images' pyramids is most of the work); otherwise the whole images (the result is then
#: the same as ``margin=None``).
LK_AUTO_MAX_AREA = 0.5


def _roi(shape, margin, *point_sets):
    """(x0, y0, x1, y1) of the points' bounding box grown by ``margin``, clipped to the image."""
    h, w = shape[:2]
    p = np.concatenate([q.reshape(-1, 2) for q in point_sets])
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p):
        return 0, 0, w, h
    x0, y0 = np.floor(p.min(axis=0)).astype(int) - margin
    x1, y1 = np.ceil(p.max(axis=0)).astype(int) + margin + 1
    # corner on the pyramid's grid (a multiple of 2^maxLevel): the sub-image's pyramid levels then sample the same
    # pixels as the whole image's (an odd offset shifts every pyramidDown and moves matches by up to 0.1 px)
    a = 1 << LK_PARAMS["maxLevel"]
    x0, y0 = (max(0, x0) // a) * a, (max(0, y0) // a) * a
    return x0, y0, min(w, x1), min(h, y1)


def match_lk(prev_gray: np.ndarray, gray: np.ndarray, pts: np.ndarray, init: np.ndarray | None = None,
             fb_px: float = 1.0, margin: int | str | None = "auto"):
    """Match ``pts`` (N, 2) of ``prev_gray`` into ``gray`` by pyramidal Lucas-Kanade. Returns ``(new_pts (N, 2),
    ok (N,) bool)``; ``ok``: found both ways, the backward match within ``fb_px`` px of the start, inside the image.

    ``init``: optional initial guesses (N, 2) in ``gray`` (e.g. projections under a predicted pose).
    ``margin``: an int: LK runs on the same sub-image of both frames, the bounding box of ``pts`` and ``init``
    grown by ``margin`` px (the pyramids and image derivatives are built on that region only); None = the whole
    images; ``"auto"`` (default) = ``LK_MARGIN_PX`` when that region is at most ``LK_AUTO_MAX_AREA`` of the
    picture, else the whole images.
    """
    p0 = np.ascontiguousarray(pts, np.float32).reshape(-1, 1, 2)
    n = len(p0)
    if n == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    h, w = gray.shape[:2]
    p1 = None if init is None else np.ascontiguousarray(init, np.float32).reshape(-1, 1, 2).copy()
    x0 = y0 = 0
    a, b = prev_gray, gray  # (OpenCV's Python binding does not accept prebuilt pyramids)
    if margin is not None:
        auto = margin == "auto"
        x0, y0, x1, y1 = _roi(gray.shape, LK_MARGIN_PX if auto else int(margin), p0, *(() if p1 is None else (p1,)))
        if auto and (x1 - x0) * (y1 - y0) > LK_AUTO_MAX_AREA * w * h:
            x0, y0, x1, y1 = 0, 0, w, h
        if (x0, y0, x1, y1) != (0, 0, w, h):
            a, b = prev_gray[y0:y1, x0:x1], gray[y0:y1, x0:x1]
            off = np.array([x0, y0], np.float32)
            p0 = p0 - off
            if p1 is not None:
                p1 -= off
    if p1 is not None:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, p1, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK_PARAMS)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **LK_PARAMS)
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **LK_PARAMS)
    fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
    ok = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb < fb_px)
    q = p1.reshape(-1, 2) + np.array([x0, y0], np.float32)
    ok &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return q, ok


def backproject(pts: np.ndarray, mm: MeshMap, triangles: np.ndarray):
    """Surface points under image points ``pts`` (N, 2) px. Returns ``(SurfacePoints of the hits, hit (N,) bool)``."""
    t = mm.triangle_at(pts)
    hit = t >= 0
    tv = triangles[t[hit]]
    bary = barycentric_in(mm.uv[tv], np.asarray(pts, float)[hit])
    return SurfacePoints(tv, bary), hit

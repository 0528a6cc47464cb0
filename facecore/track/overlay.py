"""Overlay drawing for people to look at: projected mesh, semantic / silhouette / interest features, status.

Colours (BGR): mesh grey-green, semantic landmarks yellow, silhouette matches magenta, interest points cyan;
status text green (ok / reinit), orange (low confidence) or red (lost). Coordinates are image pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

_STATUS_COLOUR = {"ok": (0, 200, 0), "reinit": (0, 255, 255), "low_confidence": (0, 140, 255), "lost": (0, 0, 255)}


def draw(image: np.ndarray, result, triangles: np.ndarray | None = None) -> np.ndarray:
    """A BGR copy of ``image`` with ``result`` (a tracker FrameResult made with ``debug=True``) drawn on it."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    dbg = getattr(result, "debug", {}) or {}
    mesh = dbg.get("mesh_uv")
    if mesh is not None and triangles is not None and np.isfinite(mesh).all():
        edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
        edges = np.unique(np.sort(edges, axis=1), axis=0)
        segs = np.rint(mesh[edges] * 16).astype(np.int32)
        cv2.polylines(out, list(segs), False, (90, 160, 90), 1, cv2.LINE_AA, shift=4)
    for key, colour, r in (("interest", (255, 255, 0), 2), ("silhouette", (255, 0, 255), 2),
                           ("semantic", (0, 255, 255), 2)):
        pts = dbg.get(key)
        if pts is None:
            continue
        for x, y in np.asarray(pts, float):
            if np.isfinite(x) and np.isfinite(y):
                cv2.circle(out, (int(round(x)), int(round(y))), r, colour, -1, cv2.LINE_AA)
    lm = np.asarray(result.landmarks, float)
    if np.isfinite(lm).all():
        for x, y in lm:
            cv2.circle(out, (int(round(x)), int(round(y))), 1, (0, 0, 255), -1)
    colour = _STATUS_COLOUR.get(result.status, (255, 255, 255))
    txt = f"#{result.index} {result.status} w={result.confidence:.2f}"
    if np.isfinite(result.rotation_deg).all():
        p, y, r = result.rotation_deg
        txt += f" p{p:+.0f} y{y:+.0f} r{r:+.0f}"
    cv2.putText(out, txt, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, txt, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    return out

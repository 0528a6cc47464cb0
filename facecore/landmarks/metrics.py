"""Landmark error measures (pixels in, fractions out)."""

from __future__ import annotations

import numpy as np

__all__ = ["nme", "outer_eye_corners", "interocular"]

# iBUG 68-point scheme, 0-based: 36 = the subject's right eye outer corner (image left),
# 45 = the subject's left eye outer corner (image right).
OUTER_EYE_CORNERS_68 = (36, 45)


def outer_eye_corners(points) -> tuple:
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[-2:] != (68, 2):
        raise ValueError(f"outer-eye-corner normalisation needs 68 points, got {pts.shape}")
    return pts[..., OUTER_EYE_CORNERS_68[0], :], pts[..., OUTER_EYE_CORNERS_68[1], :]


def interocular(points) -> np.ndarray:
    """Outer-eye-corner distance of (..., 68, 2) points, pixels."""
    a, b = outer_eye_corners(points)
    return np.linalg.norm(a - b, axis=-1)


def nme(pred, truth, norm=None) -> np.ndarray:
    """Normalised mean error: mean point-to-point distance / outer-eye-corner distance of ``truth``
    (300-W convention), as a fraction (multiply by 100 for %). Works on (68, 2) or (N, 68, 2)."""
    p = np.asarray(pred, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    if p.shape != t.shape:
        raise ValueError(f"shapes differ: {p.shape} vs {t.shape}")
    d = np.linalg.norm(p - t, axis=-1).mean(axis=-1)
    n = interocular(t) if norm is None else np.asarray(norm, dtype=np.float64)
    return d / n

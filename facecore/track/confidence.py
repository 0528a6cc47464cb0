"""Per-frame tracking confidence of the thesis: ``w = exp(-(1/N) sum_i rho(||r_i||^2))``.

``r_i`` are the final reprojection residuals of the frame's correspondences divided by the residual unit
(``facecore.track.robust``: ``unit_mm`` millimetres on the face at the head's depth, in pixels), so the
threshold is meaningful at any resolution. All correspondences offered to the frame's fit count, the ones
rejected as outliers included (their residual is above T, so they count with ``rho = 2 T``): an occluded or
wrongly tracked face lowers the confidence even if the kept inliers fit. ``w`` is in (0, 1];
frames below ``facecore.track.trackfile.LOW_CONFIDENCE`` (the thesis value) are flagged.

The tracker then adjusts it for what the residuals cannot see: ``image_support`` (the interest/silhouette match
rate), ``has_texture`` (a blank picture) and ``is_flip`` (a fit that turned the head away).
"""

from __future__ import annotations

import cv2
import numpy as np

from .pose import rotation_angle_deg
from .robust import DEFAULT_T, rho


def confidence(r2: np.ndarray, T: float = DEFAULT_T) -> float:
    """Confidence in (0, 1] from squared normalised residuals ``r2`` (N,); 0.0 when N == 0. Non-finite residuals
    count as outliers."""
    r2 = np.asarray(r2, dtype=np.float64)
    if r2.size == 0:
        return 0.0
    r2 = np.where(np.isfinite(r2), r2, np.inf)
    return float(np.exp(-float(rho(r2, T).mean())))


def image_support(attempted: int, matched: int, min_fraction: float) -> float:
    """Factor in [0, 1] on a tracked frame's confidence from its interest/silhouette match counts.

    Semantic points alone always agree with the model they were seeded from (even on a black frame), so the
    confidence is scaled down when fewer than ``min_fraction`` of the attempted matches succeed; 1.0 with fewer
    than 10 attempts (too few to judge).
    """
    if attempted < 10:
        return 1.0
    return min(1.0, (matched / attempted) / min_fraction)


def has_texture(gray: np.ndarray, uv: np.ndarray, min_std: float = 4.0) -> bool:
    """Whether the grey image (H, W) uint8 has texture (standard deviation >= ``min_std`` grey levels) in the box of
    the points ``uv`` (N, 2) px clipped to the image; False for a box under 2 px or a blank or black picture."""
    h, w = gray.shape[:2]
    x0, y0 = np.clip(np.floor(uv.min(0)).astype(int), 0, [w - 1, h - 1])
    x1, y1 = np.clip(np.ceil(uv.max(0)).astype(int) + 1, 1, [w, h])
    if x1 - x0 < 2 or y1 - y0 < 2:
        return False
    return float(cv2.meanStdDev(gray[y0:y1, x0:x1])[1][0, 0]) >= min_std


def is_flip(R: np.ndarray, R_start: np.ndarray, max_turn_deg: float = 60.0) -> bool:
    """Whether a fitted rotation ``R`` (3, 3) (``X_cam = R X_head + T``) is not a valid track: the face points away
    from the camera (``R[2, 2] > 0.3``, head +z towards camera +z) or it turned more than ``max_turn_deg`` degrees
    from the frame's start ``R_start`` in one frame."""
    return bool(R[2, 2] > 0.3 or rotation_angle_deg(R, R_start) > max_turn_deg)

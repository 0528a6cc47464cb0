"""The truncated robust function of the tracker and the resolution-independent residual unit.

The thesis scores reprojection residuals with ``rho(r) = r if r < T else 2 T`` (T = 6), applied to the *squared*
residual. Pixels are not comparable between a 176x144 and a 1280x720 video, so every residual is first divided by
a **residual unit** in pixels: the image length of ``unit_mm`` millimetres on the face at the head's depth,
``unit_px = max(f * unit_mm / z, MIN_UNIT_PX)``. With the default ``unit_mm = 4`` a residual of one unit is 4 mm on the face,
whatever the resolution or the distance to the camera, and ``T = 6`` makes every correspondence further than
``sqrt(6) * 4 = 9.8`` mm from its image match an outlier.
"""

from __future__ import annotations

import numpy as np

#: Truncation threshold of rho on the squared normalised residual (the thesis value).
DEFAULT_T = 6.0
#: Millimetres on the face that make one residual unit.
DEFAULT_UNIT_MM = 4.0
#: Floor of the residual unit in pixels: feature localisation does not get better than about a pixel, however
#: small the face is in the image.
MIN_UNIT_PX = 2.0


def rho(r2: np.ndarray, T: float = DEFAULT_T) -> np.ndarray:
    """Truncated robust function on squared normalised residuals: ``r2`` if ``r2 < T`` else ``2 T``."""
    r2 = np.asarray(r2, dtype=np.float64)
    return np.where(r2 < T, r2, 2.0 * T)


def unit_px(focal_px: float, depth_mm, unit_mm: float = DEFAULT_UNIT_MM, min_px: float = MIN_UNIT_PX):
    """Pixel length of ``unit_mm`` mm on the face at ``depth_mm`` (scalar or array, > 0), at least ``min_px``; a
    Python float for a scalar depth (the per-frame solvers call it for one depth)."""
    if np.ndim(depth_mm) == 0:
        return max(focal_px * unit_mm / max(float(depth_mm), 1e-6), min_px)
    return np.maximum(focal_px * unit_mm / np.maximum(np.asarray(depth_mm, dtype=np.float64), 1e-6), min_px)


def normalised_sq(res_px: np.ndarray, unit: float | np.ndarray) -> np.ndarray:
    """Squared normalised residuals ``||res_px||^2 / unit^2`` for (N, 2) pixel residuals."""
    res_px = np.asarray(res_px, dtype=np.float64)
    return np.einsum("...i,...i->...", res_px, res_px) / np.square(unit)

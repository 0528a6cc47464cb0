"""Per-frame tracking confidence of the thesis: ``w = exp(-(1/N) sum_i rho(||r_i||^2))``.

``r_i`` are the final reprojection residuals of the frame's correspondences divided by the residual unit
(``facecore.track.robust``: ``unit_mm`` millimetres on the face at the head's depth, in pixels), so the
threshold is meaningful at any resolution. All correspondences offered to the frame's fit count, the ones
rejected as outliers included (their residual is above T, so they count with ``rho = 2 T``): an occluded or
wrongly tracked face lowers the confidence even if the kept inliers fit. ``w`` is in (0, 1];
frames below ``LOW_CONFIDENCE`` (0.35, the thesis value) are flagged.
"""

from __future__ import annotations

import numpy as np

from .robust import DEFAULT_T, rho

LOW_CONFIDENCE = 0.35


def confidence(r2: np.ndarray, T: float = DEFAULT_T, weights: np.ndarray | None = None) -> float:
    """Confidence in (0, 1] from squared normalised residuals ``r2`` (N,); 0.0 when N == 0.

    ``weights`` (N,) give a weighted mean of rho (None = plain mean). Non-finite residuals count as outliers.
    """
    r2 = np.asarray(r2, dtype=np.float64)
    if r2.size == 0:
        return 0.0
    r2 = np.where(np.isfinite(r2), r2, np.inf)
    rr = rho(r2, T)
    if weights is None:
        m = float(rr.mean())
    else:
        w = np.asarray(weights, dtype=np.float64)
        m = float((rr * w).sum() / max(w.sum(), 1e-12))
    return float(np.exp(-m))

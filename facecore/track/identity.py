"""Identity coefficients estimated over several frames with constant memory.

Each accepted frame contributes the thesis linear system for the identity coefficients (``facecore.track.
shape.linear_system`` with the identity basis) at its fitted pose, with its fitted expression moved to the
right-hand side: ``M_id a_id = b - M_exp a_exp``. The normal equations are summed over frames
(``H = sum M^T W M``, ``g = sum M^T W r``), so the memory is O(K_id^2) whatever the number of frames, and the
identity is ``(H + beta_id diag(1/sigma^2)) a_id = g``. Frames at different head poses make depth-related
identity components observable that a single frontal frame cannot pin down.
"""

from __future__ import annotations

import numpy as np

from .deformable import DeformableModel
from .shape import linear_system


class IdentityAccumulator:
    def __init__(self, model: DeformableModel, beta_id: float = 8.0):
        self.model = model
        self.beta_id = float(beta_id)
        K = model.k_id
        self.H = np.zeros((K, K))
        self.g = np.zeros(K)
        self.n_frames = 0

    def add(self, corr, active, R, T, a_exp, camera) -> None:
        """Add one frame: ``corr`` (fit.Correspondences), ``active`` (N,) bool mask of kept correspondences."""
        idx = np.flatnonzero(active)
        if len(idx) < 6:
            return
        pts = corr.points.subset(idx)
        uv = corr.uv[idx]
        w = corr.weight[idx]
        base = pts.eval(self.model.mean) + np.einsum("nkd,k->nd", pts.basis(self.model.exp_basis), a_exp)
        M, b, tz = linear_system(R, T, camera.focal_px, camera.cx, camera.cy, base, pts.basis(self.model.id_basis),
                                 uv)
        rw = np.repeat(w / np.square(tz), 2)
        self.H += (M * rw[:, None]).T @ M
        self.g += (M * rw[:, None]).T @ b
        self.n_frames += 1

    def solve(self) -> np.ndarray:
        """Current identity estimate (K_id,); zeros before any frame."""
        P = self.beta_id / np.square(self.model.id_sigma)
        return np.linalg.solve(self.H + np.diag(P), self.g)

"""Robust initial pose: repeated random 4-point minimal pose estimates scored with the truncated rho.

Each hypothesis is a POSIT solution on 4 randomly drawn 2D-3D correspondences (vectorised over all hypotheses);
it is scored by ``sum_i rho(||r_i||^2 / unit^2)`` over *all* correspondences (``facecore.track.robust``). Extra
candidate poses (the previous frame's pose, a motion prediction) compete with the random hypotheses. The best
one is refined by robust LM on its inliers (``facecore.track.pose.refine_pose``).

Units: ``X`` (N, 3) head frame mm, ``uv`` (N, 2) pixels, poses ``X_cam = R X + T``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .pose import refine_pose
from .posit import posit_batch
from .robust import DEFAULT_T, DEFAULT_UNIT_MM, normalised_sq, rho, unit_px


@dataclass
class RansacResult:
    R: np.ndarray
    T: np.ndarray
    inliers: np.ndarray  # (N,) bool
    score: float  # robust cost of the refined pose
    n_hypotheses: int
    from_candidate: bool  # the winning hypothesis was one of the supplied candidates


def _score(R, T, X, uv, camera, T_rho, unit_mm):
    """Robust cost of S poses on all points: R (S,3,3), T (S,3) -> (S,)."""
    Xc = np.matmul(X, np.swapaxes(R, 1, 2)) + T[:, None, :]  # (S, N, 3)
    z = Xc[..., 2]
    front = z > 0
    iz = 1.0 / np.where(front, z, 1.0)
    du = camera.focal_px * Xc[..., 0] * iz + camera.cx - uv[None, :, 0]
    dv = camera.focal_px * Xc[..., 1] * iz + camera.cy - uv[None, :, 1]
    unit = unit_px(camera.focal_px, np.maximum(T[:, 2], 1e-6), unit_mm)[:, None]
    r2 = (du * du + dv * dv) / unit ** 2
    r2 = np.where(np.isfinite(r2) & front, r2, np.inf)
    return rho(r2, T_rho).sum(axis=1)


def ransac_pose(X, uv, camera, *, n_hypotheses: int = 64, candidates=(), rng=None, T_rho=DEFAULT_T,
                unit_mm=DEFAULT_UNIT_MM, refine_iters: int = 10, reference=None,
                max_rotation_change_deg: float = 60.0, max_facing: float = 0.3) -> RansacResult:
    """Robust pose from correspondences with gross outliers; see the module docstring.

    ``candidates``: iterable of ``(R, T)`` poses that compete with the random hypotheses.
    ``reference``: optional ``(R, T)`` (the previous frame); random hypotheses rotated by more than
    ``max_rotation_change_deg`` from it are discarded (a head does not turn that far between two frames).
    Hypotheses whose face points away from the camera (camera z component of the head's +z axis above
    ``max_facing``; a profile view is 0) are discarded: they are the mirror solutions of 4-point POSIT.
    ``rng``: ``numpy.random.Generator`` (seeded by the caller for reproducibility).
    Raises ``ValueError`` with fewer than 4 correspondences.
    """
    X = np.asarray(X, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    N = len(X)
    if N < 4:
        raise ValueError(f"ransac_pose needs at least 4 correspondences, got {N}")
    rng = np.random.default_rng(0) if rng is None else rng
    cand = [(np.asarray(R, float), np.asarray(T, float)) for R, T in candidates]
    Rs, Ts = [], []
    if n_hypotheses > 0:
        idx = np.argpartition(rng.random((n_hypotheses, N)), 4, axis=1)[:, :4]
        Rh, Th, ok = posit_batch(X[idx], camera.normalised(uv)[idx], iters=10)
        ok &= Rh[:, 2, 2] < max_facing
        if reference is not None:
            c = (np.einsum("sij,ij->s", Rh, np.asarray(reference[0], float)) - 1.0) / 2.0
            ok &= c > np.cos(np.radians(max_rotation_change_deg))
        Rs.append(Rh[ok])
        Ts.append(Th[ok])
    n_rand = sum(len(r) for r in Rs)
    if cand:
        Rs.append(np.stack([c[0] for c in cand]))
        Ts.append(np.stack([c[1] for c in cand]))
    if not Rs or sum(len(r) for r in Rs) == 0:
        raise ValueError("ransac_pose: no valid hypothesis (degenerate points and no candidate pose)")
    R_all = np.concatenate(Rs)
    T_all = np.concatenate(Ts)
    scores = _score(R_all, T_all, X, uv, camera, T_rho, unit_mm)
    best = int(np.argmin(scores))
    R, T, inl, r2 = refine_pose(R_all[best], T_all[best], X, uv, camera, T_rho=T_rho, unit_mm=unit_mm,
                                iters=refine_iters)
    score = float(rho(r2, T_rho).sum())
    return RansacResult(R, T, inl, score, len(R_all), best >= n_rand)

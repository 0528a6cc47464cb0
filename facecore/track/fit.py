"""Hierarchical two-stage estimation of one frame: pose given shape, shape given pose, iterated.

Stage 1 (rigid): ``Q = {R, T}`` by robust LM on the reprojection error of all active correspondences with the
current shape (``facecore.track.pose.refine_pose``, truncated rho). Stage 2 (non-rigid): the shape
coefficients by the linear thesis system at the new pose (``facecore.track.shape``). The two alternate until the
pose changes by less than ``tol_deg`` / ``tol_mm`` (at most ``max_iters``, 10 as in the thesis).
Correspondences whose residual stays above the threshold for two consecutive iterations are rejected for
the rest of the frame. Identity coefficients are estimated together with the expression only when
``fit_identity`` is set (initialisation); otherwise they are held and only the expression varies.

Units: head frame mm, pixels, ``X_cam = R X_head + T``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from .confidence import confidence
from .deformable import DeformableModel, SurfacePoints
from .pose import refine_pose, rotation_angle_deg
from .robust import DEFAULT_T, DEFAULT_UNIT_MM
from .shape import fit_shape

KIND_SEMANTIC, KIND_SILHOUETTE, KIND_INTEREST = 0, 1, 2
KIND_NAMES = ("semantic", "silhouette", "interest")


@dataclass
class Correspondences:
    """2D-3D correspondences of one frame: surface points, their image positions (px), kind and weight."""

    points: SurfacePoints
    uv: np.ndarray  # (N, 2) px
    kind: np.ndarray  # (N,) int8, KIND_*
    weight: np.ndarray  # (N,) >= 0

    def __len__(self) -> int:
        return len(self.uv)

    @staticmethod
    def make(points: SurfacePoints, uv, kind: int, weight: float = 1.0) -> "Correspondences":
        n = len(points)
        return Correspondences(points, np.asarray(uv, float).reshape(n, 2), np.full(n, kind, np.int8),
                               np.full(n, float(weight)))

    @staticmethod
    def concat(parts) -> "Correspondences":
        parts = [p for p in parts if p is not None and len(p)]
        if not parts:
            return Correspondences(SurfacePoints.concat([]), np.zeros((0, 2)), np.zeros(0, np.int8), np.zeros(0))
        return Correspondences(SurfacePoints.concat([p.points for p in parts]),
                               np.concatenate([p.uv for p in parts]), np.concatenate([p.kind for p in parts]),
                               np.concatenate([p.weight for p in parts]))

    def subset(self, idx) -> "Correspondences":
        return Correspondences(self.points.subset(idx), self.uv[idx], self.kind[idx], self.weight[idx])


@dataclass
class FitConfig:
    T_rho: float = DEFAULT_T
    unit_mm: float = DEFAULT_UNIT_MM
    beta_exp: float = 2.0  # px^2 per sigma^2 (see facecore.track.shape)
    beta_id: float = 8.0
    max_iters: int = 10
    tol_deg: float = 0.02
    tol_mm: float = 0.05
    pose_iters: int = 6
    shape_iters: int = 3
    exp_temporal: float = 0.0  # extra pull of the expression towards the previous frame (px^2 / sigma^2)


@dataclass
class FitResult:
    R: np.ndarray
    T: np.ndarray
    a_id: np.ndarray
    a_exp: np.ndarray
    active: np.ndarray  # (N,) bool: correspondences kept (not rejected, inlier at the end)
    r2: np.ndarray  # (N,) squared normalised residuals at the final estimate
    iterations: int
    confidence: float
    exp_pts: np.ndarray  # (N, 3, K_exp) mm per unit: the expression basis at the correspondences

    def kept_counts(self, kind: np.ndarray) -> dict:
        return {name: int((self.active & (kind == k)).sum()) for k, name in enumerate(KIND_NAMES)}


def basis_at(model: DeformableModel, name: str, pts: SurfacePoints) -> np.ndarray:
    """(N, 3, K) basis vectors of ``model.<name>`` (``"exp_basis"`` / ``"id_basis"``, (K, V, 3)) at ``pts``,
    coordinate-major: ``basis_at(...)[n, d, k] == pts.basis(B)[n, k, d]``.

    One sparse (N, V) x (V, 3K) product with the barycentric weights; the (V, 3K) layout of the basis is made
    once per basis array and kept in ``model.extra`` (cheaper than gathering (K, N, C, 3) per frame).
    """
    B = getattr(model, name)
    cache = model.extra.setdefault("_basis_v3k", {})
    hit = cache.get(name)
    if hit is None or hit[0] is not B:
        hit = (B, np.ascontiguousarray(B.transpose(1, 2, 0)).reshape(B.shape[1], -1))
        cache[name] = hit
    flat = hit[1]
    N, C = pts.tri.shape
    W = sparse.csr_matrix((np.asarray(pts.bary, float).ravel(), np.asarray(pts.tri).ravel(),
                           np.arange(0, N * C + 1, C)), shape=(N, len(flat)))
    return np.asarray(W @ flat).reshape(N, 3, B.shape[0])


def rigid_weight(exp_pts: np.ndarray, exp_sigma: np.ndarray, rigid_mm: float) -> np.ndarray:
    """(N,) weight in ``(0, 1]`` of each point for a rigid pose: ``1 / (1 + v / rigid_mm^2)`` with ``v`` (mm^2) the
    variance of the point's position under the expression prior, ``sum_k sigma_k^2 |phi_k|^2`` (``exp_pts``
    (N, 3, K) mm per unit, ``exp_sigma`` (K,)). A point the expression can move by more than ``rigid_mm`` says
    little about the head's pose: a pose that used it fully could take a deformation for a head turn."""
    v = np.einsum("ndk,k->n", np.square(exp_pts), np.square(np.asarray(exp_sigma, float)))
    return 1.0 / (1.0 + v / float(rigid_mm) ** 2)


def fit_frame(model: DeformableModel, corr: Correspondences, camera, R, T, a_exp, *, a_id=None,
              fit_identity: bool = False, neutral: np.ndarray | None = None, cfg: FitConfig | None = None,
              pose_prior=None, exp_prev=None) -> FitResult:
    """Hierarchical robust fit of pose and shape to ``corr`` starting from ``(R, T, a_exp)``.

    ``a_id`` (K_id,) current identity (None = zeros); ``neutral`` may pass the precomputed identity shape.
    ``pose_prior``: optional ``(R_p, T_p, w_rot, w_trans)`` forwarded to ``refine_pose``.
    """
    cfg = cfg or FitConfig()
    N = len(corr)
    a_id = np.zeros(model.k_id) if a_id is None else np.asarray(a_id, float).copy()
    a_exp = np.asarray(a_exp, float).copy()
    R = np.asarray(R, float)
    T = np.asarray(T, float)
    if N < 4:
        raise ValueError(f"fit_frame needs at least 4 correspondences, got {N}")
    pts = corr.points
    exp_pts = basis_at(model, "exp_basis", pts)  # (N, 3, K_exp)
    if fit_identity:
        base = pts.eval(model.mean)
        basis3 = np.concatenate([basis_at(model, "id_basis", pts), exp_pts], axis=2)
        sigma = np.concatenate([model.id_sigma * np.sqrt(cfg.beta_exp / cfg.beta_id), model.exp_sigma])
        lower = upper = None
        if model.exp_lower is not None:
            lower = np.concatenate([np.full(model.k_id, -np.inf), model.exp_lower])
        if model.exp_upper is not None:
            upper = np.concatenate([np.full(model.k_id, np.inf), model.exp_upper])
        coeff = np.concatenate([a_id, a_exp])
    else:
        nv = model.neutral(a_id) if neutral is None else neutral
        base = pts.eval(nv)
        basis3 = exp_pts
        sigma = model.exp_sigma
        lower, upper = model.exp_lower, model.exp_upper
        coeff = a_exp
    prior_mean = None
    beta = cfg.beta_exp
    if exp_prev is not None and cfg.exp_temporal > 0 and not fit_identity:
        # pull towards zero with beta_exp and towards the previous frame with exp_temporal, combined
        beta = cfg.beta_exp + cfg.exp_temporal
        prior_mean = np.asarray(exp_prev, float) * (cfg.exp_temporal / beta)

    above = np.zeros(N, np.int8)
    rejected = np.zeros(N, bool)
    it = 0
    r2 = np.full(N, np.inf)
    for it in range(1, cfg.max_iters + 1):
        X = base + basis3 @ coeff
        w = np.where(rejected, 0.0, corr.weight)
        R_new, T_new, inl, r2 = refine_pose(R, T, X, corr.uv, camera, weights=w, T_rho=cfg.T_rho,
                                            unit_mm=cfg.unit_mm, iters=cfg.pose_iters, prior=pose_prior)
        dang = rotation_angle_deg(R, R_new)
        dT = float(np.linalg.norm(T_new - T))
        R, T = R_new, T_new
        coeff, act, r2s = fit_shape(R, T, camera, base, None, corr.uv, sigma, beta, weights=w,
                                    active=~rejected, lower=lower, upper=upper, T_rho=cfg.T_rho,
                                    unit_mm=cfg.unit_mm, iters=cfg.shape_iters, prior_mean=prior_mean,
                                    basis3=basis3)
        r2 = r2s
        above = np.where(r2 > cfg.T_rho, above + 1, 0).astype(np.int8)
        rejected |= above >= 2
        if it > 1 and dang < cfg.tol_deg and dT < cfg.tol_mm:
            break
    if fit_identity:
        a_id, a_exp = coeff[:model.k_id], coeff[model.k_id:]
    else:
        a_exp = coeff
    active = ~rejected & (r2 < cfg.T_rho)
    return FitResult(R, T, a_id, a_exp, active, r2, it, confidence(r2, cfg.T_rho), exp_pts)

"""Pose without a prior: POSIT (DeMenthon & Davis, batched over point sets) and ``solve_pnp`` (POSIT, then the
robust LM refinement of ``facecore.track.pose``).

Used by initialisation (``solve_pnp`` on the inner landmarks) and by the random 4-point hypotheses of
``facecore.track.ransac``. Frames and rotation conventions: ``facecore.track.pose`` (``X_cam = R X_head + T``,
head frame mm, image pixels).
"""

from __future__ import annotations

import numpy as np

from .pose import R0, orthonormalise, refine_pose, robust_cost
from .robust import DEFAULT_T, DEFAULT_UNIT_MM


def _cross(a, b):
    """Row-wise cross product of (S, 3) arrays (np.cross without its axis handling)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def posit_batch(X: np.ndarray, xn: np.ndarray, iters: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """POSIT (DeMenthon & Davis) on a batch of point sets.

    ``X`` (S, n, 3) head-frame mm, ``xn`` (S, n, 2) normalised image coordinates ((u - cx) / f, ...), n >= 4,
    points not coplanar. Returns ``R`` (S, 3, 3), ``T`` (S, 3) mm and ``ok`` (S,) bool (finite, in front of the
    camera). The first point of each set is the reference point.
    """
    X = np.asarray(X, dtype=np.float64)
    xn = np.asarray(xn, dtype=np.float64)
    S, n = X.shape[:2]
    A = X[:, 1:] - X[:, :1]  # (S, n-1, 3)
    B = np.linalg.pinv(A)  # (S, 3, n-1)
    x0 = xn[:, 0, 0][:, None]
    y0 = xn[:, 0, 1][:, None]
    eps = np.zeros((S, n - 1))
    xs, ys = xn[:, 1:, 0], xn[:, 1:, 1]
    # I and J of both image axes in one batched product: B (S, 3, n-1) @ [xp yp] (S, n-1, 2)
    P = np.empty((S, n - 1, 2))
    for _ in range(iters):
        e1 = 1 + eps
        np.multiply(xs, e1, out=P[:, :, 0])
        P[:, :, 0] -= x0
        np.multiply(ys, e1, out=P[:, :, 1])
        P[:, :, 1] -= y0
        IJ = np.matmul(B, P)  # (S, 3, 2)
        I, J = IJ[:, :, 0], IJ[:, :, 1]
        nI = np.sqrt(np.einsum("sk,sk->s", I, I))
        nJ = np.sqrt(np.einsum("sk,sk->s", J, J))
        s = np.sqrt(nI * nJ) + 1e-300
        i = I / (nI[:, None] + 1e-300)
        j = J / (nJ[:, None] + 1e-300)
        k = _cross(i, j)
        k /= np.sqrt(np.einsum("sk,sk->s", k, k))[:, None] + 1e-300
        Z0 = 1.0 / s
        eps = np.matmul(A, k[:, :, None])[:, :, 0] / Z0[:, None]
    Rm = np.stack([i, _cross(k, i), k], axis=1)
    Rm = orthonormalise(Rm)
    T = Z0[:, None] * np.stack([xn[:, 0, 0], xn[:, 0, 1], np.ones(S)], axis=1) - np.einsum("sij,sj->si", Rm, X[:, 0])
    ok = np.isfinite(Rm).all(axis=(1, 2)) & np.isfinite(T).all(axis=1) & (T[:, 2] > 0)
    return Rm, T, ok


def solve_pnp(X, uv, camera, *, T_rho=DEFAULT_T, unit_mm=DEFAULT_UNIT_MM, iters: int = 20):
    """Pose from >= 4 non-coplanar 2D-3D correspondences without a prior: POSIT, then LM refinement.

    A second start from a frontal pose at the POSIT depth guards against POSIT's mirror ambiguity; the result with
    the lower robust cost wins. Returns ``(R, T, inlier_mask, r2)``.
    """
    X = np.asarray(X, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if len(X) < 4:
        raise ValueError(f"solve_pnp needs at least 4 correspondences, got {len(X)}")
    xn = camera.normalised(uv)
    Rs, Ts, ok = posit_batch(X[None], xn[None], iters=30)
    starts = []
    if ok[0]:
        starts.append((Rs[0], Ts[0]))
    # frontal start: depth from the spread of the points
    spread3 = np.sqrt(((X - X.mean(0)) ** 2)[:, :2].sum(1).mean())
    spread2 = np.sqrt(((uv - uv.mean(0)) ** 2).sum(1).mean())
    z = camera.focal_px * spread3 / max(spread2, 1e-6)
    c = xn.mean(0)
    Tf = np.array([c[0] * z, c[1] * z, z]) - R0 @ X.mean(0)
    starts.append((R0.copy(), Tf))
    best = None
    for Rst, Tst in starts:
        # a non-robust pass first pulls a poor start into the basin, then the robust one
        R1, T1, _, _ = refine_pose(Rst, Tst, X, uv, camera, robust=False, iters=iters, unit_mm=unit_mm)
        res = refine_pose(R1, T1, X, uv, camera, T_rho=T_rho, unit_mm=unit_mm, iters=iters)
        c, _ = robust_cost(res[0], res[1], X, uv, camera, T_rho, unit_mm)
        if res[1][2] > 0 and (best is None or c < best[0]):
            best = (c, res)
    return best[1]

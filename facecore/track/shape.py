"""Shape given pose: the linear system of the thesis and its robust, progressively rejecting solution.

For correspondence i with image point ``u_i`` (pixels, relative to the principal point) and surface point
``X_i(a) = mean_i + sum_j a_j phi_ij`` (head frame mm), the perspective equations ``u_(i,l) = f x_l / x_z``
(l in {x, y}) of ``x = R X_i(a) + T`` multiply out to linear equations in the coefficients ``a``:

    m_(i,l),j = f phi'_(i,l),j - u_(i,l) phi'_(i,z),j        b_(i,l) = u_(i,l) t_(i,z) - f t_(i,l)

with ``phi' = R phi`` and ``t_i = R mean_i + T``. The coefficients solve

    (M^T W M + beta diag(1 / sigma_j^2)) a = M^T W b

``W`` is a diagonal row weight. With ``W = 1`` this is exactly the thesis system; the tracker uses
``W_i = w_i / t_(i,z)^2`` (robust weight over squared depth), which turns each row's algebraic error into a
reprojection error in pixels, so that ``beta`` is in px^2 per prior standard deviation squared and does not
depend on the distance of the face.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from .robust import DEFAULT_T, DEFAULT_UNIT_MM, unit_px


def linear_system(R, T, focal_px, cx, cy, mean_pts, basis_pts, uv):
    """``M`` (2N, K) and ``b`` (2N,) of the thesis system; rows ordered (x_0, y_0, x_1, y_1, ...).

    ``mean_pts`` (N, 3) mm, ``basis_pts`` (N, K, 3) mm per coefficient, ``uv`` (N, 2) pixels. Also returns the
    depths ``t_z`` (N,) of ``t_i``.
    """
    basis3 = np.ascontiguousarray(np.swapaxes(np.asarray(basis_pts, float), 1, 2))
    M, b, tz = _system3(R, T, focal_px, cx, cy, mean_pts, basis3, uv)
    return M.reshape(-1, M.shape[2]), b.reshape(-1), tz


def _system3(R, T, focal_px, cx, cy, mean_pts, basis3, uv):
    """``linear_system`` with the basis in coordinate-major layout ``basis3`` (N, 3, K); ``M`` (N, 2, K), ``b`` (N, 2).

    With ``phi' = R phi`` the row ``m_(i,x) = f phi'_(i,x) - u_(i,x) phi'_(i,z)`` is ``c_(i,x) . phi_i`` with
    ``c_(i,x) = f R[0] - u_(i,x) R[2]`` (likewise y with ``R[1]``): one batched (2, 3) x (3, K) product per point.
    """
    R = np.asarray(R, float)
    t = np.asarray(mean_pts, float) @ R.T + np.asarray(T, float)  # (N, 3)
    u = np.asarray(uv, float) - np.array([cx, cy])  # centred pixels
    c = np.empty((len(u), 2, 3))
    c[:, 0] = focal_px * R[0] - u[:, 0:1] * R[2]
    c[:, 1] = focal_px * R[1] - u[:, 1:2] * R[2]
    M = np.matmul(c, basis3)  # (N, 2, K)
    b = np.empty((len(u), 2))
    b[:, 0] = u[:, 0] * t[:, 2] - focal_px * t[:, 0]
    b[:, 1] = u[:, 1] * t[:, 2] - focal_px * t[:, 1]
    return M, b, t[:, 2]


def solve(M, b, sigma, beta, row_weight=None, lower=None, upper=None, prior_mean=None):
    """Solve ``(M^T W M + beta diag(1/sigma^2)) a = M^T W b (+ beta diag(1/sigma^2) prior_mean)``.

    ``row_weight`` (2N,) is ``W``'s diagonal (None = 1). The solution is clipped to ``[lower, upper]`` and the
    clipped coefficients fixed at their bound for one re-solve of the others.
    """
    H, g = _normal_equations(np.asarray(M, float), np.asarray(b, float), row_weight)
    return _solve_normal(H, g, sigma, beta, lower, upper, prior_mean)


def _normal_equations(M, b, row_weight=None):
    """``M^T W M`` and ``M^T W b`` (``W`` = diag(row_weight), None = 1); rows with zero weight are skipped."""
    if row_weight is None:
        return M.T @ M, M.T @ b
    nz = row_weight > 0
    if not nz.all():
        M, b, row_weight = M[nz], b[nz], row_weight[nz]
    S = M * np.sqrt(row_weight)[:, None]
    return S.T @ S, M.T @ (row_weight * b)  # S^T S: one symmetric rank-k update (BLAS syrk)


def _solve_normal(H, g, sigma, beta, lower=None, upper=None, prior_mean=None):
    """The prior, the solve and the bound clipping of ``solve`` on precomputed normal equations (H, g copied)."""
    K = H.shape[0]
    H = H.copy()
    P = beta / np.square(np.asarray(sigma, float))
    H.flat[::K + 1] += P
    if prior_mean is not None:
        g = g + P * prior_mean
    a = lu_solve(H, g)
    if lower is None and upper is None:
        return a
    lo = -np.inf if lower is None else lower
    hi = np.inf if upper is None else upper
    clipped = (a < lo) | (a > hi)
    if not clipped.any():
        return a
    a = np.clip(a, lo, hi)
    free = ~clipped
    if free.any():
        Hf = H[free]
        g2 = g[free] - Hf[:, clipped] @ a[clipped]
        a[free] = lu_solve(Hf[:, free], g2)
        a = np.clip(a, lo, hi)
    return a


def lu_solve(H, g):
    """``numpy.linalg.solve(H, g)`` (LAPACK gesv) without its per-call wrapping; ``numpy.linalg.LinAlgError`` when
    ``H`` is singular."""
    _, _, x, info = _dgesv(H, g)
    if info > 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return x


def reprojection_sq(R, T, focal_px, cx, cy, mean_pts, basis_pts, a, uv, unit_mm=DEFAULT_UNIT_MM):
    """Squared normalised reprojection residuals (N,) of the shape ``mean + basis . a`` at pose (R, T)."""
    return _reprojection3(R, T, focal_px, cx, cy, mean_pts,
                          np.swapaxes(np.asarray(basis_pts, float), 1, 2), a, uv, unit_mm)


def _reprojection3(R, T, focal_px, cx, cy, mean_pts, basis3, a, uv, unit_mm=DEFAULT_UNIT_MM):
    """``reprojection_sq`` with the basis as (N, 3, K)."""
    X = mean_pts + basis3 @ a
    Xc = X @ np.asarray(R).T + T
    z = np.maximum(Xc[:, 2], 1e-6)
    du = focal_px * Xc[:, 0] / z + cx - uv[:, 0]
    dv = focal_px * Xc[:, 1] / z + cy - uv[:, 1]
    return (du * du + dv * dv) / np.square(unit_px(focal_px, T[2], unit_mm))


def fit_shape(R, T, camera, mean_pts, basis_pts, uv, sigma, beta, *, weights=None, active=None,
              lower=None, upper=None, T_rho=DEFAULT_T, unit_mm=DEFAULT_UNIT_MM, iters: int = 4,
              prior_mean=None, basis3=None):
    """Robust shape coefficients at a fixed pose with progressive rejection.

    Solves the weighted thesis system on the active correspondences, then rejects those whose squared
    normalised residual is above ``T_rho`` at a threshold that shrinks from ``2 T_rho`` to ``T_rho`` over the
    iterations (a correspondence once rejected stays rejected). Returns ``(a, active_mask, r2)``.
    ``basis3``: optionally the basis in coordinate-major layout (N, 3, K) (then ``basis_pts`` may be None), as
    ``facecore.track.fit`` keeps it.

    The normal equations are built once; rejections downdate them (the rejected rows' products are subtracted),
    and an iteration that rejected nothing is not solved again (its solution would be the same).
    """
    N = len(uv)
    uv = np.asarray(uv, float)
    act = np.ones(N, bool) if active is None else np.asarray(active, bool).copy()
    w = np.ones(N) if weights is None else np.asarray(weights, float)
    if basis3 is None:
        basis3 = np.ascontiguousarray(np.swapaxes(np.asarray(basis_pts, float), 1, 2))
    M3, b2, tz = _system3(R, T, camera.focal_px, camera.cx, camera.cy, mean_pts, basis3, uv)
    K = M3.shape[2]
    pw = w / np.square(tz)  # per-point row weight
    a = None
    r2 = None
    H = g = None
    solved = None  # active mask of the last solve
    for k in range(max(1, iters)):
        if solved is None:
            rw = np.where(act, pw, 0.0)
            H, g = _normal_equations(M3.reshape(2 * N, K), b2.reshape(2 * N), np.repeat(rw, 2))
        elif (gone := np.flatnonzero(solved & ~act)).size:
            # downdate: remove the rows of the correspondences rejected since the last solve
            Mg = M3[gone].reshape(-1, K)
            rg = np.repeat(pw[gone], 2)
            S = Mg * np.sqrt(rg)[:, None]
            H = H - S.T @ S
            g = g - Mg.T @ (rg * b2[gone].reshape(-1))
        if solved is None or (solved != act).any():
            a = _solve_normal(H, g, sigma, beta, lower, upper, prior_mean)
            r2 = _reprojection3(R, T, camera.focal_px, camera.cx, camera.cy, mean_pts, basis3, a, uv, unit_mm)
            solved = act.copy()
        thr = T_rho * max(1.0, 2.0 * 0.5 ** k)
        newly = act & (r2 > thr)
        if not newly.any() and k > 0:
            break
        act &= ~newly
        if act.sum() < 4:
            break
    return a, act, r2

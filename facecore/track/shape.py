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

from .robust import DEFAULT_T, DEFAULT_UNIT_MM, normalised_sq, unit_px


def linear_system(R, T, focal_px, cx, cy, mean_pts, basis_pts, uv):
    """``M`` (2N, K) and ``b`` (2N,) of the thesis system; rows ordered (x_0, y_0, x_1, y_1, ...).

    ``mean_pts`` (N, 3) mm, ``basis_pts`` (N, K, 3) mm per coefficient, ``uv`` (N, 2) pixels. Also returns the
    depths ``t_z`` (N,) of ``t_i``.
    """
    R = np.asarray(R, float)
    t = np.asarray(mean_pts, float) @ R.T + np.asarray(T, float)  # (N, 3)
    phi = np.asarray(basis_pts, float) @ R.T  # (N, K, 3)
    u = np.asarray(uv, float) - np.array([cx, cy])  # centred pixels
    N, K = phi.shape[:2]
    M = np.empty((N, 2, K))
    M[:, 0] = focal_px * phi[:, :, 0] - u[:, 0:1] * phi[:, :, 2]
    M[:, 1] = focal_px * phi[:, :, 1] - u[:, 1:2] * phi[:, :, 2]
    b = np.empty((N, 2))
    b[:, 0] = u[:, 0] * t[:, 2] - focal_px * t[:, 0]
    b[:, 1] = u[:, 1] * t[:, 2] - focal_px * t[:, 1]
    return M.reshape(2 * N, K), b.reshape(2 * N), t[:, 2]


def solve(M, b, sigma, beta, row_weight=None, lower=None, upper=None, prior_mean=None):
    """Solve ``(M^T W M + beta diag(1/sigma^2)) a = M^T W b (+ beta diag(1/sigma^2) prior_mean)``.

    ``row_weight`` (2N,) is ``W``'s diagonal (None = 1). The solution is clipped to ``[lower, upper]`` and the
    clipped coefficients fixed at their bound for one re-solve of the others.
    """
    M = np.asarray(M, float)
    b = np.asarray(b, float)
    K = M.shape[1]
    Mw = M if row_weight is None else M * row_weight[:, None]
    H = Mw.T @ M
    g = Mw.T @ b
    P = beta / np.square(np.asarray(sigma, float))
    H[np.diag_indices(K)] += P
    if prior_mean is not None:
        g = g + P * prior_mean
    a = np.linalg.solve(H, g)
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
        g2 = g[free] - H[np.ix_(free, clipped)] @ a[clipped]
        a[free] = np.linalg.solve(H[np.ix_(free, free)], g2)
        a = np.clip(a, lo, hi)
    return a


def reprojection_sq(R, T, focal_px, cx, cy, mean_pts, basis_pts, a, uv, unit_mm=DEFAULT_UNIT_MM):
    """Squared normalised reprojection residuals (N,) of the shape ``mean + basis . a`` at pose (R, T)."""
    X = mean_pts + np.einsum("nkd,k->nd", basis_pts, a)
    Xc = X @ np.asarray(R).T + T
    z = np.maximum(Xc[:, 2], 1e-6)
    pr = np.stack([focal_px * Xc[:, 0] / z + cx, focal_px * Xc[:, 1] / z + cy], axis=1)
    return normalised_sq(pr - uv, unit_px(focal_px, T[2], unit_mm))


def fit_shape(R, T, camera, mean_pts, basis_pts, uv, sigma, beta, *, weights=None, active=None,
              lower=None, upper=None, T_rho=DEFAULT_T, unit_mm=DEFAULT_UNIT_MM, iters: int = 4,
              prior_mean=None):
    """Robust shape coefficients at a fixed pose with progressive rejection.

    Solves the weighted thesis system on the active correspondences, then rejects those whose squared
    normalised residual is above ``T_rho`` at a threshold that shrinks from ``2 T_rho`` to ``T_rho`` over the
    iterations (a correspondence once rejected stays rejected). Returns ``(a, active_mask, r2)``.
    """
    N = len(uv)
    act = np.ones(N, bool) if active is None else np.asarray(active, bool).copy()
    w = np.ones(N) if weights is None else np.asarray(weights, float)
    M, b, tz = linear_system(R, T, camera.focal_px, camera.cx, camera.cy, mean_pts, basis_pts, uv)
    a = None
    r2 = None
    for k in range(max(1, iters)):
        rw = np.repeat(np.where(act, w, 0.0) / np.square(tz), 2)
        a = solve(M, b, sigma, beta, rw, lower, upper, prior_mean)
        r2 = reprojection_sq(R, T, camera.focal_px, camera.cx, camera.cy, mean_pts, basis_pts, a, uv, unit_mm)
        thr = T_rho * max(1.0, 2.0 * 0.5 ** k)
        newly = act & (r2 > thr)
        if not newly.any() and k > 0:
            break
        act &= ~newly
        if act.sum() < 4:
            break
    return a, act, r2

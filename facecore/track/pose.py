"""Head pose: rotation conventions, projection and robust Gauss-Newton/LM refinement (``refine_pose``).

Pose without a prior (POSIT, ``solve_pnp``) is in ``facecore.track.posit``.

Frames (DEVELOPERS.md): ``X_cam = R @ X_head + T``; head frame MPEG-4 (+x = the face's own left, +y up,
+z forward out of the face), camera frame OpenCV (+x right, +y down, +z forward), millimetres.

**Euler convention** (this module owns it; everybody else calls these functions):
``R = R0 @ Rx(pitch) @ Ry(yaw) @ Rz(roll)`` with ``R0 = diag(1, -1, -1)`` (the frontal pose: head +y up maps to
camera -y, head +z forward maps to camera -z, i.e. the face looks at the camera) and the usual right-handed
elementary rotations. Angles are reported as ``[pitch, yaw, roll]`` in **degrees**; with the MPEG-4 signs:
pitch > 0 = head down (about head +x), yaw > 0 = head turns to its own left (nose towards head +x, which for a
face looking at the camera is the image's right), roll > 0 = towards its right (top of the head towards head -x,
the image's left).
Quaternions are ``[w, x, y, z]`` of the full rotation ``R`` (w >= 0).
"""

from __future__ import annotations

import math

import numpy as np

from .robust import DEFAULT_T, DEFAULT_UNIT_MM, normalised_sq, rho, unit_px
from .shape import lu_solve

R0 = np.diag([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- elementary rotations

def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- conversions

def euler_to_matrix(euler_deg) -> np.ndarray:
    """``[pitch, yaw, roll]`` degrees -> 3x3 rotation ``R = R0 Rx(pitch) Ry(yaw) Rz(roll)`` (head -> camera)."""
    p, y, r = np.radians(np.asarray(euler_deg, dtype=np.float64).reshape(3))
    return R0 @ rot_x(p) @ rot_y(y) @ rot_z(r)


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """3x3 rotation (head -> camera) -> ``[pitch, yaw, roll]`` degrees, yaw in [-90, 90].

    At yaw = +-90 deg (gimbal lock) roll is set to 0 and the remaining angle goes to pitch.
    """
    M = R0.T @ np.asarray(R, dtype=np.float64)
    sy = float(np.clip(M[0, 2], -1.0, 1.0))
    yaw = np.arcsin(sy)
    if abs(sy) < 1.0 - 1e-9:
        pitch = np.arctan2(-M[1, 2], M[2, 2])
        roll = np.arctan2(-M[0, 1], M[0, 0])
    else:  # gimbal lock: Rx(p) Ry(+-90) Rz(r) depends on p +- r only
        roll = 0.0
        pitch = np.arctan2(M[2, 1], M[1, 1])
    return np.degrees(np.array([pitch, yaw, roll]))


def _norm(q: np.ndarray) -> np.ndarray:
    """Norms of (..., 4) quaternions, kept as (..., 1); one quaternion's by the dot product, as the tracker has always
    computed it (the per-row reduction can differ in the last bit)."""
    return np.linalg.norm(q.reshape(4)) if q.size == 4 else np.linalg.norm(q, axis=-1, keepdims=True)


def matrix_to_quat(R) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions ``[w, x, y, z]`` with w >= 0.

    Each matrix takes the pivot of Shepperd's method in the order w (trace > 0), then the largest diagonal entry.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (3, 3):
        return _matrix_to_quat1(R)
    r = R.reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    tr = np.trace(r, axis1=1, axis2=2)
    k = np.where(tr > 0, 0, np.where((m00 > m11) & (m00 > m22), 1, np.where(m11 > m22, 2, 3)))
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    q = np.empty((len(r), 4))
    with np.errstate(invalid="ignore", divide="ignore"):  # the pivots not taken may be <= 0
        s = 2.0 * np.sqrt(tr + 1.0)
        cand = np.stack([0.25 * s, d21 / s, d02 / s, d10 / s], axis=1)
        q[k == 0] = cand[k == 0]
        s = 2.0 * np.sqrt(1.0 + m00 - m11 - m22)
        cand = np.stack([d21 / s, 0.25 * s, s01 / s, s02 / s], axis=1)
        q[k == 1] = cand[k == 1]
        s = 2.0 * np.sqrt(1.0 + m11 - m00 - m22)
        cand = np.stack([d02 / s, s01 / s, 0.25 * s, s12 / s], axis=1)
        q[k == 2] = cand[k == 2]
        s = 2.0 * np.sqrt(1.0 + m22 - m00 - m11)
        cand = np.stack([d10 / s, s02 / s, s12 / s, 0.25 * s], axis=1)
        q[k == 3] = cand[k == 3]
    q /= _norm(q)
    q[q[:, 0] < 0] *= -1
    return q.reshape(R.shape[:-2] + (4,))


def _sqrt(x: float) -> float:
    return math.sqrt(x) if x >= 0 else math.nan


def _matrix_to_quat1(R: np.ndarray) -> np.ndarray:
    """``matrix_to_quat`` of one (3, 3) matrix: the same pivot and arithmetic on Python floats (same result bit for
    bit, without the other pivots' work)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist()
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * _sqrt(tr + 1.0)
        q = [0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s]
    elif m00 > m11 and m00 > m22:
        s = 2.0 * _sqrt(1.0 + m00 - m11 - m22)
        q = [(m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s]
    elif m11 > m22:
        s = 2.0 * _sqrt(1.0 + m11 - m00 - m22)
        q = [(m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s]
    else:
        s = 2.0 * _sqrt(1.0 + m22 - m00 - m11)
        q = [(m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s]
    q = np.array(q)
    q /= _norm(q)
    if q[0] < 0:
        q *= -1
    return q


def quat_to_matrix(q) -> np.ndarray:
    """(..., 4) quaternions ``[w, x, y, z]`` (any norm > 0, normalised here) -> (..., 3, 3) rotations."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape == (4,):  # one quaternion: the same arithmetic on Python floats
        return np.array(_quat_rows(*(q / _norm(q)).tolist()))
    m = np.empty(q.shape[:-1] + (3, 3))
    for i, row in enumerate(_quat_rows(*np.moveaxis(q / _norm(q), -1, 0))):
        for j, v in enumerate(row):
            m[..., i, j] = v
    return m


def _quat_rows(w, x, y, z):
    """The rotation matrix of unit quaternion components (floats or arrays), as rows of entries."""
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
            (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
            (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))


def euler_to_quat(euler_deg) -> np.ndarray:
    return matrix_to_quat(euler_to_matrix(euler_deg))


def quat_to_euler(q) -> np.ndarray:
    return matrix_to_euler(quat_to_matrix(q))


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) -> rotation matrix (exponential map)."""
    w = np.asarray(w, dtype=np.float64)
    th = math.sqrt(float(w @ w))
    if th < 1e-12:
        K = skew(w)
        return np.eye(3) + K
    x, y, z = (w / th).tolist()
    s, c1 = math.sin(th), 1.0 - math.cos(th)
    # I + sin(th) K + (1 - cos(th)) K^2 with K = [k]_x, K^2 = k k^T - I
    return np.array([[1.0 + c1 * (x * x - 1.0), c1 * x * y - s * z, c1 * x * z + s * y],
                     [c1 * x * y + s * z, 1.0 + c1 * (y * y - 1.0), c1 * y * z - s * x],
                     [c1 * x * z - s * y, c1 * y * z + s * x, 1.0 + c1 * (z * z - 1.0)]])


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of ``Ra^T Rb`` in degrees (geodesic distance between two rotations)."""
    c = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(min(max(c, -1.0), 1.0))))


def orthonormalise(M: np.ndarray) -> np.ndarray:
    """Nearest rotation(s) to (..., 3, 3) matrices (SVD, det +1)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


# --------------------------------------------------------------------------- projection helpers

def project(R, T, X, focal_px, cx, cy) -> np.ndarray:
    Xc = np.asarray(X) @ np.asarray(R).T + T
    z = np.where(Xc[:, 2] > 1e-6, Xc[:, 2], np.nan)
    return np.stack([focal_px * Xc[:, 0] / z + cx, focal_px * Xc[:, 1] / z + cy], axis=1)


def robust_cost(R, T, X, uv, camera, T_rho=DEFAULT_T, unit_mm=DEFAULT_UNIT_MM):
    """Sum of rho(normalised squared residuals) and the per-point squared normalised residuals."""
    pr = project(R, T, X, camera.focal_px, camera.cx, camera.cy)
    r2 = normalised_sq(pr - uv, unit_px(camera.focal_px, T[2], unit_mm))
    r2 = np.where(np.isfinite(r2), r2, np.inf)
    return float(rho(r2, T_rho).sum()), r2


#: Early end of ``refine_pose``: a step below 1e-5 rad and 0.005 mm ends it, instead of damping tiny non-improving
#: steps (most of the LM tries at the optimum); such a step is far below the tracker's own noise.
STEP_TOL = (1e-5, 5e-3)


def refine_pose(R, T, X, uv, camera, *, weights=None, T_rho=DEFAULT_T, unit_mm=DEFAULT_UNIT_MM,
                iters: int = 10, robust: bool = True, prior=None):
    """Robust Levenberg-Marquardt refinement of ``(R, T)`` on 2D-3D correspondences.

    Minimises ``sum_i w_i rho(||proj(R X_i + T) - uv_i||^2 / unit^2)``: each step is a damped Gauss-Newton step
    on the current inliers (``r2 < T_rho``; all points when ``robust`` is False), accepted only if the robust cost
    decreases. ``X`` (N, 3) head frame mm, ``uv`` (N, 2) pixels, ``weights`` (N,) or None.
    ``prior``: optional ``(R_p, T_p, w_rot, w_trans)`` soft pull towards a predicted pose (rad^-2, mm^-2 in units
    of squared normalised residual), used while tracking to keep under-determined frames stable.
    The refinement ends at a step smaller than both of ``STEP_TOL`` ``(rad, mm)``, when the cost stops decreasing by
    1e-7 relative, or when no damped step lowers it.
    Returns ``(R, T, inlier_mask, r2)``.
    """
    X = np.asarray(X, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    R = np.array(R, dtype=np.float64)
    T = np.array(T, dtype=np.float64)
    N = len(X)
    w = np.ones(N) if weights is None else np.asarray(weights, dtype=np.float64)
    f, cx, cy = float(camera.focal_px), float(camera.cx), float(camera.cy)
    ux, vy = uv[:, 0], uv[:, 1]
    lam = 1e-3
    two_t = 2.0 * T_rho

    def cost_of(R, T):
        Xc = X @ R.T + T
        z = Xc[:, 2]
        front = z > 1e-6
        all_front = front.all()  # the usual case: no masking of the depths
        iz = 1.0 / (z if all_front else np.where(front, z, 1.0))
        du = f * Xc[:, 0] * iz + cx - ux
        dv = f * Xc[:, 1] * iz + cy - vy
        r2 = (du * du + dv * dv) / _unit_sq(f, T[2], unit_mm)
        bad = ~np.isfinite(r2) if all_front else ~(front & np.isfinite(r2))  # behind the camera or not finite
        if bad.any():
            r2[bad] = 1e12
        c = float(w @ (np.where(r2 < T_rho, r2, two_t) if robust else r2))
        if prior is not None:
            Rp, Tp, wr, wt = prior
            c += wr * np.radians(rotation_angle_deg(Rp, R)) ** 2 + wt * float(np.sum((T - Tp) ** 2))
        return c, r2

    cost, r2 = cost_of(R, T)
    for _ in range(iters):
        inl = (r2 < T_rho) if robust else np.ones(N, bool)
        n_in = int(inl.sum())
        if n_in < 3:
            break
        Xr = X[inl] @ R.T
        Xc = Xr + T
        z = Xc[:, 2]
        if np.any(z <= 1e-6):
            break
        u = float(unit_px(f, T[2], unit_mm))
        # residuals and the Jacobian of the projection of Xc = exp(omega) R X + T wrt (omega, T), closed form:
        # d proj / d Xc = f / z [[1, 0, -x/z], [0, 1, -y/z]], d Xc / d omega = -[Xr]_x, d Xc / d T = I
        iz = 1.0 / z
        fz = f * iz
        px = Xc[:, 0] * iz
        py = Xc[:, 1] * iz
        e = np.empty((n_in, 2))
        e[:, 0] = f * px + cx - ux[inl]
        e[:, 1] = f * py + cy - vy[inl]
        e = (e / u).reshape(-1)
        a = fz * px  # f x / z^2
        b = fz * py
        J = np.empty((n_in, 2, 6))
        J[:, 0, 0] = -a * Xr[:, 1]
        J[:, 0, 1] = fz * Xr[:, 2] + a * Xr[:, 0]
        J[:, 0, 2] = -fz * Xr[:, 1]
        J[:, 0, 3] = fz
        J[:, 0, 4] = 0.0
        J[:, 0, 5] = -a
        J[:, 1, 0] = -fz * Xr[:, 2] - b * Xr[:, 1]
        J[:, 1, 1] = b * Xr[:, 0]
        J[:, 1, 2] = fz * Xr[:, 0]
        J[:, 1, 3] = 0.0
        J[:, 1, 4] = fz
        J[:, 1, 5] = -b
        J = J.reshape(-1, 6) / u
        wi = np.repeat(w[inl], 2)
        Jw = J * wi[:, None]
        H = J.T @ Jw
        g = Jw.T @ e
        if prior is not None:
            Rp, Tp, wr, wt = prior
            # rotation error vector of R relative to Rp (small-angle), translation error
            dR = R @ Rp.T
            rv = 0.5 * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
            H[:3, :3] += wr * np.eye(3)
            H[3:, 3:] += wt * np.eye(3)
            g[:3] += wr * rv
            g[3:] += wt * (T - Tp)
        improved = False
        dH = np.diag(H) + 1e-9
        for _try in range(6):
            A = H.copy()
            A[_DIAG6] += lam * dH
            try:
                d = -lu_solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            Rn = rodrigues(d[:3]) @ R
            Tn = T + d[3:]
            # a step below STEP_TOL is the end either way: accepted if it helps, and no damped retries if not
            tiny = d[:3] @ d[:3] < STEP_TOL[0] ** 2 and d[3:] @ d[3:] < STEP_TOL[1] ** 2
            cn, r2n = cost_of(Rn, Tn)
            if cn < cost:
                R, T, r2 = Rn, Tn, r2n
                converged = tiny or cost - cn < 1e-7 * max(cost, 1e-12)
                cost = cn
                lam = max(lam / 10, 1e-7)
                improved = True
                break
            if tiny:
                break
            lam *= 10
        if not improved or converged:
            break
    inl = (r2 < T_rho) if robust else np.ones(N, bool)
    return R, T, inl, r2


_DIAG6 = np.diag_indices(6)


def _unit_sq(focal_px, depth_mm, unit_mm):
    u = unit_px(focal_px, float(depth_mm), unit_mm)
    return u * u

"""Rotations for retargeting: quaternions ``[w, x, y, z]`` (NumPy, vectorised over frames).

Frames (DEVELOPERS.md):

* **head frame**: +x = the face's own left, +y = up, +z = forward (out of the face).
* **camera frame** (OpenCV): +x right, +y down, +z along the optical axis; pose ``X_cam = R @ X_head + T``.
  The frontal pose is ``R0 = diag(1, -1, -1)``; the head rotation *relative to frontal*, expressed in the
  head frame, is ``H = R0.T @ R = Rx(pitch) @ Ry(yaw) @ Rz(roll)`` (MPEG-4 signs: pitch + = head down,
  yaw + = towards its own left, roll + = towards its right).
* **Blender avatar frame** (object space of a rig/mesh built the Blender way): +X = the character's
  left, +Y = backwards (the character looks along -Y), +Z = up. ``HEAD_TO_BLENDER`` maps head-frame
  vectors into it: ``(x, y, z)_head -> (x, -z, y)``; a head-frame rotation ``H`` becomes
  ``M @ H @ M.T`` there.
"""

from __future__ import annotations

import numpy as np

AU_RAD = 1e-5  # MPEG-4 angle unit
R0_FRONTAL = np.diag([1.0, -1.0, -1.0])
HEAD_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def quat_to_matrix(q) -> np.ndarray:
    """(..., 4) ``[w, x, y, z]`` (normalised here) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(m) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) ``[w, x, y, z]`` with w >= 0 (Shepperd's method,
    vectorised: each matrix uses the numerically largest of the four candidate pivots)."""
    m = np.asarray(m, dtype=np.float64)
    r = m.reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    # 4*w^2, 4*x^2, 4*y^2, 4*z^2
    piv = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    k = np.argmax(piv, axis=1)
    s = 2.0 * np.sqrt(np.maximum(piv[np.arange(len(r)), k], 1e-300))
    out = np.empty((len(r), 4))
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    cand = [
        np.stack([0.25 * s, d21 / s, d02 / s, d10 / s], axis=1),
        np.stack([d21 / s, 0.25 * s, s01 / s, s02 / s], axis=1),
        np.stack([d02 / s, s01 / s, 0.25 * s, s12 / s], axis=1),
        np.stack([d10 / s, s02 / s, s12 / s, 0.25 * s], axis=1),
    ]
    for j in range(4):
        sel = k == j
        out[sel] = cand[j][sel]
    out[out[:, 0] < 0] *= -1
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out.reshape(m.shape[:-2] + (4,))


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` of (..., 4) quaternions (rotation b first, then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q) -> np.ndarray:
    q = np.array(q, dtype=np.float64)
    q[..., 1:] *= -1
    return q


def euler_to_head_rotation(pitch, yaw, roll) -> np.ndarray:
    """(F,) radians each -> (F, 3, 3) head-frame rotations ``Rx(pitch) @ Ry(yaw) @ Rz(roll)``."""
    p, y, r = (np.asarray(a, dtype=np.float64) for a in (pitch, yaw, roll))
    cp, sp, cy, sy, cr, sr = np.cos(p), np.sin(p), np.cos(y), np.sin(y), np.cos(r), np.sin(r)
    n = p.shape
    one, zero = np.ones(n), np.zeros(n)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1), np.stack([zero, sp, cp], -1)], -2)
    ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1), np.stack([-sy, zero, cy], -1)], -2)
    rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1), np.stack([zero, zero, one], -1)], -2)
    return rx @ ry @ rz


def head_rotation_to_euler(h) -> np.ndarray:
    """(F, 3, 3) head-frame rotations ``Rx(p) Ry(y) Rz(r)`` -> (F, 3) ``[pitch, yaw, roll]`` radians."""
    h = np.asarray(h, dtype=np.float64)
    yaw = np.arcsin(np.clip(h[..., 0, 2], -1.0, 1.0))
    pitch = np.arctan2(-h[..., 1, 2], h[..., 2, 2])
    roll = np.arctan2(-h[..., 0, 1], h[..., 0, 0])
    return np.stack([pitch, yaw, roll], axis=-1)


def camera_to_head_rotation(quaternion_cam) -> np.ndarray:
    """Track quaternions (F, 4) of ``R`` in ``X_cam = R X_head + T`` -> (F, 3, 3) ``H = R0.T @ R``.

    NaN rows (lost frames) stay NaN.
    """
    q = np.asarray(quaternion_cam, dtype=np.float64)
    out = np.full(q.shape[:-1] + (3, 3), np.nan)
    ok = np.isfinite(q).all(axis=-1) & (np.linalg.norm(np.nan_to_num(q), axis=-1) > 0)
    out[ok] = R0_FRONTAL.T @ quat_to_matrix(q[ok])
    return out


def head_to_blender(h) -> np.ndarray:
    """(..., 3, 3) head-frame rotations -> the same rotations in Blender avatar object space."""
    return HEAD_TO_BLENDER @ np.asarray(h, dtype=np.float64) @ HEAD_TO_BLENDER.T


def make_continuous(q) -> np.ndarray:
    """Flip signs of (F, 4) quaternions so consecutive finite rows have a non-negative dot product
    (``q`` and ``-q`` are the same rotation; F-curves interpolate components, so sign jumps would
    swing the head through a full turn between two keys). NaN rows are skipped and stay NaN."""
    q = np.array(q, dtype=np.float64)
    ok = np.flatnonzero(np.isfinite(q).all(axis=1))
    if len(ok) < 2:
        return q
    v = q[ok]
    dots = np.sum(v[1:] * v[:-1], axis=1)
    flips = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    q[ok] = v * flips[:, None]
    return q

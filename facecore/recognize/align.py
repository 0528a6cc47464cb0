"""Face alignment for recognition: a similarity transform from three landmark anchors (the two eye
centres and the mouth centre of the 68-point dlib/iBUG layout) onto fixed positions of a square
grey patch, then photometric normalisation.

Coordinates: landmarks in pixels, image frame (origin at the top-left pixel's centre, x right,
y down). The canonical patch is ``size`` x ``size`` pixels; the anchors sit at fractions
:data:`CANON` of ``size`` (image left eye = the performer's right eye, landmarks 36-41).

Photometric normalisation (``normalise``): the Tan & Triggs chain (gamma 0.2, difference of
Gaussians sigma 1 / 2 px, two-stage contrast equalisation, tanh squashing to about [-1, 1]), which
removes smooth shading and most of a global illumination change.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["CANON", "DEFAULT_SIZE", "anchors", "similarity", "align", "normalise", "yaw_proxy"]

DEFAULT_SIZE = 64
# (x, y) as fractions of the patch side: image-left eye, image-right eye, mouth centre
CANON = np.array([[0.30, 0.34], [0.70, 0.34], [0.50, 0.78]], dtype=np.float64)


def anchors(landmarks) -> np.ndarray:
    """(3, 2) eye centres (36-41, 42-47) and mouth centre (48-67) of (68, 2) landmarks."""
    p = np.asarray(landmarks, dtype=np.float64)
    if p.shape != (68, 2):
        raise ValueError(f"expected (68, 2) landmarks, got {p.shape}")
    return np.stack([p[36:42].mean(axis=0), p[42:48].mean(axis=0), p[48:68].mean(axis=0)])


def similarity(src, dst) -> np.ndarray:
    """(2, 3) least-squares similarity (rotation, uniform scale, translation) mapping src -> dst."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    s, d = src - ms, dst - md
    den = float((s ** 2).sum())
    if den <= 1e-12:
        raise ValueError("degenerate anchors (all at one point)")
    a = float((s * d).sum()) / den
    b = float((s[:, 0] * d[:, 1] - s[:, 1] * d[:, 0]).sum()) / den
    R = np.array([[a, -b], [b, a]])
    t = md - R @ ms
    return np.hstack([R, t[:, None]])


def align(image, landmarks, size: int = DEFAULT_SIZE) -> np.ndarray:
    """(size, size) float32 grey patch in [0, 255] of the face with these landmarks."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    M = similarity(anchors(landmarks), CANON * size)
    # warpAffine's pixel grid has its origin at the top-left pixel's centre, as ours does
    return cv2.warpAffine(img.astype(np.float32), M, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def normalise(patch, gamma: float = 0.2, sigma0: float = 1.0, sigma1: float = 2.0,
              alpha: float = 0.1, tau: float = 10.0) -> np.ndarray:
    """Tan & Triggs photometric normalisation of a grey patch; float32, roughly in [-1, 1]."""
    x = np.asarray(patch, dtype=np.float32)
    x = np.power(np.maximum(x, 0.0) + 1.0, gamma)
    x = cv2.GaussianBlur(x, (0, 0), sigma0) - cv2.GaussianBlur(x, (0, 0), sigma1)
    x = x / (np.mean(np.abs(x) ** alpha) ** (1.0 / alpha) + 1e-8)
    x = x / (np.mean(np.minimum(np.abs(x), tau) ** alpha) ** (1.0 / alpha) + 1e-8)
    return (np.tanh(x / tau) * 1.0).astype(np.float32) if tau else x.astype(np.float32)


def yaw_proxy(landmarks) -> float:
    """Approximate head yaw in degrees from 2D landmarks (MPEG-4 sign: + = the head turns to its own
    left, i.e. the nose moves towards the image's right).

    The nose tip's (30) horizontal position between the jaw ends (0, 16), r in [0, 1], read as
    ``asin(2 r - 1)``: exact for a head whose nose tip and jaw ends lie on a circle about the
    vertical axis; real heads are not, so use it only to bin views (frontal / left / right), not as
    a measurement. The 3D tracker's ``FrameResult.rotation_deg[1]`` is the measured yaw.
    """
    p = np.asarray(landmarks, dtype=np.float64)
    x0, x1, xn = p[0, 0], p[16, 0], p[30, 0]
    w = x1 - x0
    if abs(w) < 1e-6:
        return float("nan")
    r = (xn - x0) / w
    return float(np.degrees(np.arcsin(np.clip(2.0 * r - 1.0, -1.0, 1.0))))

"""Gaze stage: each eyeball's rotation in the head frame, from where its iris is seen between the lids.

Per eye, after the frame's reported pose and landmarks are known (``Tracker.process``):

1. **Eye pixels.** The eye is resampled into a patch whose x axis runs along the corner line of its lid
   landmarks (dlib 36-41 / 42-47), ``PATCH_EYE_PX`` pixels from corner to corner (the same sampling of the eye
   whatever the face's size and roll). The pixels used are those inside the polygon of the six lid landmarks,
   eroded by ``MASK_ERODE_PX`` (the lid margins and lash lines lie on its edge). An eye whose lid gap is below
   ``MIN_OPEN`` of its width (closed, blinking; when the outline is a model's projection, judged on the lid
   landmarks located in the picture against the eye's usual opening, :meth:`GazeStage.closed`), narrower than ``MIN_EYE_PX`` pixels in the picture, or with too
   few or too uniform pixels is flagged: NaN angles, confidence 0, never a guessed value.
2. **Darkness.** ``D`` = the eye's p95 grey level minus the grey level (clipped at 0), with bright spots of up to
   ``GLINT_PX`` filled (a grey closing: corneal glints).
3. **Eyeball.** Each pixel's camera ray is met with the eyeball sphere (centre ``c``: the model's eye rotation
   centre, moved with the identity and the performer's landmark offsets; radius: the model's distance from that
   centre to the pupil, FP 3.5/3.6) at the head pose; the front intersection gives the pixel's direction ``u``
   from the centre, head frame. Pixels whose ray misses the sphere are not used.
4. **Iris by synthesis.** For a gaze direction ``g`` the iris is the cap ``u . g > cos(IRIS_HALF_ANGLE)`` of the
   eyeball (the limbus' angular radius about the rotation centre). The gaze is the ``g`` whose predicted iris
   (a cap with a linear edge ``EDGE_COS`` wide) best correlates (Pearson) with ``D`` over the visible pixels: a coarse
   grid of yaw/pitch (``GRID_DEG``), then a finer one around its best (``REFINE_DEG``), then a parabolic step
   on each axis; a weak prior (``PITCH_PRIOR``) prefers the level gaze where the lids cover both the top and the
   bottom of the iris and so leave its height undetermined. Only visible pixels enter, so a lid covering part of the iris removes pixels, not evidence
   about where the visible limbus is. The lid margins, lashes and their shadow are dark whatever the gaze: two
   bands along the upper and the lower lid line (decaying over ``LID_BAND_PX``) and a constant are regressed out
   of the darkness and of each predicted iris before they are correlated, so that a dark lash line does not
   read as an iris under it. The correlation at the optimum is the **confidence**; below
   ``MIN_CONFIDENCE`` the eye is flagged.

Angles (radians), gaze ``g`` in the head frame: ``yaw = atan2(g_x, g_z)`` (> 0 towards the face's own left, +x),
``pitch = atan2(-g_y, hypot(g_x, g_z))`` (> 0 down): the signs of FAPs 23-26 (``facecore.fap.table``); 0 =
looking along the face's forward axis (+z). Eye order everywhere here: ``[left, right]`` in the MPEG-4 sense
(the face's own left = dlib 42-47), as ``facecore.model`` ``eye_centres`` and FAPs 23/25 (left), 24/26 (right).
Units: pixels, mm, radians.
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from .lids import EYES, corner_normal, lid_gap

#: per eye in [left, right] order: the six lid landmarks (dlib numbering: corner, two upper, corner, two lower), the
#: lid stage's eyes (``facecore.track.lids.EYES``, right eye first)
EYE_ROWS = tuple((c0, u0, u1, c1, l1, l0) for (c0, c1), ((u0, l0), (u1, l1)) in reversed(EYES))
PATCH_EYE_PX = 16.0  # corner-to-corner distance in the resampled patch
PATCH_SIZE = (24, 16)  # patch width, height (pixels)
MASK_ERODE_PX = 1  # patch pixels taken off the lid polygon's edge (lid margins, lash lines)
LID_BAND_PX = 0.75  # patch pixels: the decay of the lid bands, darkness along the lid lines (lashes, lid shadow)
GLINT_PX = 1  # radius (patch pixels) of the bright spots filled in the darkness image
MIN_EYE_PX = 6.0  # an eye narrower than this in the picture (pixels) is not measured
MIN_OPEN = 0.12  # lid gap over eye width below which an eye counts as closed
#: located lids (``GazeStage.estimate``'s ``located``): an eye counts as closed below this fraction of its usual
#: opening, the ``OPEN_PERCENTILE`` percentile of its last ``OPEN_HISTORY`` located openings (the landmark
#: cascade does not bring a closed eye's lids together, and how far apart it leaves them varies with the face)
CLOSED_FRACTION = 0.55
OPEN_PERCENTILE = 80.0
OPEN_HISTORY = 60
MIN_PIXELS = 16  # fewer visible eyeball pixels than this: not measured
MIN_SPAN = 4.0  # grey levels between the eye's p5 and p95 below which there is nothing to see
#: the limbus' angular radius about the eyeball's rotation centre (an iris ~11.8 mm across whose limbus lies
#: ~10.5 mm in front of the rotation centre)
IRIS_HALF_ANGLE = np.radians(29.0)
EDGE_COS = 0.03  # width of the predicted limbus edge, in units of u . g
GRID_DEG = (np.arange(-45.0, 45.1, 7.5), np.arange(-30.0, 30.1, 7.5))  # coarse yaw, pitch grid
REFINE_DEG = np.arange(-6.0, 6.1, 2.0)  # finer steps about the coarse optimum, each axis
#: a weak preference for the level gaze: this much correlation is given up per (20 deg of pitch) squared. Lids that
#: cover the top and the bottom of the iris leave its height undetermined; it decides only there
PITCH_PRIOR = 0.03
MIN_CONFIDENCE = 0.3  # below this correlation of predicted iris and darkness the eye is flagged

_ERODE = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
_GLINT = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * GLINT_PX + 1, 2 * GLINT_PX + 1))
_COS_IRIS = float(np.cos(IRIS_HALF_ANGLE))


def directions(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(..., 3) unit gaze directions, head frame, of ``yaw``/``pitch`` radians (arrays of one shape; module
    docstring signs)."""
    yaw, pitch = np.asarray(yaw, float), np.asarray(pitch, float)  # the same shape
    cp = np.cos(pitch)
    out = np.empty(yaw.shape + (3,))
    out[..., 0], out[..., 1], out[..., 2] = cp * np.sin(yaw), -np.sin(pitch), cp * np.cos(yaw)
    return out


def opening(lids: np.ndarray) -> float:
    """An eye's lid gap (the lid stage's, ``facecore.track.lids.lid_gap``) over its corner distance, from its six
    lid landmarks (6, 2) px (dlib order); NaN when not finite."""
    p = np.asarray(lids, np.float64)
    width = float(np.hypot(*(p[3] - p[0])))
    if not (np.isfinite(p).all() and width > 0):
        return float("nan")
    return lid_gap(p[[[1, 5], [2, 4]]], corner_normal(p[0], p[3])) / width


def eye_pixels(gray: np.ndarray, lids: np.ndarray):
    """The visible eye pixels of one eye: ``(uv (N, 2) px image frame, darkness (N,), lid bands (N, 2))`` (steps
    1-2 of the module docstring; the bands: ``exp(-d / LID_BAND_PX)``, d the height in patch pixels above the
    upper and below the lower lid line in the pixel's column), or None when the eye is closed, too small or uniform. ``lids`` (6, 2) px, dlib order (corner, two
    upper, corner, two lower)."""
    p = np.asarray(lids, np.float64)
    if not np.isfinite(p).all():
        return None
    c0, c1 = p[0], p[3]
    axis = c1 - c0
    width = float(np.hypot(*axis))
    if width < MIN_EYE_PX:
        return None
    ex = axis / width
    ey = np.array([-ex[1], ex[0]])  # image-down when the eye is level (x right, y down)
    if not opening(p) >= MIN_OPEN:
        return None
    s = PATCH_EYE_PX / width
    W, H = PATCH_SIZE
    A = np.empty((2, 3))  # patch = A[:, :2] @ image + A[:, 2]
    A[0, :2], A[1, :2] = s * ex, s * ey
    A[:, 2] = np.array([0.5 * (W - 1), 0.5 * (H - 1)]) - A[:, :2] @ (0.5 * (c0 + c1))
    patch = cv2.warpAffine(gray, A, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    q = p @ A[:, :2].T + A[:, 2]
    mask = np.zeros((H, W), np.uint8)
    cv2.fillPoly(mask, [np.round(q * 4).astype(np.int32)], 1, shift=2)
    if MASK_ERODE_PX:
        mask = cv2.erode(mask, _ERODE, iterations=MASK_ERODE_PX)
    ys, xs = np.nonzero(mask)
    if len(xs) < MIN_PIXELS:
        return None
    vals = np.sort(patch[ys, xs].astype(np.float32))
    lo, hi = vals[int(0.05 * (len(vals) - 1))], vals[int(0.95 * (len(vals) - 1))]
    if float(hi - lo) < MIN_SPAN:
        return None
    D = cv2.morphologyEx(np.clip(float(hi) - patch.astype(np.float32), 0.0, None), cv2.MORPH_CLOSE, _GLINT)
    # the patch transform is s times a rotation: its inverse is its transpose over s squared
    xy = np.column_stack([xs, ys]).astype(np.float64)
    uv = (xy - A[:, 2]) @ (A[:, :2] / (s * s))
    # the lid lines' height at each pixel's column (upper: corner, 37/38 or 43/44, corner; lower: the others)
    up = q[[0, 1, 2, 3]]
    lo = q[[0, 5, 4, 3]]
    d_up = xy[:, 1] - np.interp(xy[:, 0], up[:, 0], up[:, 1])
    d_lo = np.interp(xy[:, 0], lo[:, 0], lo[:, 1]) - xy[:, 1]
    lids = np.exp(-np.abs(np.column_stack([d_up, d_lo])) / LID_BAND_PX)
    return uv, D[ys, xs].astype(np.float64), lids


def pixel_directions(uv: np.ndarray, centre: np.ndarray, radius: float, R: np.ndarray, T: np.ndarray,
                     camera) -> tuple[np.ndarray, np.ndarray]:
    """Where the camera rays of pixels ``uv`` (N, 2) meet the eyeball sphere (``centre`` (3,) head frame mm,
    ``radius`` mm; pose ``X_cam = R X_head + T``) in front: ``(u (M, 3) unit head-frame directions from the
    centre, hit (N,) bool)``."""
    d = np.column_stack([(uv[:, 0] - camera.cx) / camera.focal_px, (uv[:, 1] - camera.cy) / camera.focal_px,
                         np.ones(len(uv))])
    C = R @ np.asarray(centre, float) + T
    b = d @ C
    dd = np.einsum("ij,ij->i", d, d)
    disc = b * b - dd * (float(C @ C) - radius * radius)
    hit = disc > 0
    t = (b[hit] - np.sqrt(disc[hit])) / dd[hit]
    u = (t[:, None] * d[hit] - C) @ R / radius  # R^T (X - C), row-wise
    return u / np.linalg.norm(u, axis=1, keepdims=True), hit


def _grid(yaw: np.ndarray, pitch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gaze directions (3, M) of a ``yaw`` x ``pitch`` grid (radians, yaw-major) and their pitch prior (M,)."""
    Y, P = np.repeat(yaw, len(pitch)), np.tile(pitch, len(yaw))
    return directions(Y, P).T.copy(), PITCH_PRIOR * (P / np.radians(20.0)) ** 2


def _scores(u: np.ndarray, Dc: np.ndarray, g: np.ndarray, prior: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Pearson correlation of the soft iris cap of each gaze ``g`` (3, M) with the centred darkness ``Dc`` over
    the pixel directions ``u``, both orthogonal to the orthonormal columns ``Q`` (N, k), less the pitch
    ``prior`` (M,); shape (M,)."""
    pred = u @ g
    pred -= _COS_IRIS - 0.5 * EDGE_COS
    pred *= 1.0 / EDGE_COS
    np.minimum(pred, 1.0, out=pred)
    np.maximum(pred, 0.0, out=pred)  # (N, M): 0 outside the cap, 1 inside, linear across its edge
    pred -= Q @ (Q.T @ pred)
    num = Dc @ pred
    pred *= pred
    den = np.sqrt(pred.sum(axis=0) * float(Dc @ Dc)) + 1e-12
    return num / den - prior


_COARSE_YAW, _COARSE_PITCH = np.radians(GRID_DEG[0]), np.radians(GRID_DEG[1])
_COARSE_SHAPE = (len(_COARSE_YAW), len(_COARSE_PITCH))
_COARSE = _grid(_COARSE_YAW, _COARSE_PITCH)
_STEP = np.radians(REFINE_DEG)


def _parabola(a: float, b: float, c: float) -> float:
    d = a - 2.0 * b + c
    return 0.0 if d >= 0 else float(np.clip(0.5 * (a - c) / d, -0.5, 0.5))


def fit_gaze(u: np.ndarray, darkness: np.ndarray, nuisance: np.ndarray) -> tuple[np.ndarray, float]:
    """``([yaw, pitch] radians, confidence)`` of the gaze whose predicted iris best matches ``darkness`` (N,) at
    the pixel directions ``u`` (N, 3) (step 4 of the module docstring), both taken orthogonal to the columns of
    ``nuisance`` (N, k) (darkness that does not move with the gaze: the lid bands); NaN angles and 0 when
    flagged."""
    nan = np.full(2, np.nan)
    if len(u) < MIN_PIXELS:
        return nan, 0.0
    B = np.ones((len(u), 1 + nuisance.shape[1]))
    B[:, 1:] = nuisance
    # an orthonormal basis of B's columns: B L^-T, L the Cholesky factor of B^T B (a few columns, no QR's overhead)
    try:
        Q = B @ np.linalg.inv(np.linalg.cholesky(B.T @ B)).T
        if not np.abs(Q.T @ Q - np.eye(B.shape[1])).max() < 1e-6:
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:  # (nearly) dependent columns: a lid band that is flat over the pixels
        Q = np.linalg.qr(B)[0]
    Dc = darkness - Q @ (Q.T @ darkness)
    if not float(Dc @ Dc) > 1e-9 * float(darkness @ darkness):
        return nan, 0.0
    s = _scores(u, Dc, *_COARSE, Q)
    i, j = np.unravel_index(int(np.argmax(s)), _COARSE_SHAPE)
    fy, fp = _COARSE_YAW[i] + _STEP, _COARSE_PITCH[j] + _STEP
    s = _scores(u, Dc, *_grid(fy, fp), Q).reshape(len(fy), len(fp))
    i, j = np.unravel_index(int(np.argmax(s)), s.shape)
    best = float(s[i, j])
    if not best >= MIN_CONFIDENCE:
        return nan, 0.0
    h = float(_STEP[1] - _STEP[0])
    dy = _parabola(s[i - 1, j], best, s[i + 1, j]) if 0 < i < len(fy) - 1 else 0.0
    dp = _parabola(s[i, j - 1], best, s[i, j + 1]) if 0 < j < len(fp) - 1 else 0.0
    return np.array([fy[i] + h * dy, fp[j] + h * dp]), best


class GazeStage:
    """``GazeStage(eye_centres, pupils)``: the model's eyeball rotation centres and pupils (FP 3.5, 3.6), (2, 3)
    head frame mm, ``[left, right]``; each eye's radius is its pupil's distance from its centre."""

    def __init__(self, eye_centres: np.ndarray, pupils: np.ndarray):
        self.centres = np.asarray(eye_centres, np.float64).reshape(2, 3)
        self.radii = np.linalg.norm(np.asarray(pupils, np.float64).reshape(2, 3) - self.centres, axis=1)
        if not (np.isfinite(self.radii).all() and (self.radii > 0).all()):
            raise ValueError("gaze: the eyeball radii (pupil to eye centre) must be positive")
        self.openings = [deque(maxlen=OPEN_HISTORY), deque(maxlen=OPEN_HISTORY)]

    def closed(self, e: int, located_lids: np.ndarray) -> bool:
        """Whether eye ``e`` is closed by its located lid landmarks (6, 2) px: not locatable (not finite; the lid
        stage drops an eye the landmark cascade ran off, as on a closed eye), an opening below ``MIN_OPEN``, or
        below ``CLOSED_FRACTION`` of its usual opening (module constants); the opening joins its history."""
        o = opening(located_lids)
        if not o >= MIN_OPEN:
            return True
        h = self.openings[e]
        h.append(o)
        return len(h) >= 5 and o < CLOSED_FRACTION * float(np.percentile(h, OPEN_PERCENTILE))

    def estimate(self, gray: np.ndarray, landmarks: np.ndarray, R: np.ndarray, T: np.ndarray, camera,
                 shift: np.ndarray | None = None,
                 located: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per eye ``[left, right]``: ``angles`` (2, 2) ``[yaw, pitch]`` radians (NaN where flagged) and
        ``confidence`` (2,) in [0, 1] (0 where flagged), from the frame's ``landmarks`` (68, 2) px at the head pose
        ``R, T`` (camera frame);
        ``shift`` (2, 3) mm moves each eye centre (the identity's and the performer's offset of that eye's
        landmarks). ``located`` (68, 2) px: lid landmarks located in this picture, when ``landmarks`` are a
        model's projection: an eye they show closed (:meth:`closed`) is flagged; the stage keeps each eye's
        recent openings (one clip, one performer)."""
        out = np.full((2, 2), np.nan)
        conf = np.zeros(2)
        R = np.asarray(R, float)
        T = np.asarray(T, float)
        if not (np.isfinite(R).all() and np.isfinite(T).all()):
            return out, conf
        lm = np.asarray(landmarks, np.float64)
        for e, rows in enumerate(EYE_ROWS):
            if located is not None and self.closed(e, np.asarray(located, float)[list(rows)]):
                continue
            px = eye_pixels(gray, lm[list(rows)])
            if px is None:
                continue
            centre = self.centres[e] + (0.0 if shift is None else np.asarray(shift[e], float))
            u, hit = pixel_directions(px[0], centre, self.radii[e], R, T, camera)
            a, c = fit_gaze(u, px[1][hit], px[2][hit])
            if c > 0:
                out[e], conf[e] = a, min(c, 1.0)
        return out, conf

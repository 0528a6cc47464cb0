"""Stage 1: the target mesh's 68 landmarks (iBUG order, the model's definitions), in the target's frame.

Automatic: the Blender side renders the target with an orthographic camera (:class:`OrthoView`) from each of
:data:`CANDIDATE_VIEWS` until facecore's own front end (``facecore.landmarks.FaceDetector`` +
``ShapePredictor``) finds a face; the 68 image points are back-projected along the view direction onto the
nearest surface (:func:`back_project`). A head that faces none of the usual axes (turned about its up axis, lying
on its side, imported without the axis conversion) is searched for on every render turned in the image plane
(:data:`IMAGE_TURNS_DEG`, :func:`detect_turned`), on the two remaining axis views (:data:`EXTRA_VIEWS`) and on
the views between the axes (:data:`OBLIQUE_VIEWS`); points that do not fit a face (:func:`fits_face`: the
detector fired on the top or the back of the head) are passed over. The points found are then fitted by a
similarity (:func:`facing`) and the face rendered once more straight along its own forward axis
(:func:`facing_view`). Override: a JSON file of 68 3D points (:func:`load_points`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

# (forward = direction the camera looks along, up) in the target's frame, tried in order: Blender's Z-up with the
# face towards -Y, Y-up with the face towards +Z (OBJ/glTF/FBX data), then the two opposite-facing variants.
CANDIDATE_VIEWS = (((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
                   ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)), ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)))


# the remaining axis views (the face towards +-X: a head turned 90 deg about its up axis)
EXTRA_VIEWS = (((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)), ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
               ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))


def _oblique_views():
    """The 12 directions halfway between two axes and the 8 between three (a cube's edges and corners: every
    direction is within about 35 deg of one of them or of an axis), each with an up perpendicular to it (the
    in-plane turns of :func:`detect_turned` cover the rest)."""
    out = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        k = 3 - i - j
        for si in (1.0, -1.0):
            for sj in (1.0, -1.0):
                f = np.zeros(3)
                f[i], f[j] = si, sj
                up = np.zeros(3)
                up[k] = 1.0
                out.append((tuple(f / np.linalg.norm(f)), tuple(up)))
    for sx in (1.0, -1.0):
        for sy in (1.0, -1.0):
            for sz in (1.0, -1.0):
                f = np.array([sx, sy, sz]) / np.sqrt(3.0)
                up = np.array([0.0, 0.0, 1.0]) - f[2] * f
                out.append((tuple(f), tuple(up / np.linalg.norm(up))))
    return tuple(out)


# views between the axes (a head turned part of the way about its up axis: the frontal detector misses a face
# seen further than about 30 deg from the front), tried after every axis view
OBLIQUE_VIEWS = _oblique_views()
# in-plane turns (clockwise, degrees) of a render tried by detect_turned, the nearest to upright first: the
# detector finds a face rolled by up to about 15 deg from upright only
TURN_STEP_DEG = 20
IMAGE_TURNS_DEG = tuple(sorted(range(0, 360, TURN_STEP_DEG), key=lambda d: (min(d, 360 - d), d)))
REFINE_DEG = 8.0  # a view further than this from the face's own forward/up axes is re-rendered along them


# Fit weights for detected landmarks (register.LANDMARK_WEIGHTS order: jaw 0-16, brows 17-26, nose 27-35, eyes
# 36-47, outer lip 48-59, inner lip 60-67): a frontal detector's jaw points lie on the image outline, which
# back-projects onto the cheek's side rather than the model's jaw definition; an unpainted mesh has no brows and
# no iris to see (its eye points are off), and the model's lid and inner-lip points lie in creases.
DETECTED_WEIGHTS = np.concatenate([np.full(17, 0.05), np.full(10, 0.05), np.ones(9), np.full(12, 0.3),
                                   np.ones(12), np.full(8, 0.3)])


class LandmarkError(ValueError):
    """Landmarks that cannot be found or read; the message says why."""


@dataclass
class OrthoView:
    """An orthographic camera: image pixel (u, v) (origin at the top-left pixel's centre, x right, y down) looks
    at ``centre + right * x + up * y`` along ``forward``, with ``scale`` target units across the larger image
    side (Blender's ``ortho_scale``)."""

    centre: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    scale: float
    width: int
    height: int

    @property
    def right(self) -> np.ndarray:
        return np.cross(self.forward, self.up)

    @property
    def pixel(self) -> float:
        return self.scale / max(self.width, self.height)

    def project(self, X: np.ndarray) -> np.ndarray:
        """(n,3) target points -> (n,3): pixel u, pixel v, depth along ``forward``."""
        d = np.asarray(X, float) - self.centre
        u = d @ self.right / self.pixel + self.width / 2 - 0.5
        v = -(d @ self.up) / self.pixel + self.height / 2 - 0.5
        return np.stack([u, v, d @ self.forward], axis=1)


def view_for(V: np.ndarray, forward, up, width: int = 512, height: int = 512, margin: float = 1.1) -> OrthoView:
    """An :class:`OrthoView` along ``forward``/``up`` framing all of ``V`` (n,3)."""
    f = np.asarray(forward, float) / np.linalg.norm(forward)
    u = np.asarray(up, float) / np.linalg.norm(up)
    r = np.cross(f, u)
    lo, hi = V.min(0), V.max(0)
    c = 0.5 * (lo + hi)
    ext = max(np.ptp(V @ r), np.ptp(V @ u))
    return OrthoView(c, f, u, float(ext * margin), int(width), int(height))


def zoom(view: OrthoView, box, margin: float = 2.0) -> OrthoView:
    """The view re-centred on an image box ``[l, t, r, b]`` (pixels), ``margin`` times its size across."""
    l, t, r, b = (float(x) for x in box)
    cu, cv = 0.5 * (l + r), 0.5 * (t + b)
    px = view.pixel
    c = view.centre + view.right * (cu + 0.5 - view.width / 2) * px - view.up * (cv + 0.5 - view.height / 2) * px
    return OrthoView(c, view.forward, view.up, float(max(r - l, b - t) * px * margin), view.width, view.height)


def turned(view: OrthoView, deg: float) -> OrthoView:
    """The view whose render is ``view``'s render turned clockwise by ``deg`` about the image centre."""
    a = np.radians(deg)
    up = np.cos(a) * np.asarray(view.up, float) - np.sin(a) * view.right
    return OrthoView(view.centre, view.forward, up, view.scale, view.width, view.height)


def detect_turned(image: np.ndarray, view: OrthoView, turns=IMAGE_TURNS_DEG, detector=None):
    """Yields, for each of ``turns`` (clockwise degrees) in order under which facecore's detector finds a face in
    ``image`` (the render of ``view``; square), ``(degrees, turned view, box in that view's pixels)``."""
    import cv2

    from facecore.landmarks import FaceDetector

    det = detector or FaceDetector()
    h, w = image.shape[:2]
    for deg in turns:
        img = image if deg == 0 else cv2.warpAffine(
            image, cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), -float(deg), 1.0), (w, h),
            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        found = det.detect_one(img)
        if found is not None:
            yield deg, turned(view, deg), found.box


def facing(points: np.ndarray, model=None, weights=None):
    """``(forward, up)`` unit vectors of the face in the frame of its 68 landmarks ``points`` (68,3; NaN rows
    unknown): the model's +z (out of the face) and +y (up) under the similarity + identity fit of its landmarks."""
    from facecore import model as _model

    from .register import fit_landmarks

    m = model or _model.load()
    _, R, _, _ = fit_landmarks(m, points, DETECTED_WEIGHTS if weights is None else weights)
    return R @ np.array([0.0, 0.0, 1.0]), R @ np.array([0.0, 1.0, 0.0])


def fits_face(points: np.ndarray, model=None) -> bool:
    """Do 68 detected points (68,3; NaN rows unknown) fit a face (:func:`facecore.transfer.register.trusted_fit_mm`
    within ``FIT_MAX_MM`` under ``DETECTED_WEIGHTS``)? Points the detector found on something else (the top or the
    back of a head) do not."""
    from facecore import model as _model

    from .register import FIT_MAX_MM, trusted_fit_mm

    try:
        return trusted_fit_mm(model or _model.load(), points, DETECTED_WEIGHTS) <= FIT_MAX_MM
    except ValueError:  # too few usable points
        return False


def facing_view(V: np.ndarray, points: np.ndarray, view: OrthoView, model=None, width: int = 512,
                height: int = 512):
    """A view straight along the face found by ``points`` (68,3), or None when ``view`` is within REFINE_DEG of it
    already (forward and up)."""
    fwd, up = facing(points, model)
    cam = -fwd
    off = max(np.degrees(np.arccos(np.clip(cam @ view.forward, -1, 1))),
              np.degrees(np.arccos(np.clip(up @ view.up, -1, 1))))
    return None if off <= REFINE_DEG else view_for(V, cam, up, width, height)


def detect(image: np.ndarray, predictor=None, detector=None):
    """68 landmarks (68,2) float pixels of the largest face in ``image`` (uint8), and its box; None if no face."""
    from facecore.landmarks import FaceDetector, ShapePredictor

    det = (detector or FaceDetector()).detect_one(image)
    if det is None:
        return None
    sp = predictor or ShapePredictor.load()
    return sp.predict(image, det.box, mode="subpixel").astype(float), det.box


def back_project(points_px: np.ndarray, view: OrthoView, V: np.ndarray, tris: np.ndarray,
                 hole_ring: float = 0.12) -> np.ndarray:
    """Image points (n,2) -> (n,3) target points: the first surface hit along ``view.forward``.

    A landmark over an opening of the mesh (eye sockets without eyeballs, a parted mouth) would hit the back of
    the head: the surface around it is sampled on two rings (``hole_ring`` and twice that x the outer-eye-corner
    distance); when the hit lies more than 0.3 x that distance behind the median of the ring hits near the
    front-most one (or misses), it is put at that median depth instead. NaN where neither hits."""
    P = view.project(V)
    t = np.asarray(tris, np.int64)
    a, b, c = P[t[:, 0]], P[t[:, 1]], P[t[:, 2]]
    lo = np.minimum(np.minimum(a, b), c)[:, :2]
    hi = np.maximum(np.maximum(a, b), c)[:, :2]

    def depth(q):
        cand = np.nonzero((lo[:, 0] <= q[0]) & (hi[:, 0] >= q[0]) & (lo[:, 1] <= q[1]) & (hi[:, 1] >= q[1]))[0]
        if not len(cand):
            return np.nan
        A, B, C = a[cand, :2], b[cand, :2], c[cand, :2]
        den = (B[:, 1] - C[:, 1]) * (A[:, 0] - C[:, 0]) + (C[:, 0] - B[:, 0]) * (A[:, 1] - C[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = ((B[:, 1] - C[:, 1]) * (q[0] - C[:, 0]) + (C[:, 0] - B[:, 0]) * (q[1] - C[:, 1])) / den
            l2 = ((C[:, 1] - A[:, 1]) * (q[0] - C[:, 0]) + (A[:, 0] - C[:, 0]) * (q[1] - C[:, 1])) / den
        l3 = 1 - l1 - l2
        inside = (np.abs(den) > 1e-12) & (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        if not inside.any():
            return np.nan
        k = np.nonzero(inside)[0]
        return float(np.min(l1[k] * a[cand[k], 2] + l2[k] * b[cand[k], 2] + l3[k] * c[cand[k], 2]))

    pts = np.asarray(points_px, float)
    iod = float(np.linalg.norm(pts[36] - pts[45])) if len(pts) == 68 else 0.0
    iod_units = iod * view.pixel
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    out = np.full((len(pts), 3), np.nan)
    for i, q in enumerate(pts):
        z = depth(q)
        if iod > 0:
            ring = np.array([depth(q + r * np.array([np.cos(x), np.sin(x)]))
                             for r in (hole_ring * iod, 2 * hole_ring * iod) for x in ang])
            ring = ring[np.isfinite(ring)]
            if len(ring) >= 8:
                front = ring[ring < ring.min() + 0.15 * iod_units]  # the face around it, not the back of the head
                zs = float(np.median(front))
                if not np.isfinite(z) or z > zs + 0.3 * iod_units:
                    z = zs
        if np.isfinite(z):
            out[i] = (view.centre + view.right * (q[0] + 0.5 - view.width / 2) * view.pixel
                      - view.up * (q[1] + 0.5 - view.height / 2) * view.pixel + view.forward * z)
    return out


def load_points(path) -> np.ndarray:
    """68 user-placed 3D points from JSON: ``[[x, y, z], ...]`` or ``{"points": [...]}`` (null = unknown), in the
    target mesh's frame and unit (world space for a Blender object). Errors name the file."""
    try:
        raw = json.loads(open(path, encoding="utf-8").read())
    except (OSError, ValueError) as exc:
        raise LandmarkError(f"{path}: cannot read landmark JSON ({exc})") from exc
    pts = raw.get("points") if isinstance(raw, dict) else raw
    if not isinstance(pts, list) or len(pts) != 68:
        raise LandmarkError(f"{path}: expected 68 points, got {len(pts) if isinstance(pts, list) else type(pts).__name__}")
    out = np.full((68, 3), np.nan)
    for i, p in enumerate(pts):
        if p is None:
            continue
        try:
            out[i] = [float(x) for x in p]
        except (TypeError, ValueError):
            raise LandmarkError(f"{path}: point {i} is not [x, y, z]: {p!r}") from None
    return out

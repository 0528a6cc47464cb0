"""The demo avatar as plain arrays (no bpy): what ``blender_addon.avatar`` turns into Blender data.

Built from the head model (``facecore.model.load()``: mean (V,3) mm, triangles, helpers for eyes /
teeth / tongue, ``exp_basis`` with the 52 ARKit units) and the FDT (``facecore.fdt.load()``: ``fap_ids``,
``ranges`` (n,2) FAP units, ``basis`` (n,V,3) mm per FAP unit):

* the head mesh with a ``Basis`` key and one **FAP-named** key per FDT FAP, its shape = mean + the key's field
  (``facecore.retarget.keybasis``: the FAP's own FDT field, or with the ``jaw_relative`` basis of the real head
  the lower lip carried by open_jaw) * upper bound of the key's range (key value 1.0 = the key at that bound;
  ``slider_min`` = lower/upper for bidirectional FAPs, DEVELOPERS.md), and one **ARKit-named** key per ARKit unit
  (shape = mean + exp_basis, weight 1.0). The key ranges (stored on the head as ``facecore_fap_ranges``, the basis
  as ``facecore_key_basis``, both used by retargeting) are the parts of the FDT ranges over which each key alone
  keeps the face whole (:func:`whole_key_ranges`, :class:`GeometryCheck`);
* helper meshes (eyes, lashes, teeth, tongue), with FAP keys from the FDT's ``helper_basis`` (lashes on the
  lids, lower teeth and tongue with the jaw) and their own ARKit keys when the model has ``helper_exp_basis``;
* a head bone from the MPEG-4 head pivot (FP 7.1) pointing up.

Coordinates are converted from the head frame (mm; +x face's left, +y up, +z forward) to Blender
object space (metres; +X character's left, +Y backwards, +Z up): ``(x, y, z) -> (x, -z, y) / 1000``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import keybasis
from .mapping import ARKIT_NAMES, fap_name
from .rotation import HEAD_TO_BLENDER

MM_TO_M = 1e-3

MATERIALS = {  # name -> RGBA base colour (linear)
    "facecore_skin": (0.80, 0.55, 0.45, 1.0),
    "facecore_eye": (0.92, 0.92, 0.90, 1.0),
    "facecore_teeth": (0.90, 0.88, 0.80, 1.0),
    "facecore_tongue": (0.70, 0.25, 0.25, 1.0),
    "facecore_lashes": (0.05, 0.04, 0.03, 1.0),
    "facecore_lips": (0.55, 0.22, 0.22, 1.0),
    "facecore_brows": (0.12, 0.08, 0.05, 1.0),
    "facecore_iris": (0.20, 0.12, 0.06, 1.0),
    "facecore_pupil": (0.01, 0.01, 0.01, 1.0),
}


def to_blender(points_mm) -> np.ndarray:
    """(..., 3) head-frame mm -> Blender object-space metres."""
    return (np.asarray(points_mm, dtype=np.float64) @ HEAD_TO_BLENDER.T) * MM_TO_M


@dataclass
class MeshPart:
    name: str
    vertices: np.ndarray  # (V, 3) metres, Blender object space
    triangles: np.ndarray  # (T, 3) int
    material: str
    shape_keys: dict = field(default_factory=dict)  # key name -> (V, 3) absolute positions, metres
    slider_min: dict = field(default_factory=dict)  # key name -> slider_min (< 0 for bidirectional FAPs)
    extra_materials: list = field(default_factory=list)  # material slots 1.. (slot 0 = ``material``)
    face_material: np.ndarray | None = None  # (T,) int slot per triangle, or None (all slot 0)


@dataclass
class AvatarSpec:
    parts: list  # [MeshPart], parts[0] is the head
    bone_head: np.ndarray  # (3,) metres: the head bone's root (the head rotation pivot)
    bone_tail: np.ndarray  # (3,) metres
    fap_keys: list  # FAP-named keys on the head
    arkit_keys: list  # ARKit-named keys on the head
    source: str  # "model <version> + FDT" or "synthetic"
    fap_ranges: dict = field(default_factory=dict)  # FAP number -> (lower, upper) the keys were built with
    key_basis: keybasis.KeyBasis = keybasis.PLAIN  # which fields the FAP keys move (``facecore_key_basis``)

    @property
    def head(self) -> MeshPart:
        return self.parts[0]


def build_spec(model, fdt, source: str = "") -> AvatarSpec:
    """Arrays of the demo avatar from a head model and an FDT (duck-typed, see the module docstring).

    The FAP keys are built for the key ranges of :func:`whole_key_ranges` for a head model with lid/mouth loops
    and feature points, else for the FDT ranges (the synthetic stand-in).
    The FAP keys' basis: :func:`avatar_key_basis` (``jaw_relative`` for such a head model, else plain)."""
    mean = np.asarray(model.mean, dtype=np.float64)
    if fdt is None:  # no FDT yet: ARKit-named keys only
        ids, ranges, basis = [], np.zeros((0, 2)), np.zeros((0, len(mean), 3))
    else:
        basis = np.asarray(fdt.basis, dtype=np.float64)
        ids = [int(k) for k in np.asarray(fdt.fap_ids).ravel()]
        ranges = np.asarray(fdt.ranges, dtype=np.float64).reshape(len(ids), 2)
    if basis.shape != (len(ids), len(mean), 3):
        raise ValueError(f"FDT basis {basis.shape} does not fit the head model's {len(mean)} vertices "
                         f"and {len(ids)} FAPs")
    key_basis = avatar_key_basis(model, ids)
    key_ranges = None
    if ids and hasattr(model, "loops") and hasattr(model, "fp"):
        key_ranges = cached_whole_key_ranges(model, fdt, key_basis)
    basis = key_basis.key_fields(ids, basis)
    if key_ranges:
        ranges = np.array([key_ranges.get(k, tuple(ranges[i])) for i, k in enumerate(ids)], dtype=np.float64)
    head = MeshPart("facecore_head", to_blender(mean), np.asarray(model.triangles, dtype=np.int64), "facecore_skin")
    _paint_head(head, model, mean)
    fap_keys, fap_ranges = [], {}
    for i, k in enumerate(ids):
        lo, hi = ranges[i]
        if hi <= 0:
            continue
        fap_ranges[k] = (float(lo), float(hi))
        name = fap_name(k)
        head.shape_keys[name] = to_blender(mean + hi * basis[i])
        if lo < 0:
            head.slider_min[name] = max(-10.0, float(lo / hi))
        fap_keys.append(name)
    arkit_keys = []
    exp_names = list(getattr(model, "exp_names", ()))
    exp_basis = getattr(model, "exp_basis", None)
    arkit_set = set(ARKIT_NAMES)
    for j, nm in enumerate(exp_names):
        if nm in arkit_set and exp_basis is not None:
            head.shape_keys[nm] = to_blender(mean + np.asarray(exp_basis[j], dtype=np.float64))
            arkit_keys.append(nm)
    parts = [head]
    helper_exp = getattr(model, "helper_exp_basis", {}) or {}
    for hname, (verts, tris) in sorted((getattr(model, "helpers", {}) or {}).items()):
        mat = ("facecore_lashes" if "lash" in hname else "facecore_eye" if "eye" in hname else "facecore_teeth" if "teeth" in hname or "tooth" in hname
               else "facecore_tongue" if "tongue" in hname else "facecore_skin")
        v = np.asarray(verts, dtype=np.float64)
        part = MeshPart(f"facecore_{hname}", to_blender(v), np.asarray(tris, dtype=np.int64), mat)
        if mat == "facecore_eye":
            _paint_eye(part, v, np.asarray(tris, dtype=np.int64))
        fb = (getattr(fdt, "helper_basis", {}) or {}).get(hname) if fdt is not None else None
        if fb is not None and len(fb) == len(ids):
            fb = key_basis.key_fields(ids, fb)
            for i, k in enumerate(ids):  # FAP keys of the helper (teeth follow open_jaw, lids' lashes ...)
                lo, hi = ranges[i]
                if hi > 0 and np.abs(fb[i]).max() > 1e-9:
                    name = fap_name(k)
                    part.shape_keys[name] = to_blender(v + hi * np.asarray(fb[i], dtype=np.float64))
                    if lo < 0:
                        part.slider_min[name] = max(-10.0, float(lo / hi))
        hb = helper_exp.get(hname)
        if hb is not None:
            for j, nm in enumerate(exp_names):
                if nm in arkit_set and np.abs(hb[j]).max() > 1e-6:
                    part.shape_keys[nm] = to_blender(v + np.asarray(hb[j], dtype=np.float64))
        parts.append(part)
    pivot = getattr(model, "pivot", None)
    if pivot is None:  # no pivot: below the centre of the mesh's lower back
        lo, hi = mean.min(axis=0), mean.max(axis=0)
        pivot = np.array([0.0, lo[1], 0.5 * (lo[2] + hi[2]) - 0.25 * (hi[2] - lo[2])])
    height = float(np.ptp(mean[:, 1])) or 100.0
    root = to_blender(np.asarray(pivot, dtype=np.float64))
    tail = to_blender(np.asarray(pivot, dtype=np.float64) + [0.0, 0.6 * height, 0.0])
    return AvatarSpec(parts=parts, bone_head=root, bone_tail=tail, fap_keys=fap_keys, arkit_keys=arkit_keys,
                      source=source or f"model {getattr(model, 'version', '?')} + FDT", fap_ranges=fap_ranges,
                      key_basis=key_basis)


def avatar_key_basis(model, ids) -> keybasis.KeyBasis:
    """The basis of facecore's own FAP keys over the FAPs ``ids``: ``jaw_relative`` for a head model whose keys are
    judged whole (lid/mouth loops and feature points: the real head), plain for the synthetic stand-in grid."""
    if hasattr(model, "loops") and hasattr(model, "fp"):
        return keybasis.jaw_relative(ids)
    return keybasis.PLAIN


def _paint_head(part: MeshPart, model, mean: np.ndarray) -> None:
    """Lips and eyebrows as material regions of the head (from the model's MPEG-4 feature points), so
    renders of the demo head show the features a face detector and landmark predictor look for."""
    fp = getattr(model, "fp_positions", None)
    if fp is None:
        return
    try:
        p = dict(zip(["8.1", "8.2", "8.3", "8.4", "4.1", "4.3", "4.5", "4.2", "4.4", "4.6"],
                     fp(names=["8.1", "8.2", "8.3", "8.4", "4.1", "4.3", "4.5", "4.2", "4.4", "4.6"])))
    except (KeyError, ValueError):
        return
    tris = part.triangles
    cen = mean[tris].mean(axis=1)  # (T, 3) mm
    mat = np.zeros(len(tris), dtype=np.int64)
    # lips: an ellipse through the outer lip corners and mid points, on the front of the face
    cy = 0.5 * (p["8.1"][1] + p["8.2"][1])
    a = 0.5 * abs(p["8.3"][0] - p["8.4"][0]) + 1.0
    b = 0.5 * abs(p["8.1"][1] - p["8.2"][1]) + 1.0
    lips = (((cen[:, 0] / a) ** 2 + ((cen[:, 1] - cy) / b) ** 2) <= 1.0) & (cen[:, 2] > p["8.3"][2] - 8.0)
    mat[lips] = 1
    # brows: a 4 mm band around the polyline 4.1-4.3-4.5 (and its mirror), front half only
    brows = np.zeros(len(tris), dtype=bool)
    for chain in (("4.1", "4.3", "4.5"), ("4.2", "4.4", "4.6")):
        for s0, s1 in zip(chain[:-1], chain[1:]):
            a0, a1 = p[s0][:2], p[s1][:2]
            d = a1 - a0
            t = np.clip(((cen[:, :2] - a0) @ d) / max(float(d @ d), 1e-9), 0.0, 1.0)
            dist = np.linalg.norm(cen[:, :2] - (a0 + t[:, None] * d), axis=1)
            brows |= (dist < 4.0) & (cen[:, 2] > 0.0)
    mat[brows] = 2
    part.extra_materials = ["facecore_lips", "facecore_brows"]
    part.face_material = mat


def _paint_eye(part: MeshPart, verts: np.ndarray, tris: np.ndarray) -> None:
    """Iris and pupil on an eyeball helper: triangles within 24 deg / 9 deg of the eye's forward axis (+z)."""
    c = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    d = verts[tris].mean(axis=1) - c
    ang = np.degrees(np.arccos(np.clip(d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-9), -1, 1)))
    mat = np.where(ang < 9.0, 2, np.where(ang < 24.0, 1, 0))
    part.extra_materials = ["facecore_iris", "facecore_pupil"]
    part.face_material = mat


@dataclass
class _GridModel:
    """A head-model stand-in on the synthetic FDT grid (tests, and when the real model is absent)."""

    mean: np.ndarray
    triangles: np.ndarray
    exp_names: tuple = ()
    exp_basis: np.ndarray | None = None
    helpers: dict = field(default_factory=dict)
    pivot: np.ndarray | None = None
    version: str = "synthetic"


def synthetic_sources(spacing_mm: float = 6.0):
    """``(model, fdt)`` built from ``facecore.fap.synthetic`` (a curved grid with Gaussian FAP bumps),
    plus three ARKit units (jawOpen, eyeBlinkLeft, mouthSmileRight) and two spherical eyes. Clearly
    synthetic: for tests and for running the pipeline before the real model is built."""
    from facecore.fap.synthetic import FP_POS, make_fdt

    fdt = make_fdt(spacing_mm=spacing_mm)
    mean = fdt.mean
    xs = np.unique(mean[:, 0])
    ys = np.unique(mean[:, 1])
    nx, ny = len(xs), len(ys)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tris = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])

    def bump(centre, sigma, vec, amp):
        r2 = ((mean[:, :2] - np.asarray(centre[:2])) ** 2).sum(axis=1)
        return np.exp(-0.5 * r2 / sigma**2)[:, None] * np.asarray(vec)[None, :] * amp

    exp = np.stack([bump(FP_POS["2.1"], 25, (0, -1, 0), 15.0),  # jawOpen: chin down 15 mm
                    bump(FP_POS["3.1"], 5, (0, -1, 0), 8.0),  # eyeBlinkLeft
                    bump(FP_POS["2.5"], 8, (-0.5, 0.8, 0), 6.0)])  # mouthSmileRight
    helpers = {}
    for nm, centre in (("eye_l", (32.0, -2.0, -2.0)), ("eye_r", (-32.0, -2.0, -2.0))):
        v, t = _sphere(np.asarray(centre), 11.0)
        helpers[nm] = (v, t)
    model = _GridModel(mean=mean, triangles=tris, exp_names=("jawOpen", "eyeBlinkLeft", "mouthSmileRight"),
                       exp_basis=exp, helpers=helpers, pivot=np.array([0.0, -100.0, -60.0]))
    return model, fdt


def _sphere(centre, radius, n_lat=8, n_lon=12):
    verts = []
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append((np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)))
    verts = [(0, 1, 0)] + verts + [(0, -1, 0)]
    v = np.asarray(verts) * radius + centre
    tris = []
    for j in range(n_lon):
        tris.append((0, 1 + (j + 1) % n_lon, 1 + j))
    for i in range(n_lat - 2):
        r0, r1 = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            j1 = (j + 1) % n_lon
            tris += [(r0 + j, r0 + j1, r1 + j1), (r0 + j, r1 + j1, r1 + j)]
    last = len(v) - 1
    r0 = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        tris.append((r0 + j, r0 + (j + 1) % n_lon, last))
    return v, np.asarray(tris)


def real_sources():
    """``(model, fdt, notes)`` from ``facecore.model.load()`` and ``facecore.fdt.load()``. Raises
    RuntimeError when the model is missing; a missing FDT gives ``fdt = None`` (ARKit keys only) and a note."""
    try:
        from facecore import model as _model
    except ImportError as exc:
        raise RuntimeError(f"the head model module is not available ({exc})") from exc
    try:
        m = _model.load()
    except Exception as exc:  # ModelError: file missing
        raise RuntimeError(f"the head model could not be loaded: {exc}") from exc
    notes = []
    try:
        from facecore import fdt as _fdt

        f = _fdt.load()
    except Exception as exc:  # noqa: BLE001 - ImportError or a missing table
        f = None
        notes.append(f"no FAP-named keys: the FDT is not available ({exc})")
    return m, f, notes


# -- the geometry criterion of the demo avatar's keys ------------------------------------------------------------
# All in the head frame (mm). A deformed head passes when every number of GeometryCheck.measure is inside its bound.
STRETCH_MAX = 4.0  # principal stretch of any head triangle (the model's own jawOpen target reaches 4.1)
STRETCH_MIN = 0.15  # principal compression of any head triangle
TEAR_MAX = 1.0  # a lip or lid vertex may leave the mean motion of its neighbours by this many mean rest edge lengths
LASH_MM = 1.0  # the roots of the lashes (lash vertices within LASH_ROOT_MM of the lid margin) stay on the margin
LASH_ROOT_MM = 3.0
EYE_MM = 0.5  # no skin vertex outside an eyeball at rest sinks into it deeper than this
TEETH_MM = 1.0  # the lower teeth and the tongue follow the chin's jaw point 2.1 within this (+ 10 % of its motion)
RIGID_MM = 0.01  # eyeballs and upper teeth do not move with any FAP key
MOUTH_OUT_MM = 0.5  # no tooth or tongue vertex gets further than this outside the skin covering it (4 views)
MOUTH_HELPERS = ("teeth_lower", "teeth_upper", "tongue")


def from_blender(points_m) -> np.ndarray:
    """Inverse of :func:`to_blender`: Blender object-space metres -> head-frame mm."""
    return (np.asarray(points_m, dtype=np.float64) / MM_TO_M) @ HEAD_TO_BLENDER


def _rest_frames(rest: np.ndarray, tris: np.ndarray):
    a, b, c = (rest[tris[:, i]] for i in range(3))
    u, w = b - a, c - a
    n = np.cross(u, w)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    e1 = u / np.linalg.norm(u, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    P = np.stack([np.stack([(u * e1).sum(1), (w * e1).sum(1)], 1), np.stack([(u * e2).sum(1), (w * e2).sum(1)], 1)], 1)
    return np.linalg.inv(P), n


def triangle_stretch(rest: np.ndarray, tris: np.ndarray, deformed: np.ndarray, frames=None):
    """Per triangle ``(s_max, s_min, cos)``: the principal stretches of the in-plane affine map rest -> deformed
    (1 = unchanged) and the cosine between the rest and deformed normals (<= 0 = flipped). ``frames``: the
    rest triangles' ``_rest_frames`` when already computed."""
    Pinv, n = frames if frames is not None else _rest_frames(rest, tris)
    A, B, C = (deformed[tris[:, i]] for i in range(3))
    F = np.stack([B - A, C - A], 2) @ Pinv  # (T,3,2)
    g11, g22, g12 = (F[:, :, 0] ** 2).sum(1), (F[:, :, 1] ** 2).sum(1), (F[:, :, 0] * F[:, :, 1]).sum(1)
    half, disc = 0.5 * (g11 + g22), np.sqrt(0.25 * (g11 - g22) ** 2 + g12**2)  # eigenvalues of F^T F
    n2 = np.cross(B - A, C - A)
    n2 /= np.maximum(np.linalg.norm(n2, axis=1, keepdims=True), 1e-300)
    return np.sqrt(half + disc), np.sqrt(np.maximum(half - disc, 0.0)), (n * n2).sum(1)


def _polyline_distance(points: np.ndarray, loop_points: np.ndarray) -> np.ndarray:
    """(n,) distance of each point to the closed polyline through ``loop_points`` (m,3)."""
    a, b = loop_points, np.roll(loop_points, -1, axis=0)
    ab = b - a
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(2) / np.maximum((ab * ab).sum(1), 1e-12)[None], 0, 1)
    return np.linalg.norm(points[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)


def _beyond_skin(head, tris, pts, axis: int, sign: float) -> np.ndarray:
    """(n,) how far (mm) each point lies beyond the outermost skin seen from direction ``sign`` * axis ``axis``
    (the skin triangles facing that way whose projection covers the point); -inf where none covers it."""
    u = np.zeros(3)
    u[axis] = sign
    a, b, c = head[tris[:, 0]], head[tris[:, 1]], head[tris[:, 2]]
    face = (np.cross(b - a, c - a) @ u) > 0
    a, b, c = a[face], b[face], c[face]
    ax = [i for i in range(3) if i != axis]
    lo = np.minimum(np.minimum(a, b), c)[:, ax]
    hi = np.maximum(np.maximum(a, b), c)[:, ax]
    P = pts[:, ax]
    eps = 1e-6  # mm: points on a shared edge (the midline) belong to both triangles
    pi, ti = np.nonzero(((P[:, None] >= lo[None] - eps) & (P[:, None] <= hi[None] + eps)).all(2))  # bbox candidates
    A, v0, v1 = a[ti][:, ax], (b - a)[ti][:, ax], (c - a)[ti][:, ax]
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    w = P[pi] - A
    l1 = (w[:, 0] * v1[:, 1] - w[:, 1] * v1[:, 0]) / den
    l2 = (v0[:, 0] * w[:, 1] - v0[:, 1] * w[:, 0]) / den
    ok = (l1 >= -1e-6) & (l2 >= -1e-6) & (l1 + l2 <= 1 + 1e-6)
    h = sign * ((1 - l1 - l2) * a[ti, axis] + l1 * b[ti, axis] + l2 * c[ti, axis])
    top = np.full(len(pts), -np.inf)
    np.maximum.at(top, pi[ok], h[ok])
    return np.where(np.isfinite(top), sign * pts[:, axis] - top, -np.inf)


class GeometryCheck:
    """Does a deformed head (and its helpers) keep the face whole? Built once from the head model (rest = ``mean``).

    ``measure(head, helpers)`` returns the worst value of every criterion (dict, mm or ratios):

    * ``flipped``: head triangles whose normal turned by more than 90 deg; ``stretch_max`` / ``stretch_min``:
      the largest / smallest principal stretch of any head triangle (bounds STRETCH_MAX / STRETCH_MIN); except
      the folds, the triangles that the model's own expression targets (``exp_basis``, artist-made) already flip
      or over-stretch at full weight: the mouth corners, the canthi, the lid creases and the inner lips;
    * ``tear``: the largest distance (in mean rest edge lengths of its 1-ring) between the motion of a lip or
      lid-margin vertex (``regions["lips"]``, the ``mouth`` and eye loops and their first ring) and the mean motion
      of its neighbours;
    * ``lash_mm``: how much further from the lid margin (a closed polyline) a lash root is than at rest;
    * ``eye_mm``: how deep a skin vertex that is outside an eyeball at rest sinks into it;
    * ``teeth_mm``: how far the lower teeth and the tongue are from following the jaw point 2.1, beyond
      10 % of 2.1's motion; ``rigid_mm``: how far the eyeballs and the upper teeth moved;
    * ``mouth_out_mm``: how far a tooth or tongue vertex lies in front of (+z), below (-y) or beside (+-x; the
      cheek of its own side) the outermost skin that covers it in that view (negative: hidden behind the lips,
      the chin and the cheeks).
    """

    def __init__(self, model):
        self.m = model
        self.rest = np.asarray(model.mean, dtype=np.float64)
        self.tris = np.asarray(model.triangles, dtype=np.int64)
        self.frames = _rest_frames(self.rest, self.tris)
        # the folds: triangles that one of the model's own (artist-made) expression targets at full weight flips or
        # stretches beyond the bounds (mouth corners, canthi, lid creases, inner lips); they are judged by the tear
        # criterion of their vertices only
        fold = np.zeros(len(self.tris), bool)
        for unit in np.asarray(getattr(model, "exp_basis", None) if getattr(model, "exp_basis", None) is not None
                               else np.zeros((0,) + self.rest.shape)):
            s1, s2, cos = triangle_stretch(self.rest, self.tris, self.rest + unit, self.frames)
            fold |= (cos <= 0) | (s1 > STRETCH_MAX) | (s2 < STRETCH_MIN)
        self.judged = ~fold
        V = len(self.rest)
        e = np.concatenate([self.tris[:, [0, 1]], self.tris[:, [1, 2]], self.tris[:, [2, 0]]])
        e = np.unique(np.sort(e, axis=1), axis=0)
        rim = np.zeros(V, bool)
        for k in ("mouth", "eye_l", "eye_r"):
            rim[np.asarray(model.loops[k])] = True
        ring = rim.copy()
        ring[e[rim[e[:, 0]], 1]] = True
        ring[e[rim[e[:, 1]], 0]] = True
        ring[np.asarray(model.regions["lips"])] = True
        self.watch = np.flatnonzero(ring)
        self.deg = np.bincount(e.ravel(), minlength=V).astype(np.float64)
        from scipy.sparse import coo_matrix

        self.avg = coo_matrix((np.concatenate([1.0 / self.deg[e[:, 0]], 1.0 / self.deg[e[:, 1]]]),
                               (np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]]))),
                              shape=(V, V)).tocsr()  # mean over a vertex's neighbours
        rest_len = np.linalg.norm(self.rest[e[:, 0]] - self.rest[e[:, 1]], axis=1)
        self.mean_edge = np.bincount(e.ravel(), weights=np.concatenate([rest_len, rest_len]), minlength=V) / self.deg
        helpers = getattr(model, "helpers", {}) or {}
        self.helpers_rest = {h: np.asarray(v, dtype=np.float64) for h, (v, _) in helpers.items()}
        self.lash_root = {}  # lash helper -> (lid margin loop, root vertex ids, their rest distance to the margin)
        for h, v in self.helpers_rest.items():
            if h.startswith("eyelashes"):
                loop = np.asarray(model.loops["eye_l" if h.endswith("_l") else "eye_r"])
                d = _polyline_distance(v, self.rest[loop])
                roots = np.flatnonzero(d <= LASH_ROOT_MM)
                self.lash_root[h] = (loop, roots, d[roots])
        mouth = [self.helpers_rest[h] for h in MOUTH_HELPERS if h in self.helpers_rest]
        self.mouth_views = []  # (axis, sign, skin triangles that can cover the teeth and the tongue in that view)
        if mouth:
            pts = np.concatenate(mouth)
            cen = self.rest[self.tris].mean(1)
            r = self.rest[self.tris]
            nrm = np.cross(r[:, 1] - r[:, 0], r[:, 2] - r[:, 0])
            for axis, sign in ((2, 1.0), (1, -1.0), (0, 1.0), (0, -1.0)):  # front, below, left, right
                ax = [i for i in range(3) if i != axis]
                near = ((cen[:, ax] >= pts[:, ax].min(0) - 15.0) & (cen[:, ax] <= pts[:, ax].max(0) + 15.0)).all(1)
                if axis == 0:  # from the side: the cheek of that side (not the far side seen through the mouth)
                    near &= sign * cen[:, 0] > 0
                self.mouth_views.append((axis, sign, self.tris[near & (sign * nrm[:, axis] > -0.5 *
                                                                         np.linalg.norm(nrm, axis=1))]))

        self.eyes = []
        for h, c in (("eye_l", model.eye_centres[0]), ("eye_r", model.eye_centres[1])):
            if h in self.helpers_rest:
                c = np.asarray(c, dtype=np.float64)
                r = float(np.median(np.linalg.norm(self.helpers_rest[h] - c, axis=1)))
                outside = np.flatnonzero(np.linalg.norm(self.rest - c, axis=1) >= r)
                self.eyes.append((h, c, r, outside))

    def measure(self, head: np.ndarray, helpers: dict | None = None, mouth: bool = True) -> dict:
        """The worst value of every criterion (see the class docstring); ``mouth=False`` skips the (slower)
        ``mouth_out_mm`` view test."""
        head = np.asarray(head, dtype=np.float64)
        s1, s2, cos = (x[self.judged] for x in triangle_stretch(self.rest, self.tris, head, self.frames))
        d = head - self.rest
        lap = np.linalg.norm(d - self.avg @ d, axis=1) / self.mean_edge
        out = {"flipped": int((cos <= 0).sum()), "stretch_max": float(s1.max()), "stretch_min": float(s2.min()),
               "tear": float(lap[self.watch].max()), "lash_mm": 0.0, "eye_mm": 0.0, "teeth_mm": 0.0, "rigid_mm": 0.0,
               "mouth_out_mm": -np.inf}
        for h, c, r, outside in self.eyes:
            out["eye_mm"] = max(out["eye_mm"], float((r - np.linalg.norm(head[outside] - c, axis=1)).max()))
        helpers = helpers or {}
        jaw = self.m.fp("2.1", head) - self.m.fp("2.1")
        for h, v in helpers.items():
            if h not in self.helpers_rest:
                continue
            dv = np.asarray(v, dtype=np.float64) - self.helpers_rest[h]
            if h in MOUTH_HELPERS and mouth:
                p = np.asarray(v, dtype=np.float64)
                for axis, sign, tris in self.mouth_views:
                    q = p[sign * p[:, 0] > 0] if axis == 0 else p
                    if len(q):
                        out["mouth_out_mm"] = max(out["mouth_out_mm"], float(_beyond_skin(head, tris, q, axis, sign).max()))
            if h in self.lash_root:
                loop, roots, d0 = self.lash_root[h]
                d1 = _polyline_distance(np.asarray(v, dtype=np.float64)[roots], head[loop])
                out["lash_mm"] = max(out["lash_mm"], float((d1 - d0).max()))
            elif h in ("teeth_lower", "tongue"):
                off = float(np.linalg.norm(dv - jaw, axis=1).max()) - 0.1 * float(np.linalg.norm(jaw))
                out["teeth_mm"] = max(out["teeth_mm"], off)
            else:  # eyeballs (rotated by bones, not keys) and the upper teeth
                out["rigid_mm"] = max(out["rigid_mm"], float(np.linalg.norm(dv, axis=1).max()))
        return out

    @staticmethod
    def failures(report: dict) -> list:
        """The criteria ``report`` (from :meth:`measure`) violates, as short strings (empty = the face is whole)."""
        bad = []
        if report["flipped"]:
            bad.append(f"{report['flipped']} flipped triangles")
        for key, bound, sign in (("stretch_max", STRETCH_MAX, 1), ("stretch_min", STRETCH_MIN, -1),
                                 ("tear", TEAR_MAX, 1), ("lash_mm", LASH_MM, 1), ("eye_mm", EYE_MM, 1),
                                 ("teeth_mm", TEETH_MM, 1), ("rigid_mm", RIGID_MM, 1),
                                 ("mouth_out_mm", MOUTH_OUT_MM, 1)):
            if sign * report[key] > sign * bound:
                bad.append(f"{key} {report[key]:.2f} (bound {bound})")
        return bad


def _mirror_name(name: str) -> str:
    for a, b in (("_l_", "_r_"), ("_lm", "_rm")):
        if a in name:
            return name.replace(a, b)
    return name


CRITERION_VERSION = "5"  # bump when a bound or a criterion above changes (invalidates cached key ranges)


def cached_whole_key_ranges(model, fdt, key_basis: keybasis.KeyBasis | None = None) -> dict:
    """:func:`whole_key_ranges`, cached in ``cache_dir("avatar")`` by the model version, the FDT's bytes, the key
    basis (default :func:`avatar_key_basis`) and CRITERION_VERSION (the search takes seconds; the result is
    deterministic)."""
    import hashlib
    import json
    import os

    from facecore.paths import cache_dir

    ids = [int(x) for x in np.asarray(fdt.fap_ids).ravel()]
    key_basis = key_basis if key_basis is not None else avatar_key_basis(model, ids)
    h = hashlib.sha256(f"{getattr(model, 'version', '?')}|{CRITERION_VERSION}|{key_basis.to_json()}".encode())
    h.update(np.ascontiguousarray(np.asarray(fdt.basis, dtype=np.float32)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(fdt.ranges, dtype=np.float64)).tobytes())
    for name in sorted(getattr(fdt, "helper_basis", {}) or {}):
        h.update(np.ascontiguousarray(np.asarray(fdt.helper_basis[name], dtype=np.float32)).tobytes())
    path = cache_dir("avatar") / f"key_ranges_{h.hexdigest()[:20]}.json"
    try:
        return {int(k): tuple(v) for k, v in json.loads(path.read_text()).items()}
    except (OSError, ValueError):
        pass
    out = whole_key_ranges(model, fdt, key_basis=key_basis)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({str(k): list(v) for k, v in out.items()}))
        tmp.replace(path)
    except OSError:  # read-only cache: recompute next time
        pass
    return out


def whole_key_ranges(model, fdt, check: GeometryCheck | None = None, steps: int = 8,
                     key_basis: keybasis.KeyBasis | None = None) -> dict:
    """FAP number -> (lower, upper) of the demo avatar's FAP keys, in key units (FAP units of the key's own FAP):
    the part of each FDT range over which the key's field (``key_basis``, default :func:`avatar_key_basis`) ALONE
    keeps the face whole (:class:`GeometryCheck`, head and helpers), found by bisection on each side (``steps``
    halvings, rounded towards 0 to whole FAP units); a left/right pair shares the narrower of its two. The FDT
    ranges come from the standard's sources (e.g. +-900 ENS = 46 mm of eyebrow travel) and are far beyond what one
    key can show while the neighbouring feature points hold still."""
    from facecore.fdt import FAP_TABLE

    check = check or GeometryCheck(model)
    mean = np.asarray(model.mean, dtype=np.float64)
    ids = [int(x) for x in np.asarray(fdt.fap_ids).ravel()]
    key_basis = key_basis if key_basis is not None else avatar_key_basis(model, ids)
    basis = key_basis.key_fields(ids, fdt.basis)
    hb = {h: key_basis.key_fields(ids, v) for h, v in (getattr(fdt, "helper_basis", {}) or {}).items()}
    hrest = {h: np.asarray(v, dtype=np.float64) for h, (v, _) in (getattr(model, "helpers", {}) or {}).items()}
    by_name = {FAP_TABLE[k][0]: k for k in ids}
    out = {}
    for i, k in enumerate(ids):
        field = basis[i]
        hfield = {h: hb[h][i] for h in hrest if h in hb}

        def whole(v):
            helpers = {h: hrest[h] + v * hf for h, hf in hfield.items()}
            head = mean + v * field
            return not check.failures(check.measure(head, helpers, mouth=False)) and \
                not check.failures(check.measure(head, helpers))

        ends = []
        for side, lim in enumerate((float(fdt.ranges[i][0]), float(fdt.ranges[i][1]))):
            if lim == 0 or whole(lim):
                ends.append(lim)
                continue
            lo, hi = 0.0, 1.0
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if whole(mid * lim) else (lo, mid)
            ends.append(float(np.trunc(lo * lim)))
        out[k] = (ends[0], ends[1])
    for k in ids:  # a left/right pair shares the narrower range (the mesh's triangulation is not exactly mirrored)
        other = by_name.get(_mirror_name(FAP_TABLE[k][0]).replace("_r_", "_l_").replace("_rm", "_lm")
                            if "_r" in FAP_TABLE[k][0] else _mirror_name(FAP_TABLE[k][0]))
        if other is not None and other != k and other in out:
            lo, hi = out[k]
            olo, ohi = out[other]
            out[k] = out[other] = (max(lo, olo), min(hi, ohi))
    return out

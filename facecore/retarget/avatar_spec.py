"""The demo avatar as plain arrays (no bpy): what ``blender_addon.avatar`` turns into Blender data.

Built from the head model (``facecore.model.load()``: mean (V,3) mm, triangles, helpers for eyes /
teeth / tongue, ``exp_basis`` with the 52 ARKit units) and the FDT (``facecore.fdt.load()``: ``fap_ids``,
``ranges`` (n,2) FAP units, ``basis`` (n,V,3) mm per FAP unit):

* the head mesh with a ``Basis`` key and one **FAP-named** key per FDT FAP, its shape = mean + basis *
  upper bound (key value 1.0 = the FAP at the upper bound of its range; ``slider_min`` = lower/upper for
  bidirectional FAPs, DEVELOPERS.md), and one **ARKit-named** key per ARKit unit (shape = mean +
  exp_basis, weight 1.0);
* helper meshes (eyes, teeth, tongue), with their own ARKit keys when the model has
  ``helper_exp_basis`` for them;
* a head bone from the MPEG-4 head pivot (FP 7.1) pointing up.

Coordinates are converted from the head frame (mm; +x face's left, +y up, +z forward) to Blender
object space (metres; +X character's left, +Y backwards, +Z up): ``(x, y, z) -> (x, -z, y) / 1000``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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

    @property
    def head(self) -> MeshPart:
        return self.parts[0]


def build_spec(model, fdt, source: str = "") -> AvatarSpec:
    """Arrays of the demo avatar from a head model and an FDT (duck-typed, see the module docstring)."""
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
                      source=source or f"model {getattr(model, 'version', '?')} + FDT", fap_ranges=fap_ranges)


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

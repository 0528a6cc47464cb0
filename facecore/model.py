"""The deformable 3D head model (MakeHuman hm08 head, CC0), compiled by ``fdt/build_model.py``.

Frame and units (everything in this module): the MPEG-4 face frame of ``DEVELOPERS.md``: right-handed,
**+x = the face's own left, +y up, +z forward** (out of the face), **millimetres**. Origin: midway between the two
eyeball centres (hm08 ``joint-l-eye``/``joint-r-eye``). The head-rotation pivot of MPEG-4 (FP 7.1, top of the
spine, hm08 ``joint-head``) is ``HeadModel.pivot`` (about 31 mm below and 108 mm behind the origin).

Shape model::

    S(a_id, a_exp) = mean + sum_k a_id[k] * id_basis[k] + sum_j a_exp[j] * exp_basis[j]        (V,3) mm

* ``id_basis`` (K_id,V,3): orthonormal PCA directions (each has Euclidean norm 1 over all 3V coordinates, i.e.
  "mm per unit coefficient"), sorted by variance. The coefficients are RAW (mm), not sigma-normalised; their
  prior is Gaussian, zero mean, standard deviation ``id_sigma`` (K_id,) mm. A tracker's prior term is
  ``beta * sum_k a_id[k]**2 / id_sigma[k]**2``.
* ``exp_basis`` (K_exp,V,3): mm displacement per unit weight, weight 1 = the full artist target. The first 52
  are the ARKit blendshapes (canonical camelCase names, alphabetical, ``exp_group == "arkit"``), then the 34
  MakeHuman expression units (``"mh:<name>"``, ``exp_group == "mh"``). ``exp_bounds`` (K_exp,2) = [0, 1]
  (all units are unipolar), ``exp_sigma`` (K_exp,) = 0.5 (a weak prior scale in weight units).

Correspondences are affine combinations of 3 vertices of one triangle (``vertices`` (n,3) int, ``bary`` (n,3)),
evaluated on any shape with :func:`barycentric`. They use full-resolution vertex ids; at tracking resolution
they are re-indexed into the tracking subset (every correspondence vertex is kept by the decimation).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facecore.paths import PACKAGE_DATA, read_package_npz

MODEL_FILE = PACKAGE_DATA / "head_model.npz"
RESOLUTIONS = ("full", "tracking")
JAW = tuple(range(17))
INNER = tuple(range(17, 68))


class ModelError(RuntimeError):
    """The packaged model file is missing or inconsistent (rebuild with ``python -m fdt.build_model``)."""


def barycentric(shape: np.ndarray, vertices: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Points sum_k bary[i,k] * shape[vertices[i,k]]: shape (V,3) or (..., V, 3) -> (n,3) or (..., n, 3)."""
    s = np.asarray(shape)
    return np.einsum("...ijk,ij->...ik", s[..., vertices, :], bary)


@dataclass(frozen=True, eq=False)
class HeadModel:
    """The head model at one resolution. All positions in mm, head frame (module docstring)."""

    resolution: str
    version: str
    mean: np.ndarray  # (V,3) float64
    triangles: np.ndarray  # (F,3) int32, counter-clockwise seen from outside
    id_basis: np.ndarray  # (K_id,V,3) float32, orthonormal, mm per unit coefficient
    id_sigma: np.ndarray  # (K_id,) float64, prior std of the raw coefficients (mm)
    exp_basis: np.ndarray  # (K_exp,V,3) float32, mm per unit weight
    exp_names: tuple[str, ...]
    exp_group: tuple[str, ...]  # "arkit" or "mh" per unit
    exp_sigma: np.ndarray  # (K_exp,)
    exp_bounds: np.ndarray  # (K_exp,2)
    mirror: np.ndarray  # (V,) int: vertex i's mirror image through x=0
    lm_vertices: np.ndarray  # (68,3) int: triangle vertex ids of the frontal landmarks
    lm_bary: np.ndarray  # (68,3)
    jaw_chains: tuple[np.ndarray, ...]  # 17 candidate vertex chains (jaw landmarks 0..16), frontal vertex first
    jaw_outward: np.ndarray  # (17,3) unit outward normal of the frontal jaw line (z = 0), head frame
    silhouette_candidates: np.ndarray  # (n,) vertex ids that may form the face's occluding contour
    artificial_contour: np.ndarray  # (m,) vertex ids whose outline is not a face outline (neck cut, scalp, ears)
    fp_names: tuple[str, ...]  # MPEG-4 feature point names "2.1", ...
    fp_vertices: np.ndarray  # (n_fp,3) int
    fp_bary: np.ndarray  # (n_fp,3)
    fp_offset: np.ndarray  # (n_fp,3) mm, constant offset (non-zero only for the pupils 3.5/3.6)
    pupils: np.ndarray  # (2,3) FP 3.5 (left), 3.6 (right) on the mean head (front of the eye helpers)
    eye_centres: np.ndarray  # (2,3) eyeball rotation centres [left, right]
    pivot: np.ndarray  # (3,) FP 7.1, head rotation centre (top of the spine)
    jaw_joint: np.ndarray  # (3,)
    regions: dict  # vertex id sets: "lips" (MPFB2 lip mask), "brows" (brow-ridge target), "ears"
    loops: dict  # boundary loops: "neck", "mouth" (inner lip line), "eye_l", "eye_r" (lid margins)
    tri_uv: np.ndarray | None  # (F,3,2) per-corner UVs of the hm08 layout (full resolution only)
    source_vertex: np.ndarray  # (V,) hm08 base.obj vertex id of each vertex
    full_index: np.ndarray  # (V,) index into the full-resolution arrays (identity for "full")
    helpers: dict = field(default_factory=dict)  # name -> (vertices (n,3) mm, triangles (m,3))
    helper_exp_basis: dict = field(default_factory=dict)  # name -> (K_exp,n,3) mm per unit weight

    # ----------------------------------------------------------------------------------- shape
    @property
    def n_vertices(self) -> int:
        return len(self.mean)

    @property
    def n_id(self) -> int:
        return len(self.id_sigma)

    @property
    def n_exp(self) -> int:
        return len(self.exp_names)

    def exp_index(self, name: str) -> int:
        """Index of an expression unit by name (ARKit camelCase or ``mh:<unit>``)."""
        try:
            return self.exp_names.index(name)
        except ValueError:
            raise KeyError(f"unknown expression unit {name!r}") from None

    def shape(self, a_id=None, a_exp=None) -> np.ndarray:
        """mean + id_basis . a_id + exp_basis . a_exp -> (V,3) mm. Missing trailing coefficients are 0."""
        s = self.mean.copy()
        V = self.n_vertices
        if a_id is not None:
            a = np.asarray(a_id, np.float32)
            s += (a @ self.id_basis[: len(a)].reshape(len(a), -1)).reshape(V, 3)
        if a_exp is not None:
            e = np.asarray(a_exp, np.float32)
            s += (e @ self.exp_basis[: len(e)].reshape(len(e), -1)).reshape(V, 3)
        return s

    def sample_identity(self, rng: np.random.Generator, scale: float = 1.0, n_components: int | None = None):
        """Random raw identity coefficients ~ N(0, (scale*id_sigma)^2)."""
        k = self.n_id if n_components is None else n_components
        return rng.standard_normal(k) * self.id_sigma[:k] * scale

    # --------------------------------------------------------------------------- correspondences
    @property
    def landmarks(self) -> "Landmarks":
        """The 68-point definition as one object (same arrays as ``lm_vertices``/``lm_bary``/``jaw_chains``)."""
        return Landmarks(self.lm_vertices, self.lm_bary, self.jaw_chains, self.lm_vertices[17:], self.lm_bary[17:])

    @property
    def feature_points(self) -> dict:
        """MPEG-4 feature points: name -> (vertex ids (3,), barycentric weights (3,), offset (3,) mm)."""
        return {n: (self.fp_vertices[i], self.fp_bary[i], self.fp_offset[i]) for i, n in enumerate(self.fp_names)}

    @property
    def uv(self) -> np.ndarray | None:
        """(V,2) hm08 texture coordinates per vertex (one of the corners' UVs for vertices on a UV seam; use
        ``tri_uv`` for exact per-corner UVs). Full resolution only (None at tracking resolution)."""
        if self.tri_uv is None:
            return None
        out = np.zeros((self.n_vertices, 2), np.float32)
        out[self.triangles.reshape(-1)] = self.tri_uv.reshape(-1, 2)
        return out

    def landmarks_3d(self, shape: np.ndarray | None = None) -> np.ndarray:
        """The 68 iBUG landmarks (68,3) mm for the FRONTAL default (jaw = first vertex of each chain)."""
        return barycentric(self.mean if shape is None else shape, self.lm_vertices, self.lm_bary)

    def jaw_contour(self, shape: np.ndarray, R: np.ndarray, T: np.ndarray | None = None,
                    f: float | None = None) -> np.ndarray:
        """Pose-dependent jaw-line vertex ids (17,): per chain, the vertex that projects OUTERMOST.

        ``R`` (3,3) head->camera rotation, ``T`` (3,) mm translation (``X_cam = R X + T``, OpenCV camera), ``f``
        focal length in pixels (perspective if both T and f are given, else orthographic). "Outermost" is
        measured along ``jaw_outward[j]`` (the frontal outward normal of the jaw line, head frame) mapped into
        the image; on the side turned away from the camera this is the occluding contour, on the side turned
        towards it the chain's back end (which may then be hidden: check visibility).
        """
        s = np.asarray(shape, float)
        out = np.empty(17, np.int64)
        o_img = (self.jaw_outward @ R.T)[:, :2]
        o_img /= np.maximum(np.linalg.norm(o_img, axis=1, keepdims=True), 1e-12)
        for j, chain in enumerate(self.jaw_chains):
            pc = s[chain] @ R.T
            if T is not None and f is not None:
                pc = pc + T
                uv = f * pc[:, :2] / pc[:, 2:3]
            else:
                uv = pc[:, :2]
            out[j] = chain[int(np.argmax(uv @ o_img[j]))]
        return out

    def fp_index(self, name: str) -> int:
        try:
            return self.fp_names.index(name)
        except ValueError:
            raise KeyError(f"feature point {name!r} is not defined on this model") from None

    def fp_positions(self, shape: np.ndarray | None = None, names=None) -> np.ndarray:
        """MPEG-4 feature points (n,3) mm on ``shape`` (default the mean), in ``fp_names`` order or ``names``.

        Each point is ``sum_k fp_bary[i,k] * shape[fp_vertices[i,k]] + fp_offset[i]``. Skin points have a zero
        offset and lie on a triangle. The pupils 3.5/3.6 are not on the skin: they ride on the midpoint of the
        two eye corners plus the constant offset to the front of the eye helper (gaze frontal), so they follow
        identity changes and head motion but not gaze (eyeball rotation is FAPs 23-26).
        """
        s = self.mean if shape is None else shape
        idx = slice(None) if names is None else [self.fp_index(n) for n in names]
        return barycentric(s, self.fp_vertices[idx], self.fp_bary[idx]) + self.fp_offset[idx]

    def fp(self, name: str, shape: np.ndarray | None = None) -> np.ndarray:
        return self.fp_positions(shape, [name])[0]


@dataclass(frozen=True, eq=False)
class Landmarks:
    """iBUG-68 correspondences: ``vertices``/``bary`` (68,3) frontal default for all 68, ``jaw_chains`` the 17
    pose-dependent candidate chains, ``fixed_tri``/``fixed_bary`` (51,3) the fixed inner points 17..67."""

    vertices: np.ndarray
    bary: np.ndarray
    jaw_chains: tuple
    fixed_tri: np.ndarray
    fixed_bary: np.ndarray


@functools.lru_cache(maxsize=4)
def _read(path: str) -> dict:
    p = Path(path)
    try:
        data = read_package_npz(p, "head model missing; build it with `python -m fdt.build_model`")
    except FileNotFoundError as exc:
        raise ModelError(str(exc)) from None
    if int(np.asarray(data.get("format_version", -1)).reshape(-1)[0]) != 1:
        raise ModelError(f"{p}: unsupported format_version {data.get('format_version')}")
    return data


def load(resolution: str = "full", path: str | Path | None = None) -> HeadModel:
    """Load the packaged head model. ``resolution``: "full" (3,260 skin vertices) or "tracking" (decimated
    subset, see ``fdt/README.md``). The bases are read-only arrays shared between calls; ``mean`` is a
    private float64 copy."""
    if resolution not in RESOLUTIONS:
        raise ValueError(f"resolution must be one of {RESOLUTIONS}, got {resolution!r}")
    d = _read(str(path or MODEL_FILE))
    return _assemble(d, resolution)


@functools.lru_cache(maxsize=8)
def _cached(path: str, resolution: str) -> HeadModel:
    return _assemble(_read(path), resolution)


def _jaw_outward(lm: np.ndarray) -> np.ndarray:
    """Outward 2-D normals (17,3) of the frontal jaw polyline lm (17,3), pointing away from its centroid."""
    p = lm[:, :2]
    t = np.gradient(p, axis=0)
    n = np.stack([t[:, 1], -t[:, 0]], 1)
    c = np.array([0.0, p[:, 1].max()])  # the top of the jaw line, on the midline
    flip = np.sum(n * (p - c), 1) < 0
    n[flip] *= -1
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return np.concatenate([n, np.zeros((17, 1))], 1)


def _assemble(d: dict, resolution: str) -> HeadModel:
    ptr = d["jaw_chain_ptr"]
    chains = [d["jaw_chain_vertices"][ptr[i]:ptr[i + 1]].astype(np.int64) for i in range(len(ptr) - 1)]
    V = len(d["mean"])
    helpers = {str(n): (d[f"helper_{n}_vertices"].astype(np.float64), d[f"helper_{n}_triangles"])
               for n in d["helper_names"]}
    hexp = {str(n): d[f"helper_{n}_exp_basis"] for n in d["helper_names"]}
    k_exp = len(d["exp_names"])
    loops = {k: d[f"loop_{k}"].astype(np.int64) for k in ("neck", "mouth", "eye_l", "eye_r")}
    regions = {"lips": d["lip_vertices"].astype(np.int64), "brows": d["brow_vertices"].astype(np.int64),
               "ears": d["ear_vertices"].astype(np.int64)}
    common = dict(
        version=str(np.asarray(d["version"]).reshape(-1)[0]), exp_names=tuple(str(x) for x in d["exp_names"]),
        exp_group=tuple(str(x) for x in d["exp_group"]), exp_sigma=np.full(k_exp, 0.5),
        exp_bounds=np.tile([0.0, 1.0], (k_exp, 1)), id_sigma=d["id_sigma"].astype(np.float64),
        fp_names=tuple(str(x) for x in d["fp_names"]), pupils=d["pupils"].astype(np.float64),
        eye_centres=d["eye_centres"].astype(np.float64), pivot=d["pivot"].astype(np.float64),
        jaw_joint=d["jaw_joint"].astype(np.float64), helpers=helpers, helper_exp_basis=hexp,
        jaw_outward=_jaw_outward(barycentric(d["mean"].astype(np.float64), d["lm_vertices"][:17],
                                             d["lm_bary"][:17].astype(np.float64))))
    if resolution == "full":
        return HeadModel(
            resolution="full", mean=d["mean"].astype(np.float64), triangles=d["triangles"],
            id_basis=d["id_basis"], exp_basis=d["exp_basis"], mirror=d["mirror"].astype(np.int64),
            lm_vertices=d["lm_vertices"].astype(np.int64), lm_bary=d["lm_bary"].astype(np.float64),
            jaw_chains=tuple(chains), silhouette_candidates=d["silhouette_candidates"].astype(np.int64),
            artificial_contour=d["artificial_contour"].astype(np.int64),
            fp_vertices=d["fp_vertices"].astype(np.int64), fp_bary=d["fp_bary"].astype(np.float64),
            fp_offset=d["fp_offset"].astype(np.float64), regions=regions, loops=loops, tri_uv=d["tri_uv"], source_vertex=d["source_vertex"].astype(np.int64),
            full_index=np.arange(V), **common)
    keep = d["track_vertices"].astype(np.int64)
    remap = -np.ones(V, np.int64)
    remap[keep] = np.arange(len(keep))

    def sub(ids, what):
        r = remap[np.asarray(ids)]
        if (r < 0).any():
            raise ModelError(f"tracking resolution drops {what} vertices; rebuild the model")
        return r

    def sub_set(ids):
        r = remap[np.asarray(ids)]
        return r[r >= 0]

    mir = remap[d["mirror"][keep]]
    if (mir < 0).any():
        raise ModelError("tracking subset is not mirror-closed; rebuild the model")
    tchains = []
    for c in chains:
        r = remap[c]
        r = r[r >= 0]
        if len(r) == 0 or remap[c[0]] < 0:
            raise ModelError("tracking subset lost a jaw chain's frontal vertex; rebuild the model")
        tchains.append(r)
    return HeadModel(
        resolution="tracking", mean=d["mean"][keep].astype(np.float64), triangles=d["track_triangles"],
        id_basis=np.ascontiguousarray(d["id_basis"][:, keep]), exp_basis=np.ascontiguousarray(d["exp_basis"][:, keep]),
        mirror=mir,
        lm_vertices=sub(d["lm_vertices"], "landmark"), lm_bary=d["lm_bary"].astype(np.float64),
        jaw_chains=tuple(tchains), silhouette_candidates=sub_set(d["silhouette_candidates"]),
        artificial_contour=sub_set(d["artificial_contour"]),
        fp_vertices=sub(d["fp_vertices"], "feature point"), fp_bary=d["fp_bary"].astype(np.float64),
        fp_offset=d["fp_offset"].astype(np.float64),
        regions={k: sub_set(v) for k, v in regions.items()}, loops={k: sub_set(v) for k, v in loops.items()}, tri_uv=None,
        source_vertex=d["source_vertex"][keep].astype(np.int64), full_index=keep, **common)

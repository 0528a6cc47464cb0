"""The deformable head model as the tracker sees it, and surface points on it.

Head frame (MPEG-4: +x = the face's own left, +y up, +z forward), millimetres. A shape is
``V = mean + sum_j a_id[j] id_basis[j] + sum_j a_exp[j] exp_basis[j]`` (V, 3). A *surface point* is a triangle
(three vertex indices) with barycentric weights; it moves with the shape. Every 2D-3D correspondence of the
tracker (semantic landmark, silhouette sample, interest point) is such a surface point.

``DeformableModel.from_head_model(m)`` adapts the object returned by ``facecore.model.load()``;
``groundtruth.synthetic_head`` builds one with known bases for tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class DeformableModel:
    mean: np.ndarray  # (V, 3) mm
    triangles: np.ndarray  # (F, 3) int vertex indices, counter-clockwise seen from outside
    id_basis: np.ndarray  # (K_id, V, 3) mm per unit coefficient
    id_sigma: np.ndarray  # (K_id,) prior std of the identity coefficients
    exp_basis: np.ndarray  # (K_exp, V, 3)
    exp_sigma: np.ndarray  # (K_exp,)
    exp_names: list[str]
    lm_tri: np.ndarray  # (68, 3) vertex ids of the fixed landmarks (rows 0..16 unused: jaw is dynamic)
    lm_bary: np.ndarray  # (68, 3)
    jaw_chains: list[np.ndarray]  # 17 vertex-id arrays: candidates of jaw landmark j, inner (front) to outer
    silhouette_vertices: np.ndarray  # (S,) vertex ids allowed as silhouette correspondences
    artificial: np.ndarray  # (V,) bool: vertex on the artificial contour (neck cut, top of head, ...)
    exp_lower: np.ndarray | None = None  # (K_exp,) bounds of the coefficients, or None
    exp_upper: np.ndarray | None = None
    version: str = ""
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.triangles = np.asarray(self.triangles, dtype=np.int64)
        self.id_basis = np.asarray(self.id_basis, dtype=np.float64)
        self.exp_basis = np.asarray(self.exp_basis, dtype=np.float64)
        self.id_sigma = np.asarray(self.id_sigma, dtype=np.float64)
        self.exp_sigma = np.asarray(self.exp_sigma, dtype=np.float64)
        V = len(self.mean)
        if self.mean.shape != (V, 3) or self.triangles.ndim != 2 or self.triangles.shape[1] != 3:
            raise ValueError("deformable model: mean must be (V, 3) and triangles (F, 3)")
        for name in ("id_basis", "exp_basis"):
            b = getattr(self, name)
            if b.ndim != 3 or b.shape[1:] != (V, 3):
                raise ValueError(f"deformable model: {name} has shape {b.shape}, expected (K, {V}, 3)")
        if len(self.id_sigma) != len(self.id_basis) or len(self.exp_sigma) != len(self.exp_basis):
            raise ValueError("deformable model: sigma lengths do not match the bases")
        if self.triangles.min() < 0 or self.triangles.max() >= V:
            raise ValueError("deformable model: triangle indices outside the vertex range")
        self.artificial = np.asarray(self.artificial, dtype=bool)
        self.lm_tri = np.asarray(self.lm_tri, dtype=np.int64)
        self.lm_bary = np.asarray(self.lm_bary, dtype=np.float64)
        self.jaw_chains = [np.asarray(c, dtype=np.int64) for c in self.jaw_chains]
        self.silhouette_vertices = np.asarray(self.silhouette_vertices, dtype=np.int64)

    @property
    def n_vertices(self) -> int:
        return len(self.mean)

    @property
    def k_id(self) -> int:
        return len(self.id_basis)

    @property
    def k_exp(self) -> int:
        return len(self.exp_basis)

    def neutral(self, a_id=None) -> np.ndarray:
        """(V, 3) identity shape ``mean + id_basis . a_id``."""
        if a_id is None:
            return self.mean.copy()
        return self.mean + np.tensordot(np.asarray(a_id, float), self.id_basis, axes=1)

    def shape(self, a_id=None, a_exp=None, neutral=None) -> np.ndarray:
        """(V, 3) shape for identity ``a_id`` (or a precomputed ``neutral``) and expression ``a_exp``."""
        base = self.neutral(a_id) if neutral is None else neutral
        if a_exp is None:
            return base
        return base + np.tensordot(np.asarray(a_exp, float), self.exp_basis, axes=1)

    def vertex_normals(self, V: np.ndarray) -> np.ndarray:
        """(V, 3) unit area-weighted vertex normals of shape ``V``."""
        tri = self.triangles
        fn = np.cross(V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]])
        n = np.zeros_like(V)
        for k in range(3):
            np.add.at(n, tri[:, k], fn)
        return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)

    @classmethod
    def from_head_model(cls, m) -> "DeformableModel":
        """Adapt ``facecore.model.load()``'s object (attribute names of the head-model issue)."""
        def get(*names, default=None):
            for n in names:
                if hasattr(m, n):
                    return getattr(m, n)
            return default

        mean = np.asarray(get("mean"), float)
        V = len(mean)
        tri = np.asarray(get("triangles", "faces"))
        id_basis = np.asarray(get("id_basis"), float)
        exp_basis = np.asarray(get("exp_basis"), float)
        id_sigma = np.asarray(get("id_sigma", default=np.ones(len(id_basis))), float)
        exp_sigma = np.asarray(get("exp_sigma", default=np.ones(len(exp_basis))), float)
        bounds = get("exp_bounds")
        lower = upper = None
        if bounds is not None:
            bounds = np.asarray(bounds, float)
            lower, upper = bounds[:, 0], bounds[:, 1]
        if hasattr(m, "lm_vertices"):  # facecore.model.HeadModel
            lm_tri = np.asarray(m.lm_vertices, np.int64)
            lm_bary = np.asarray(m.lm_bary, float)
            chains = [np.asarray(c, np.int64) for c in m.jaw_chains]
        else:
            lm_tri, lm_bary, chains = _landmarks_of(get("landmarks"), tri)
        sil = get("silhouette_candidates")
        sil = np.arange(V) if sil is None else np.asarray(sil)
        if sil.dtype == bool:
            sil = np.flatnonzero(sil)
        art = get("artificial_contour")
        art_mask = np.zeros(V, bool)
        if art is not None:
            art = np.asarray(art)
            if art.dtype == bool:
                art_mask = art.copy()
            else:
                art_mask[art.astype(np.int64)] = True
        out = cls(mean, tri, id_basis, id_sigma, exp_basis, exp_sigma, list(get("exp_names", default=[])),
                  lm_tri, lm_bary, chains, sil, art_mask, lower, upper, str(get("version", default="")))
        out.extra["head_model"] = m
        return out

    def jaw_points(self, V: np.ndarray, R: np.ndarray, T: np.ndarray, tau: float = 0.03) -> "SurfacePoints":
        """17 pose-dependent jaw landmark points on the face outline, moving continuously with the pose.

        A jaw landmark lies on the outline of the face in the image, so among its candidate vertices
        (``jaw_chains[j]``, frontal vertex first) it is the one projected furthest out from the face centre
        (mean projection of the nose bridge landmarks 27..30) along the landmark's outward direction (centre ->
        frontal candidate). Projections are normalised image coordinates ``(x/z, y/z)`` of ``X_cam = R X + T``.
        The three best candidates are blended with soft-max weights ``exp((score - best) / (tau * r))``
        (``r`` = distance of the frontal candidate from the centre), so the point slides instead of jumping.
        (Scoring by ``|n . d|`` instead picked vertices under the chin whose normals are merely perpendicular
        to the view.)
        """
        Xc = V @ R.T + T
        z = np.maximum(Xc[:, 2], 1e-6)
        p = Xc[:, :2] / z[:, None]
        c = SurfacePoints(self.lm_tri[27:31], self.lm_bary[27:31]).eval(Xc)
        c = (c[:, :2] / np.maximum(c[:, 2:3], 1e-6)).mean(axis=0)
        tri, bary = self._jaw_outline(p, c, tau)
        outline = SurfacePoints(tri, bary)
        # The iBUG/dlib jaw points are evenly spaced along the outline (dlib's mean shape: arc-length fractions
        # j/16); the model's candidate sets are not (some slide towards the chin). Re-place the 17 points at
        # equal arc length along the projected outline polyline, each a blend of its two neighbouring outline
        # points.
        q = outline.eval(Xc)
        q = q[:, :2] / np.maximum(q[:, 2:3], 1e-6)
        seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if cum[-1] <= 1e-12:
            return outline
        target = np.linspace(0.0, cum[-1], 17)
        k = np.clip(np.searchsorted(cum, target, side="right") - 1, 0, 15)
        alpha = np.clip((target - cum[k]) / np.maximum(seg[k], 1e-12), 0.0, 1.0)
        tri6 = np.concatenate([tri[k], tri[k + 1]], axis=1)
        bary6 = np.concatenate([bary[k] * (1 - alpha)[:, None], bary[k + 1] * alpha[:, None]], axis=1)
        return SurfacePoints(tri6, bary6)

    def _jaw_outline(self, p: np.ndarray, c: np.ndarray, tau: float):
        """``jaw_points``' outline blend: (17, 3) vertex ids and weights of the three candidates of each chain
        projected furthest out from ``c`` along the chain's outward direction (``p`` (V, 2) normalised image
        coordinates). All chains at once on a padded (17, L) table; the same result as one chain at a time."""
        tab = self.extra.get("_jaw_table")
        if tab is None or tab[0] is not self.jaw_chains:
            L = max(3, max(len(ch) for ch in self.jaw_chains))
            ids = np.zeros((17, L), np.int64)
            valid = np.zeros((17, L), bool)
            for j, ch in enumerate(self.jaw_chains):
                ids[j, :len(ch)] = ch
                ids[j, len(ch):] = ch[0]
                valid[j, :len(ch)] = True
            lens = np.array([len(ch) for ch in self.jaw_chains])
            tab = (self.jaw_chains, ids, valid, lens)
            self.extra["_jaw_table"] = tab
        _, ids, valid, lens = tab
        P = p[ids]  # (17, L, 2)
        u = P[:, 0] - c  # centre -> frontal candidate
        r = np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1])
        u = u / np.maximum(r, 1e-12)[:, None]
        score = (P[..., 0] - c[0]) * u[:, 0:1] + (P[..., 1] - c[1]) * u[:, 1:2]
        score = np.where(valid, score, -np.inf)
        order = np.argsort(-score, axis=1, kind="stable")[:, :3]
        s3 = np.take_along_axis(score, order, axis=1)
        bary = np.exp((s3 - s3[:, :1]) / np.maximum(tau * r, 1e-12)[:, None])
        bary /= bary.sum(axis=1, keepdims=True)
        tri = np.take_along_axis(ids, order, axis=1)
        for j in np.flatnonzero(lens < 3):  # chains of 1 or 2 candidates, as one chain at a time did them
            n = int(lens[j])
            if n == 1:
                tri[j] = ids[j, 0]
                bary[j] = [1.0, 0.0, 0.0]
            else:
                tri[j] = np.resize(tri[j, :n], 3)
                bary[j, n:] = 0.0
        return tri, bary


def _landmarks_of(lm, triangles):
    """(68,3) tri vertex ids, (68,3) bary, 17 jaw chains from the head model's landmark description."""
    lm_tri = np.zeros((68, 3), np.int64)
    lm_bary = np.zeros((68, 3))
    lm_bary[:, 0] = 1.0
    chains = [np.zeros(1, np.int64) for _ in range(17)]
    if lm is None:
        raise ValueError("head model has no landmark definition")
    fixed_tri = getattr(lm, "fixed_tri", None) if not isinstance(lm, dict) else lm.get("fixed_tri")
    fixed_bary = getattr(lm, "fixed_bary", None) if not isinstance(lm, dict) else lm.get("fixed_bary")
    jaw = getattr(lm, "jaw_chains", None) if not isinstance(lm, dict) else lm.get("jaw_chains")
    if fixed_tri is None or fixed_bary is None:
        raise ValueError("head model landmarks lack fixed_tri/fixed_bary")
    fixed_tri = np.asarray(fixed_tri)
    fixed_bary = np.asarray(fixed_bary, float)
    n = len(fixed_tri)
    rows = np.arange(68 - n, 68)
    # fixed_tri is either triangle indices (n,) or vertex triples (n, 3)
    lm_tri[rows] = triangles[fixed_tri] if fixed_tri.ndim == 1 else fixed_tri
    lm_bary[rows] = fixed_bary
    if jaw is not None:
        chains = [np.asarray(c, np.int64) for c in jaw]
    return lm_tri, lm_bary, chains


@dataclass
class SurfacePoints:
    """N points on the model surface: ``tri`` (N, 3) vertex ids and ``bary`` (N, 3) weights (rows sum to 1).

    Points may blend more than 3 vertices (``tri``/``bary`` (N, C)): the jaw landmarks interpolate between two
    outline points of 3 vertices each.

    ``offset`` (N, 3) mm, head frame, optional: a constant displacement added to every evaluated point (the
    performer's landmark offsets, ``facecore.track.lmoffset``); basis vectors are unaffected."""

    tri: np.ndarray
    bary: np.ndarray
    offset: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.tri)

    def eval(self, V: np.ndarray) -> np.ndarray:
        """(N, 3) positions on shape ``V`` (V, 3)."""
        X = np.einsum("nc,ncd->nd", self.bary, V[self.tri])
        return X if self.offset is None else X + self.offset

    def basis(self, B: np.ndarray) -> np.ndarray:
        """(N, K, 3) basis vectors at the points for a basis ``B`` (K, V, 3)."""
        return np.einsum("nc,kncd->nkd", self.bary, B[:, self.tri])

    def subset(self, idx) -> "SurfacePoints":
        return SurfacePoints(self.tri[idx], self.bary[idx], None if self.offset is None else self.offset[idx])

    def with_offset(self, offset) -> "SurfacePoints":
        """The same points displaced by ``offset`` (N, 3) mm (None: no displacement)."""
        return SurfacePoints(self.tri, self.bary, None if offset is None else np.asarray(offset, float).reshape(-1, 3))

    @staticmethod
    def concat(parts) -> "SurfacePoints":
        parts = [p for p in parts if len(p)]
        if not parts:
            return SurfacePoints(np.zeros((0, 3), np.int64), np.zeros((0, 3)))
        w = max(p.tri.shape[1] for p in parts)
        if any(p.tri.shape[1] != w for p in parts):  # pad narrower blends with zero-weight vertex 0
            parts = [p.padded(w) for p in parts]
        off = None
        if any(p.offset is not None for p in parts):
            off = np.concatenate([np.zeros((len(p), 3)) if p.offset is None else p.offset for p in parts])
        return SurfacePoints(np.concatenate([p.tri for p in parts]), np.concatenate([p.bary for p in parts]), off)

    def padded(self, width: int) -> "SurfacePoints":
        """The same points as blends of ``width`` vertices (extra columns: vertex 0 with weight 0)."""
        n, c = self.tri.shape
        if c >= width:
            return self
        tri = np.zeros((n, width), np.int64)
        bary = np.zeros((n, width))
        tri[:, :c] = self.tri
        bary[:, :c] = self.bary
        return SurfacePoints(tri, bary, self.offset)

    @staticmethod
    def vertices(ids) -> "SurfacePoints":
        ids = np.asarray(ids, dtype=np.int64)
        tri = np.stack([ids, ids, ids], axis=1)
        bary = np.zeros((len(ids), 3))
        bary[:, 0] = 1.0
        return SurfacePoints(tri, bary)

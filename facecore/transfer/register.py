"""Stage 2: register the facecore head (``facecore.model.load()``, mm, MPEG-4 head frame) to a target mesh.

1. :func:`fit_landmarks`: alternate a weighted similarity ``target = s R x + t`` (Umeyama) of the model's 68
   landmarks onto the target's and a linear solve of the identity coefficients (``id_basis`` with its prior
   ``id_sigma``) in the model frame; ``s`` carries both the target's unit (mm/cm/m) and its size.
2. :func:`nonrigid`: the identity-fitted model, then non-rigid ICP (``trimesh.registration.nricp_amberg``) onto
   the target's surface points brought into the model frame by the inverse similarity, with the landmarks as
   soft constraints; a last identity projection is not applied (the ICP shape is the registration).

Everything after the similarity is in the model frame (mm), so the thresholds below are millimetres whatever
the target's unit. Landmark weights: the jaw line and the inner lips are where a detector and the model's
definition disagree most (fdt/README.md, dlib cross-check), so they count less.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import ClosestPoint, umeyama

LANDMARK_WEIGHTS = np.concatenate([np.full(17, 0.2), np.ones(43), np.full(8, 0.3)])  # jaw, 17-59, inner lip
LANDMARK_SIGMA_MM = 2.0  # landmark noise the identity prior is weighed against
UNITS = {"mm": 1.0, "cm": 0.1, "dm": 0.01, "m": 0.001}  # target units per mm
# RMS (mm) of the trusted landmarks after the similarity + identity fit beyond which they are not taken for a face:
# detector noise of a few mm passes, a mirrored (left/right swapped) or reordered set does not
FIT_MAX_MM = 8.0


@dataclass
class Registration:
    """The model registered to a target. Model frame = MPEG-4 head frame, mm."""

    s: float  # similarity: target = s * R @ x_model + t
    R: np.ndarray
    t: np.ndarray
    a_id: np.ndarray  # identity coefficients (raw, mm)
    shape: np.ndarray  # (V,3) registered model vertices, model frame mm
    landmark_residual_mm: np.ndarray  # (68,) |model landmark - target landmark| after registration, mm
    unit: str = "mm"  # the nearest of UNITS to s (the target's length unit)
    weights: np.ndarray | None = None  # (68,) landmark weights of the fit
    notes: list = field(default_factory=list)

    def to_target(self, x: np.ndarray) -> np.ndarray:
        return self.s * np.asarray(x, float) @ self.R.T + self.t

    def to_model(self, y: np.ndarray) -> np.ndarray:
        return (np.asarray(y, float) - self.t) @ self.R / self.s

    @property
    def facing(self) -> tuple:
        """``(forward, up)``: unit vectors in the target frame of the face's forward (model +z, out of the face)
        and up (model +y) directions."""
        return self.R @ np.array([0.0, 0.0, 1.0]), self.R @ np.array([0.0, 1.0, 0.0])


def nearest_unit(s: float) -> str:
    """The length unit whose mm factor is closest to ``s`` on a log scale (heads vary by about +-20 %)."""
    return min(UNITS, key=lambda u: abs(np.log(s / UNITS[u])))


def _landmark_jacobian(model):
    """(68*3, K) landmark positions per identity coefficient, and the mean's landmarks (68,3)."""
    B = np.asarray(model.id_basis, float)  # (K,V,3)
    lv, lb = model.lm_vertices, model.lm_bary
    J = np.einsum("nk,cnkd->cnd", lb, B[:, lv])  # (K,68,3)
    return J.reshape(len(B), -1).T, model.landmarks_3d()


def fit_landmarks(model, target_lm: np.ndarray, weights: np.ndarray | None = None, iters: int = 8,
                  sigma_mm: float = LANDMARK_SIGMA_MM):
    """Similarity + identity fit of the model's 68 landmarks to ``target_lm`` (68,3) (target frame, any unit).
    Returns ``(s, R, t, a_id)``; NaN rows of ``target_lm`` are ignored."""
    y = np.asarray(target_lm, float)
    w = LANDMARK_WEIGHTS.copy() if weights is None else np.asarray(weights, float).copy()
    ok = np.isfinite(y).all(1)
    if ok.sum() < 6:
        raise ValueError(f"only {int(ok.sum())} usable landmarks (need at least 6)")
    w[~ok] = 0.0
    y = np.where(ok[:, None], y, 0.0)
    J, L0 = _landmark_jacobian(model)
    sig = np.asarray(model.id_sigma, float)
    a = np.zeros(len(sig))
    for _ in range(iters):
        L = L0 + (J @ a).reshape(68, 3)
        s, R, t = umeyama(L[ok], y[ok], w[ok])
        ym = (y - t) @ R / s  # target landmarks in the model frame
        W = np.repeat(w, 3) / sigma_mm ** 2
        A = J.T @ (J * W[:, None]) + np.diag(1.0 / sig ** 2)
        a = np.linalg.solve(A, J.T @ (W * (ym - L0).ravel()))
    L = L0 + (J @ a).reshape(68, 3)
    s, R, t = umeyama(L[ok], y[ok], w[ok])
    return s, R, t, a


def trusted_fit_mm(model, target_lm: np.ndarray, weights: np.ndarray, fit=None) -> float:
    """RMS (mm, model frame) of the trusted landmarks (finite, ``weights`` >= 0.5) after the similarity + identity
    fit ``fit`` = ``(s, R, t, a_id)`` of :func:`fit_landmarks` (computed when None); compared with FIT_MAX_MM."""
    y = np.asarray(target_lm, float)
    w = np.asarray(weights, float)
    s, R, t, a = fit_landmarks(model, y, w) if fit is None else fit
    trusted = np.isfinite(y).all(1) & (w >= 0.5)
    shape = np.asarray(model.mean, float) + np.tensordot(a, np.asarray(model.id_basis, float), axes=1)
    return float(np.sqrt(np.mean(np.sum((model.landmarks_3d(shape)[trusted] - (y[trusted] - t) @ R / s) ** 2, 1))))


def nonrigid(source_V: np.ndarray, tris: np.ndarray, target_points: np.ndarray, lm_tri_bary=None,
             lm_target=None, steps=None, distance_mm: float = 12.0) -> np.ndarray:
    """Non-rigid ICP (Amberg et al. 2007, ``trimesh.registration.nricp_amberg``) of the mesh (source_V, tris)
    onto ``target_points`` (n,3), both in the model frame (mm); nearest target points by k-d tree (matches
    beyond ``distance_mm`` are dropped). ``lm_tri_bary`` = (tri (m,), bary (m,3)) landmarks on the source with
    positions ``lm_target`` (m,3). Steps (smoothness, landmark weight, normal weight, iterations) go from stiff
    to loose."""
    import trimesh
    from trimesh.registration import nricp_amberg

    src = trimesh.Trimesh(np.asarray(source_V, float), np.asarray(tris, np.int64), process=False)
    tgt = trimesh.PointCloud(np.asarray(target_points, float))
    if steps is None:
        steps = [[0.05, 5.0, 0.5, 6], [0.02, 2.0, 0.5, 6], [0.01, 1.0, 0.5, 6]]
    kw = {}
    if lm_tri_bary is not None:
        kw = {"source_landmarks": (np.asarray(lm_tri_bary[0], np.int64), np.asarray(lm_tri_bary[1], float)),
              "target_positions": np.asarray(lm_target, float)}
    out = nricp_amberg(src, tgt, steps=steps, distance_threshold=distance_mm, use_faces=False,
                       use_vertex_normals=False, **kw)
    return np.asarray(out, float)


def _landmark_tris(model):
    """The triangles holding the model's 68 landmarks and their barycentric coordinates there."""
    tris = np.asarray(model.triangles, np.int64)
    key = {tuple(sorted(t)): i for i, t in enumerate(tris.tolist())}
    ti, bary = [], []
    for v, b in zip(model.lm_vertices, model.lm_bary):
        i = key.get(tuple(sorted(v.tolist())))
        if i is None:
            ti.append(-1)
            bary.append(b)
            continue
        order = [list(v).index(x) for x in tris[i]]
        ti.append(i)
        bary.append(np.asarray(b)[order])
    return np.array(ti), np.array(bary, float)


DETECTED_STEPS = [[0.05, 5.0, 0.5, 6], [0.02, 1.0, 0.5, 6], [0.01, 0.0, 0.5, 6]]


def register(model, target_V: np.ndarray, target_lm: np.ndarray, weights=None, icp: bool = True,
             region_mm: float = 30.0, detected: bool = False) -> Registration:
    """Register ``model`` to the target mesh vertices ``target_V`` (n,3, target frame and unit) given its 68
    landmarks ``target_lm`` (68,3, same frame). Only target vertices within ``region_mm`` of the landmark-fitted
    model take part in the ICP (a head on a full body). ``detected``: the landmarks come from a detector (biased
    by a few mm on an unpainted mesh), so the ICP lets go of them in its last step (``DETECTED_STEPS``); user
    points hold to the end."""
    from scipy.spatial import cKDTree

    s, R, t, a = fit_landmarks(model, target_lm, weights)
    notes = []
    shape = np.asarray(model.mean, float) + np.tensordot(a, np.asarray(model.id_basis, float), axes=1)
    yl = np.asarray(target_lm, float)
    ok = np.isfinite(yl).all(1)
    w = LANDMARK_WEIGHTS if weights is None else np.asarray(weights, float)
    if (ok & (w >= 0.5)).any():
        fit = trusted_fit_mm(model, yl, w, (s, R, t, a))
        if fit > FIT_MAX_MM:
            raise ValueError(f"the 68 landmarks do not fit a face: {fit:.1f} mm RMS after the similarity + identity "
                             f"fit (at most {FIT_MAX_MM:g}); are they in iBUG 68 order, not mirrored (left/right "
                             "swapped), and on the head?")
    if icp:
        pts = (np.asarray(target_V, float) - t) @ R / s
        d, _ = cKDTree(shape).query(pts, k=1)
        near = pts[d < region_mm]
        if len(near) < 100:
            raise ValueError(f"only {len(near)} target vertices lie near the landmark-fitted head "
                             "(landmarks on the wrong object?)")
        ti, bary = _landmark_tris(model)
        use = ok & (ti >= 0) & (np.asarray(LANDMARK_WEIGHTS if weights is None else weights) >= 0.5)
        shape = nonrigid(shape, model.triangles, near, (ti[use], bary[use]), ((yl[use] - t) @ R / s),
                         steps=DETECTED_STEPS if detected else None)
    Lm = model.landmarks_3d(shape)
    res = np.full(68, np.nan)
    res[ok] = np.linalg.norm(Lm[ok] - (yl[ok] - t) @ R / s, axis=1)
    unit = nearest_unit(s)
    return Registration(s=s, R=R, t=t, a_id=a, shape=shape, landmark_residual_mm=res, unit=unit, notes=notes,
                        weights=w)


def surface_residual_mm(reg: Registration, target_V: np.ndarray, tris, max_mm: float = 10.0) -> np.ndarray:
    """Distances (mm) from the target's vertices near the head (within ``max_mm``) to the registered surface."""
    pts = reg.to_model(target_V)
    _, _, d = ClosestPoint(tris, len(reg.shape)).query(reg.shape, pts)
    return d[d < max_mm]

"""Stage 4: displacement fields of the model (the FDT's FAP fields, the ARKit expression units) carried onto a
target mesh's vertices, in local frames (deformation transfer), not copied from the nearest vertex.

For each target vertex p (brought into the model frame, mm, by the registration's inverse similarity):

* its correspondence = the closest point on the REGISTERED model surface (triangle + barycentric coordinates),
  normal-compatible (``NORMAL_MM``);
* the field there = the barycentric mix of the model's per-vertex field, each vertex's vector first turned by
  the local rotation from the mean head to the registered shape at that vertex
  (:func:`facecore.transfer.geometry.local_rotations`, averaged over about a centimetre: ``ROTATION_SMOOTH``),
  so the motion follows the target's own surface;
* FAP fields are also scaled by the ratio of the FAP's FAPU on the registered shape to the mean's (the FDT is in
  FAP units of the mean head, ``facecore.fdt.Fdt.scaled_basis``); ARKit units are not (1.0 = the full target);
* then mapped to the target frame by the registration's similarity (rotation R, scale s: mm -> target unit);
* weighted by a falloff that is 1 on the head surface and 0 away from it (``FALLOFF_MM``) and near the model's
  neck cut (``NECK_FALLOFF_MM``), so a head that is part of a full-body mesh moves only its face.

With the target's triangles, the sampled field is then re-integrated from gradients (deformation transfer):
every target triangle takes the field's gradient on ONE model triangle (the one nearest its centroid among its
vertices' correspondences) and its edges are asked to change as that gradient says, while every vertex is held
softly (``SCREEN``) to its sampled value: ``min sum_edges |d_j - d_i - J_t (q_j - q_i)|^2 + SCREEN sum_v
|d_v - d0_v|^2``, by ``CG_STEPS`` conjugate-gradient steps from the sampled field. Point sampling alone lets the
vertices of a small triangle at a lip corner or a canthus land on two sides of the model's fold, a fraction of a
millimetre apart, and turn the triangle over; a triangle's own edges then all follow one gradient.

Last, each key is repaired locally (:class:`FoldRepair`) at both ends of its range: a target triangle it turns over
where the source field does not turn the corresponding model triangle over both on the model's own mean head and
on the registered shape is put back on its own side by moving only the vertices around such folds, within the
triangles' rest planes; every other vertex keeps its value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import ClosestPoint, local_rotations, vertex_normals

FALLOFF_MM = (4.0, 12.0)  # distance to the registered surface: full weight below, none beyond
NECK_FALLOFF_MM = (5.0, 30.0)
SMOOTH_STEPS = 4  # Laplacian steps over the target's edges after the transfer (FieldTransfer)
NORMAL_MM = 6.0  # weight of a normal mismatch against distance when matching a target vertex (lips that touch)
SCREEN = 0.05  # per-vertex pull to the sampled field against the unit weight of each edge's gradient condition
CG_STEPS = 8  # conjugate-gradient steps of the gradient-domain solve (FieldTransfer)
CG_BATCH = 16  # keys solved together
# averaging steps of the local rotations over the model's edges: rotations that change from one vertex to the
# next (the registration's small wrinkles) turn a large motion (the lower lip under jawOpen) by different angles
# at neighbouring vertices and shear small target triangles over
ROTATION_SMOOTH = 20
UNFOLD_STEPS = 400  # projection sweeps of a fold repair (FoldRepair)
UNFOLD_MARGIN = 0.1  # of a triangle's rest area: how far on its own side a repaired triangle is held
UNFOLD_RELAX = 1.5  # over-relaxation of the averaged steps (a plain average can stall on a fold between two others)


def _smoothstep(x, lo, hi):
    u = np.clip((np.asarray(x, float) - lo) / (hi - lo), 0.0, 1.0)
    return u * u * (3 - 2 * u)


@dataclass
class Correspondence:
    tri: np.ndarray  # (n,) model triangle of each target vertex
    bary: np.ndarray  # (n,3)
    distance_mm: np.ndarray  # (n,)
    weight: np.ndarray  # (n,) falloff in [0, 1]
    points: np.ndarray | None = None  # (n,3) the target's vertices in the model frame, mm


def correspond(model, reg, target_V: np.ndarray, target_tris: np.ndarray | None = None) -> Correspondence:
    """Closest points of the target's vertices on the registered model surface (normal-compatible when the
    target's triangles are given: ``NORMAL_MM``), and the falloff weights."""
    from scipy.spatial import cKDTree

    tris = np.asarray(model.triangles, np.int64)
    pts = reg.to_model(target_V)
    normals = None if target_tris is None else vertex_normals(pts, target_tris)
    ti, bary, dist = ClosestPoint(tris, len(reg.shape), k=12).query(reg.shape, pts, normals=normals,
                                                                    normal_mm=NORMAL_MM)
    w = 1.0 - _smoothstep(dist, *FALLOFF_MM)
    neck = np.asarray(model.loops.get("neck", []), np.int64) if hasattr(model, "loops") else np.zeros(0, int)
    if len(neck):
        q = np.einsum("nk,nkd->nd", bary, reg.shape[tris[ti]])
        dn, _ = cKDTree(reg.shape[neck]).query(q, k=1)
        w = w * _smoothstep(dn, *NECK_FALLOFF_MM)
    return Correspondence(ti, bary, dist, w, pts)


class FieldTransfer:
    """Carries (K,V,3) model-frame fields (mm) onto the target's vertices (target frame and unit).

    With the target's triangles, the sampled field is re-integrated from the model's gradients (module
    docstring), then smoothed ``smooth`` times over the TARGET's own
    connectivity (uniform Laplacian, step 0.5): a vertex whose closest point landed a little off (the registration
    slides tangentially) would otherwise move unlike its neighbours and fold its triangles;
    the target's openings (mouth, eyes) are not bridged because smoothing follows its edges. With the target's
    points in ``corr`` the keys' folds beyond the source's are then repaired (:class:`FoldRepair`)."""

    def __init__(self, model, reg, corr: Correspondence, target_tris: np.ndarray | None = None, smooth: int = 0):
        self.smooth = int(smooth)
        self.L = None
        if target_tris is not None and self.smooth > 0:
            from .geometry import vertex_neighbours

            A = vertex_neighbours(target_tris, len(corr.weight), 1)
            deg = np.maximum(np.asarray(A.sum(1)).ravel(), 1.0)
            from scipy import sparse

            self.L = (0.5 * sparse.identity(len(deg)) + 0.5 * sparse.diags(1.0 / deg) @ A).tocsr()
        self.tris = np.asarray(model.triangles, np.int64)
        self.mean = np.asarray(model.mean, float)
        self.reg = reg
        self.corr = corr
        self.rot = local_rotations(np.asarray(model.mean, float), reg.shape, self.tris,
                                   smooth=ROTATION_SMOOTH)  # (V,3,3)
        self._vid = self.tris[corr.tri]  # (n,3)
        self.solve = None
        self.fold = None
        if target_tris is not None:
            self._gradient_system(np.asarray(target_tris, np.int64))
            if corr.points is not None:
                self.fold = FoldRepair(corr.points, np.asarray(target_tris, np.int64), self.model_tri,
                                       corr.weight > 0)

    def _gradient_system(self, tt: np.ndarray) -> None:
        """Precompute the gradient-domain solve (module docstring) over the target's moving vertices
        (``self.active``) and the triangles between them: ``G`` (E_t, V_model) sparse maps a model vertex field to
        the wanted change along each target triangle edge, ``B`` (E_t, n) the edges' differences and ``B^T B``."""
        from scipy import sparse

        from .geometry import _closest_on_triangles

        X = self.reg.shape
        self.active = np.flatnonzero(self.corr.weight > 0)  # the vertices that move (not a body under the head)
        n = len(self.active)
        local = np.full(len(self.corr.weight), -1, np.int64)
        local[self.active] = np.arange(n)
        tt_full = tt
        tt = local[tt]
        keep = (tt >= 0).all(1)
        tt = tt[keep]
        q = np.einsum("nk,nkd->nd", self.corr.bary[self.active], X[self._vid[self.active]])  # on the registered surface
        cen = q[tt].mean(1)  # (T,3)
        cand = self.corr.tri[self.active][tt]  # (T,3): the model triangles of the three corners
        best, dbest = cand[:, 0].copy(), np.full(len(tt), np.inf)
        for k in range(3):
            a, b, c = (X[self.tris[cand[:, k], i]] for i in range(3))
            w = _closest_on_triangles(cen, a, b, c)
            d = np.linalg.norm(np.einsum("nk,nkd->nd", w, np.stack([a, b, c], 1)) - cen, axis=1)
            better = d < dbest - 1e-12
            best[better], dbest[better] = cand[better, k], d[better]
        mv = self.tris[best]  # (T,3) model vertices of each target triangle's model triangle
        # every target triangle's model triangle (fold repair); a triangle not among the moving vertices: its
        # first corner's
        self.model_tri = self.corr.tri[np.asarray(tt_full, np.int64)[:, 0]].copy()
        self.model_tri[keep] = best
        E = np.stack([X[mv[:, 1]] - X[mv[:, 0]], X[mv[:, 2]] - X[mv[:, 0]]], axis=2)  # (T,3,2)
        EtE = np.einsum("tdi,tdj->tij", E, E)
        det = EtE[:, 0, 0] * EtE[:, 1, 1] - EtE[:, 0, 1] ** 2
        ok = det > 1e-12 * np.maximum(EtE[:, 0, 0] * EtE[:, 1, 1], 1e-30)
        inv = np.zeros_like(EtE)
        inv[ok, 0, 0], inv[ok, 1, 1] = EtE[ok, 1, 1] / det[ok], EtE[ok, 0, 0] / det[ok]
        inv[ok, 0, 1] = inv[ok, 1, 0] = -EtE[ok, 0, 1] / det[ok]
        P = np.einsum("tij,tdj->tid", inv, E)  # (T,2,3): in-plane coordinates of a vector
        rows_b, cols_b, vals_b, rows_g, cols_g, vals_g = [], [], [], [], [], []
        T = len(tt)
        for e, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
            r = e * T + np.arange(T)
            c = np.einsum("tid,td->ti", P, q[tt[:, j]] - q[tt[:, i]])  # (T,2): field change = c0 dU_ab + c1 dU_ac
            rows_b += [r, r]
            cols_b += [tt[:, j], tt[:, i]]
            vals_b += [np.ones(T), -np.ones(T)]
            rows_g += [r, r, r]
            cols_g += [mv[:, 0], mv[:, 1], mv[:, 2]]
            vals_g += [-(c[:, 0] + c[:, 1]), c[:, 0], c[:, 1]]
        cat = np.concatenate
        self.B = sparse.csr_matrix((cat(vals_b), (cat(rows_b), cat(cols_b))), shape=(3 * T, n))
        self.G = sparse.csr_matrix((cat(vals_g), (cat(rows_g), cat(cols_g))), shape=(3 * T, len(X)))
        self.BtG = (self.B.T @ self.G).tocsr()
        self.lap = (self.B.T @ self.B).tocsr()
        self.solve = self._cg

    def _cg(self, rhs: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``CG_STEPS`` conjugate-gradient steps (one per column) on ``(B^T B + SCREEN I) d = rhs`` from ``x`` (the
        sampled fields, (n, m), updated in place): the folds to undo are a few triangles wide, so the iteration
        need not converge over the whole head."""
        r = rhs - self.lap @ x
        r -= SCREEN * x
        p = r.copy()
        rr = np.einsum("ij,ij->j", r, r)
        for _ in range(CG_STEPS):
            Ap = self.lap @ p
            Ap += SCREEN * p
            alpha = rr / np.maximum(np.einsum("ij,ij->j", p, Ap), 1e-300)
            x += alpha * p
            Ap *= alpha
            r -= Ap
            rr_new = np.einsum("ij,ij->j", r, r)
            p *= rr_new / np.maximum(rr, 1e-300)
            p += r
            rr = rr_new
        return x

    def __call__(self, fields: np.ndarray, scale: np.ndarray | None = None, ends=None,
                 own_scale: np.ndarray | None = None) -> np.ndarray:
        """(K,V,3) mm fields on the model -> (K,n,3) displacements of the target's vertices in its frame/unit;
        ``scale`` (K,) multiplies each field (FAPU ratio); ``ends`` (K sequences of key values, default 1.0
        only): the values at which each key is cleared of folds its source field does not make both on the model's
        own mean head (the field multiplied there by ``own_scale`` (K,; default ``scale``)) and on the registered
        shape (:class:`FoldRepair`;
        ``self.folds_left`` (K,) then holds how many of those each key still has)."""
        F = np.asarray(fields, float)
        scale = np.ones(len(F)) if scale is None else np.asarray(scale, float)
        own_scale = scale if own_scale is None else np.asarray(own_scale, float)
        ends = [(1.0,)] * len(F) if ends is None else [tuple(e) for e in ends]
        allowed = [None] * len(F)
        out = np.empty((len(F), len(self._vid), 3))
        if self.solve is not None:
            n = len(self.active)
            rhs, d = np.empty((n, len(F), 3)), np.empty((n, len(F), 3))
        for k in range(len(F)):  # one field at a time: (n,3,3) temporaries instead of (K,n,3,3)
            Fr = np.einsum("vij,vj->vi", self.rot, F[k])  # turned into the registered shape's local frames
            out[k] = np.einsum("nc,ncd->nd", self.corr.bary, Fr[self._vid])
            if self.fold is not None:  # the source's own folds: on its own mean head and on the registered shape
                allowed[k] = [self.fold.source_folds(self.mean, self.mean + v * own_scale[k] * F[k], self.tris)
                              & self.fold.source_folds(self.reg.shape, self.reg.shape + v * scale[k] * Fr, self.tris)
                              for v in ends[k]]
            if self.solve is not None:
                d[:, k] = out[k, self.active]
                rhs[:, k] = self.BtG @ Fr + SCREEN * d[:, k]
        if self.solve is not None:  # the keys in batches of CG_BATCH (3 columns each)
            rhs, d = rhs.reshape(n, -1), d.reshape(n, -1)
            for c in range(0, d.shape[1], 3 * CG_BATCH):
                d[:, c:c + 3 * CG_BATCH] = self.solve(rhs[:, c:c + 3 * CG_BATCH], d[:, c:c + 3 * CG_BATCH].copy())
            out[:, self.active] = d.reshape(n, len(F), 3).transpose(1, 0, 2)
        for k in range(len(F)):
            for _ in range(self.smooth if self.L is not None else 0):
                out[k] = self.L @ out[k]
        out *= self.corr.weight[None, :, None] * scale[:, None, None]
        self.folds_left = np.zeros(len(F), np.int64)
        if self.fold is not None:
            for k in range(len(F)):
                out[k], self.folds_left[k] = self.fold(out[k], ends[k], allowed[k])
        return self.reg.s * out @ self.reg.R.T


class FoldRepair:
    """Clears a transferred key's folds that its source does not make. ``points`` (n,3) the target's vertices
    (model frame, mm), ``tris`` (T,3) its triangles, ``model_tri`` (T,) each one's model triangle, ``movable`` (n,)
    the vertices that may change.

    A target triangle folds (:func:`facecore.transfer.geometry.flipped_triangles`) at a key value when its normal
    turns over; the fold is the source's own when the model triangle it corresponds to folds under the source
    field both on the model's mean head (what the source does by itself) and on the registered shape (what it
    does on this face; a fold of only one of the two is the other face's). Around every other fold the key is
    projected onto "no triangle turned over beyond the source's": each triangle sharing a vertex with one (and, as
    vertices move, the triangles around them) that is not the source's own fold is held to keep its deformed
    normal's component along its rest normal above ``UNFOLD_MARGIN`` of its rest area, and a violated triangle
    moves its movable vertices by the least change, within its rest plane, that restores it (a Gauss-Newton step
    on that bilinear constraint; the steps on a vertex averaged, Jacobi style, and over-relaxed by
    ``UNFOLD_RELAX``), at every key value of ``ends``, for up to ``UNFOLD_STEPS`` sweeps. A fold at a lip corner
    or a canthus where the key squeezes the surface together becomes a pleat of steep triangles instead of an
    overlap. The source's own folds are left as the source makes them (chasing them moves the surface around them
    by millimetres and crumples the key's other end), and the vertices away from the repaired folds keep their
    displacement exactly."""

    def __init__(self, points: np.ndarray, tris: np.ndarray, model_tri: np.ndarray, movable: np.ndarray):
        self.P = np.asarray(points, float)
        self.tris = np.asarray(tris, np.int64)
        self.model_tri = np.asarray(model_tri, np.int64)
        self.movable = np.asarray(movable, float)
        n, T = len(self.P), len(self.tris)
        t = self.tris
        e1, e2 = self.P[t[:, 1]] - self.P[t[:, 0]], self.P[t[:, 2]] - self.P[t[:, 0]]
        n0 = np.cross(e1, e2)
        self.area2 = np.linalg.norm(n0, axis=1)  # twice the rest area
        self.normal = n0 / np.maximum(self.area2, 1e-300)[:, None]
        # the deformed normal along the rest one, at key value v, is area2 + v * lin + v^2 * quad (see _side)
        self.a1, self.a2 = np.cross(self.normal, e1), np.cross(e2, self.normal)
        order = np.argsort(t.ravel(), kind="stable")  # vertex -> its triangles (CSR-like)
        self.vt_tri = np.repeat(np.arange(T), 3)[order]
        self.vt_start = np.concatenate([[0], np.cumsum(np.bincount(t.ravel(), minlength=n))])

    def source_folds(self, X0: np.ndarray, X1: np.ndarray, model_tris: np.ndarray) -> np.ndarray:
        """(T,) bool: the target triangles whose model triangle folds from ``X0`` to ``X1``."""
        from .geometry import flipped_triangles

        return flipped_triangles(X0, X1, model_tris)[self.model_tri]

    def _around(self, vertices: np.ndarray) -> np.ndarray:
        """The triangles that use any of ``vertices``."""
        s, lens = self.vt_start[vertices], np.diff(self.vt_start)[vertices]
        idx = np.repeat(s - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
        return np.unique(self.vt_tri[idx])

    def __call__(self, D: np.ndarray, ends, allowed) -> tuple:
        """``D`` (n,3) one key's displacement at value 1.0 (model frame, mm) -> ``(the repaired displacement (``D``
        itself when nothing folds beyond the source; otherwise a new array), the triangles still turned over
        beyond the source's at any of ``ends`` when the sweeps ran out)``."""
        bad = self._beyond(D, ends, allowed)
        if not bad.any():
            return D, 0
        D = D.copy()
        work = self._around(np.unique(self.tris[bad]))
        for _ in range(UNFOLD_STEPS):
            if not self._beyond(D, ends, allowed, work).any():
                return D, 0  # nothing turned over beyond the source (the margin is what the steps aim at)
            t = self.tris[work]
            verts, corner = np.unique(t, return_inverse=True)
            corner = corner.reshape(t.shape)
            mv = self.movable[t]
            a, need = self.normal[work], UNFOLD_MARGIN * self.area2[work]
            moved = np.zeros(len(verts), bool)
            for v, ok in zip(ends, allowed):
                X = self.P[t] + v * D[t]  # (W,3,3)
                x0, x1, x2 = X[:, 0], X[:, 1], X[:, 2]
                c = np.einsum("nd,nd->n", a, np.cross(x1 - x0, x2 - x0)) - need
                viol = np.flatnonzero((c < 0) & ~ok[work])  # the source's own folds are left as they are
                if not len(viol):
                    continue
                av, x0, x1, x2, m3, k3 = a[viol], x0[viol], x1[viol], x2[viol], mv[viol], corner[viol]
                g = (np.cross(av, x2 - x1), np.cross(av, x0 - x2), np.cross(av, x1 - x0))  # d c / d x_i, in plane
                den = sum(m3[:, i] * np.einsum("nd,nd->n", g[i], g[i]) for i in range(3))
                lam = np.where(den > 1e-12 * need[viol] ** 2, -c[viol] / np.maximum(den, 1e-300), 0.0)
                dx, cnt = np.zeros((len(verts), 3)), np.zeros(len(verts))
                for i in range(3):
                    w = lam * m3[:, i]
                    for d in range(3):
                        dx[:, d] += np.bincount(k3[:, i], w * g[i][:, d], minlength=len(verts))
                    cnt += np.bincount(k3[:, i], m3[:, i], minlength=len(verts))
                D[verts] += UNFOLD_RELAX * dx / (v * np.maximum(cnt, 1.0))[:, None]
                moved |= cnt > 0
            work = np.union1d(work, self._around(verts[moved]))
        return D, int(self._beyond(D, ends, allowed).sum())

    def _beyond(self, D: np.ndarray, ends, allowed, tri_idx=None) -> np.ndarray:
        """(T',) bool: the triangles ``tri_idx`` (default all) that ``D`` turns over at any key value of ``ends``
        where the source does not (``allowed``: per value, (T,) the source's own folds)."""
        sel = slice(None) if tri_idx is None else tri_idx
        live = self.area2[sel] > 0
        out = np.zeros(len(live), bool)
        for c, ok in zip(self._side(D, ends, tri_idx), allowed):
            out |= (c <= 0) & live & ~ok[sel]
        return out

    def _side(self, D: np.ndarray, ends, tri_idx=None) -> np.ndarray:
        """(len(ends), T') deformed normal of the triangles ``tri_idx`` (default all) at each key value of ``ends``
        along their rest normal (<= 0: turned over or collapsed, as
        :func:`facecore.transfer.geometry.flipped_triangles` counts): with the edges' changes ``dD1``, ``dD2``,
        ``n.(e1 + v dD1) x (e2 + v dD2) = area2 + v (dD2.(n x e1) + dD1.(e2 x n)) + v^2 n.(dD1 x dD2)``."""
        sel = slice(None) if tri_idx is None else tri_idx
        t = self.tris[sel]
        d0 = D[t[:, 0]]
        d1, d2 = D[t[:, 1]] - d0, D[t[:, 2]] - d0
        lin = np.einsum("nd,nd->n", d2, self.a1[sel]) + np.einsum("nd,nd->n", d1, self.a2[sel])
        quad = np.einsum("nd,nd->n", self.normal[sel], np.cross(d1, d2))
        a = self.area2[sel]
        return np.stack([a + v * lin + v * v * quad for v in ends])

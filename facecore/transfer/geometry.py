"""Mesh geometry shared by the transfer stages (NumPy/SciPy only): similarity fits, closest points on a
triangle mesh, vertex neighbourhoods and per-vertex rotations between two shapes of one mesh.

Units are whatever the caller's points are in; nothing here assumes a frame."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def umeyama(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None):
    """Weighted similarity ``dst ~ s * R @ src + t`` (Umeyama 1991): returns ``(s, R (3,3), t (3,))``."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    w = np.ones(len(src)) if w is None else np.asarray(w, float)
    w = w / w.sum()
    ms, md = w @ src, w @ dst
    a, b = src - ms, dst - md
    cov = (b * w[:, None]).T @ a
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    var = float(w @ (a ** 2).sum(1))
    s = float(np.trace(np.diag(S) @ D) / var)
    return s, R, md - s * R @ ms


def barycentric_points(V: np.ndarray, tris: np.ndarray, tri_idx: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Points (n,3) at barycentric ``bary`` (n,3) of triangles ``tri_idx`` (n,) of the mesh (V, tris)."""
    return np.einsum("nk,nkd->nd", bary, V[tris[tri_idx]])


def _closest_on_triangles(p, a, b, c):
    """Closest points of points p (n,3) on triangles (a, b, c) (n,3 each): barycentric (n,3) (Ericson, RTCD 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    out = np.zeros((n, 3))
    done = np.zeros(n, bool)

    def put(mask, u, v, w):
        m = mask & ~done
        out[m, 0], out[m, 1], out[m, 2] = u[m] if np.ndim(u) else u, v[m] if np.ndim(v) else v, \
            w[m] if np.ndim(w) else w
        done[m] = True

    one, zero = np.ones(n), np.zeros(n)
    put((d1 <= 0) & (d2 <= 0), one, zero, zero)
    put((d3 >= 0) & (d4 <= d3), zero, one, zero)
    put((d6 >= 0) & (d5 <= d6), zero, zero, one)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t, t, zero)
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t, zero, t)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), zero, 1 - t, t)
        den = va + vb + vc
        v, w = vb / den, vc / den
        put(np.ones(n, bool), 1 - v - w, v, w)
    return np.nan_to_num(out, nan=1.0 / 3.0)


class ClosestPoint:
    """Closest points on a fixed-topology triangle mesh (candidates: the triangles around the ``k`` nearest
    vertices, which holds for points near the surface relative to the edge length)."""

    def __init__(self, tris: np.ndarray, n_vertices: int, k: int = 8):
        self.tris = np.asarray(tris, np.int64)
        self.k = int(min(k, n_vertices))
        rows = np.repeat(np.arange(len(self.tris)), 3)
        order = np.argsort(self.tris.ravel(), kind="stable")
        vt = self.tris.ravel()[order]
        counts = np.bincount(vt, minlength=n_vertices)
        width = int(counts.max())
        self.vtri = np.full((n_vertices, width), -1, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        col = np.arange(len(vt)) - starts[vt]
        self.vtri[vt, col] = rows[order]

    def query(self, V: np.ndarray, points: np.ndarray, chunk: int = 4096, normals: np.ndarray | None = None,
              normal_mm: float = 0.0):
        """``(tri_idx (n,), bary (n,3), distance (n,))`` of ``points`` on the mesh with vertices ``V``.

        With ``normals`` (n,3) unit normals of the points and ``normal_mm`` > 0 the chosen triangle minimises
        ``distance**2 + (normal_mm * (1 - cos))**2`` (cos between the point's and the triangle's normal), so a
        point of one lip is not matched onto the other lip that touches it."""
        V = np.asarray(V, float)
        points = np.asarray(points, float)
        tree = cKDTree(V)
        if normals is not None:
            fn = np.cross(V[self.tris[:, 1]] - V[self.tris[:, 0]], V[self.tris[:, 2]] - V[self.tris[:, 0]])
            fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
        n = len(points)
        ti = np.zeros(n, np.int64)
        ba = np.zeros((n, 3))
        di = np.zeros(n)
        for s in range(0, n, chunk):
            p = points[s:s + chunk]
            _, nn = tree.query(p, k=self.k)
            nn = nn.reshape(len(p), -1)
            cand = self.vtri[nn].reshape(len(p), -1)  # (m, k*width)
            m, c = cand.shape
            valid = cand >= 0
            cc = np.where(valid, cand, 0)
            tv = V[self.tris[cc.ravel()]]  # (m*c, 3, 3)
            pp = np.repeat(p, c, axis=0)
            b = _closest_on_triangles(pp, tv[:, 0], tv[:, 1], tv[:, 2])
            q = np.einsum("nk,nkd->nd", b, tv)
            d = np.linalg.norm(q - pp, axis=1).reshape(m, c)
            d[~valid] = np.inf
            cost = d ** 2
            if normals is not None:
                cos = np.einsum("mcd,md->mc", fn[cc], normals[s:s + chunk])
                cost = cost + (normal_mm * (1.0 - cos)) ** 2
            j = np.argmin(cost, axis=1)
            r = np.arange(m)
            ti[s:s + m] = cc[r, j]
            ba[s:s + m] = b.reshape(m, c, 3)[r, j]
            di[s:s + m] = d[r, j]
        return ti, ba, di


def vertex_neighbours(tris: np.ndarray, n_vertices: int, rings: int = 2):
    """Sparse (V,V) 0/1 adjacency of vertices within ``rings`` edges (diagonal excluded)."""
    from scipy import sparse

    t = np.asarray(tris, np.int64)
    i = np.concatenate([t[:, 0], t[:, 1], t[:, 2], t[:, 1], t[:, 2], t[:, 0]])
    j = np.concatenate([t[:, 1], t[:, 2], t[:, 0], t[:, 0], t[:, 1], t[:, 2]])
    A = sparse.csr_matrix((np.ones(len(i)), (i, j)), shape=(n_vertices, n_vertices))
    A.data[:] = 1.0
    M = A.copy()
    for _ in range(rings - 1):
        M = M + M @ A
        M.data[:] = 1.0
    M.setdiag(0)
    M.eliminate_zeros()
    return M.tocsr()


def vertex_normals(V: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V,3)."""
    t = np.asarray(tris, np.int64)
    fn = np.cross(V[t[:, 1]] - V[t[:, 0]], V[t[:, 2]] - V[t[:, 0]])
    n = np.zeros_like(V, dtype=float)
    for k in range(3):
        np.add.at(n, t[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def local_rotations(V0: np.ndarray, V1: np.ndarray, tris: np.ndarray, rings: int = 2,
                    normal_weight: float = 1.0, smooth: int = 0) -> np.ndarray:
    """(V,3,3) per-vertex rotations taking the neighbourhood of each vertex on shape ``V0`` to the same
    neighbourhood on ``V1`` (Kabsch on the edge vectors to the ``rings``-ring neighbours, normalised to unit
    length so every edge counts alike, plus the vertex normal with ``normal_weight``). ``smooth``: the per-vertex
    covariances are first averaged that many times over the mesh's edges (step 0.5), so the rotation follows
    the shape at the scale of a feature rather than of a triangle."""
    V0 = np.asarray(V0, float)
    V1 = np.asarray(V1, float)
    N = vertex_neighbours(tris, len(V0), rings).tocoo()
    e0 = V0[N.col] - V0[N.row]
    e1 = V1[N.col] - V1[N.row]
    l0 = np.maximum(np.linalg.norm(e0, axis=1, keepdims=True), 1e-12)
    l1 = np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-12)
    outer = np.einsum("ni,nj->nij", e1 / l1, e0 / l0)
    H = np.zeros((len(V0), 3, 3))
    np.add.at(H, N.row, outer)
    H += normal_weight * np.einsum("ni,nj->nij", vertex_normals(V1, tris), vertex_normals(V0, tris))
    if smooth > 0:
        A = vertex_neighbours(tris, len(V0), 1)
        deg = np.maximum(np.asarray(A.sum(1)).ravel(), 1.0)
        Hf = H.reshape(len(V0), 9)
        for _ in range(int(smooth)):
            Hf = 0.5 * Hf + 0.5 * (A @ Hf) / deg[:, None]
        H = Hf.reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(H)
    D = np.ones((len(V0), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return np.einsum("nij,nj,njk->nik", U, D, Vt)


def flipped_triangles(rest: np.ndarray, deformed: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Boolean (T,) : triangles whose normal turned by more than 90 degrees (or collapsed) from ``rest``."""
    t = np.asarray(tris, np.int64)
    n0 = np.cross(rest[t[:, 1]] - rest[t[:, 0]], rest[t[:, 2]] - rest[t[:, 0]])
    n1 = np.cross(deformed[t[:, 1]] - deformed[t[:, 0]], deformed[t[:, 2]] - deformed[t[:, 0]])
    ok0 = np.linalg.norm(n0, axis=1) > 0
    return ok0 & ((n0 * n1).sum(1) <= 0)


def boundary_vertices(tris) -> np.ndarray:
    """Vertices on edges used by exactly one triangle (the rims of a mesh's openings)."""
    t = np.asarray(tris, np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return np.unique(u[c == 1])

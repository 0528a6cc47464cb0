"""Small triangle-mesh utilities for the model build (NumPy only): triangulation, edges, boundary loops,
rings. All functions are unit-agnostic."""

from __future__ import annotations

from collections import defaultdict

import numpy as np


def triangulate_quads(quads: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Split each quad (a,b,c,d) along its shorter diagonal; keeps the winding. Returns (2Q,3)."""
    q = np.asarray(quads)
    d_ac = np.linalg.norm(vertices[q[:, 0]] - vertices[q[:, 2]], axis=1)
    d_bd = np.linalg.norm(vertices[q[:, 1]] - vertices[q[:, 3]], axis=1)
    use_ac = d_ac <= d_bd
    t1 = np.where(use_ac[:, None], q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    t2 = np.where(use_ac[:, None], q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    return np.stack([t1, t2], axis=1).reshape(-1, 3)


def edges_of(tris: np.ndarray) -> np.ndarray:
    """Directed edges (3F,2) in triangle order."""
    t = np.asarray(tris)
    return np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])


def unique_edges(tris: np.ndarray) -> np.ndarray:
    e = np.sort(edges_of(tris), axis=1)
    return np.unique(e, axis=0)


def boundary_loops(tris: np.ndarray) -> list[np.ndarray]:
    """Closed boundary loops (each an ordered vertex array), longest first."""
    e = edges_of(tris)
    key = np.sort(e, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    bnd = e[cnt[inv] == 1]
    nxt: dict[int, list[int]] = defaultdict(list)
    for a, b in bnd:
        nxt[int(a)].append(int(b))
    seen: set[int] = set()
    loops = []
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = start
        while True:
            cands = [c for c in nxt[cur] if c not in seen]
            if not cands:
                break
            cur = cands[0]
            seen.add(cur)
            loop.append(cur)
        loops.append(np.array(loop, np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def vertex_neighbours(tris: np.ndarray, n: int) -> list[set[int]]:
    nb: list[set[int]] = [set() for _ in range(n)]
    for a, b in unique_edges(tris):
        nb[a].add(int(b))
        nb[b].add(int(a))
    return nb


def grow(seed: np.ndarray, nb: list[set[int]], rings: int) -> np.ndarray:
    """Vertices within ``rings`` edge hops of ``seed``."""
    cur = set(int(s) for s in seed)
    front = set(cur)
    for _ in range(rings):
        front = {j for i in front for j in nb[i]} - cur
        cur |= front
    return np.array(sorted(cur), np.int64)


def closest_point_on_triangles(p: np.ndarray, v: np.ndarray, tris: np.ndarray) -> tuple[int, np.ndarray, float]:
    """Closest point to ``p`` on the mesh: (triangle index, barycentric (3,), distance).

    Per triangle: project onto its plane and clamp the barycentric coordinates to the triangle (an upper
    bound of the exact point-triangle distance near edges; exact when the projection falls inside). Brute force
    over all triangles: for inspection and benchmarks, not for inner loops."""
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    ab, ac, ap = b - a, c - a, p[None] - a
    d00 = np.einsum("ij,ij->i", ab, ab)
    d01 = np.einsum("ij,ij->i", ab, ac)
    d11 = np.einsum("ij,ij->i", ac, ac)
    d20 = np.einsum("ij,ij->i", ap, ab)
    d21 = np.einsum("ij,ij->i", ap, ac)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-18)
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    bu = 1 - bv - bw
    bary = np.stack([bu, bv, bw], 1)
    bary = np.clip(bary, 0, None)
    bary /= bary.sum(1, keepdims=True)
    q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    d = np.linalg.norm(q - p[None], axis=1)
    i = int(np.argmin(d))
    return i, bary[i], float(d[i])


def cast_frontal(v: np.ndarray, tris: np.ndarray, x: float, y: float) -> tuple[np.ndarray, np.ndarray] | None:
    """First surface hit of the ray from (x, y, +inf) along -z: (triangle vertex ids (3,), barycentric (3,)) of
    the front-most triangle containing (x, y) in the xy projection, or None."""
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    w0 = ((b[:, 1] - c[:, 1]) * (x - c[:, 0]) + (c[:, 0] - b[:, 0]) * (y - c[:, 1])) / den
    w1 = ((c[:, 1] - a[:, 1]) * (x - c[:, 0]) + (a[:, 0] - c[:, 0]) * (y - c[:, 1])) / den
    w2 = 1 - w0 - w1
    inside = ok & (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
    if not inside.any():
        return None
    z = w0 * a[:, 2] + w1 * b[:, 2] + w2 * c[:, 2]
    z = np.where(inside, z, -np.inf)
    i = int(np.argmax(z))
    return tris[i].copy(), np.array([w0[i], w1[i], w2[i]])

"""Half-edge-collapse decimation (Garland-Heckbert quadrics) that keeps a SUBSET of the original vertices.

Because every surviving vertex keeps its original position, any per-vertex quantity of the full mesh (mean,
identity and expression bases, FDT displacements) restricts exactly to the decimated mesh by indexing:
``basis[:, kept]``. Locked vertices are never removed; boundary vertices only slide along their own boundary
loop, so the neck cut, eye and mouth openings stay open.
"""

from __future__ import annotations

import heapq

import numpy as np


def _plane_quadric(p0, n):
    d = -float(n @ p0)
    q = np.append(n, d)
    return np.outer(q, q)


def decimate(v: np.ndarray, tris: np.ndarray, target_vertices: int, locked: np.ndarray | None = None,
             importance: np.ndarray | None = None, length_weight: float = 0.05,
             boundary_weight: float = 50.0, mirror: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Decimate to about ``target_vertices`` vertices.

    v: (N,3) positions (any unit; costs are in unit^2), tris: (F,3) consistently wound triangles,
    locked: (N,) bool, vertices that must survive; importance: (N,) >0 multiplier on the cost of removing a
    vertex (larger = keep longer). ``length_weight`` adds |u-v|^2 to the quadric error so triangles stay
    reasonably uniform. ``mirror`` (N,) vertex mirror table: if given, collapses are done in mirror pairs
    (u->w together with mirror(u)->mirror(w)) so the kept subset and the triangulation stay mirror-symmetric;
    midline vertices only collapse along the midline. Returns (kept vertex ids sorted ascending, triangles re-indexed into that subset).
    """
    n = len(v)
    tris = np.array(tris, np.int64)
    alive_t = np.ones(len(tris), bool)
    alive_v = np.zeros(n, bool)
    alive_v[np.unique(tris)] = True
    locked = np.zeros(n, bool) if locked is None else np.asarray(locked, bool).copy()
    importance = np.ones(n) if importance is None else np.asarray(importance, float)

    vt: list[set[int]] = [set() for _ in range(n)]
    for i, t in enumerate(tris):
        for a in t:
            vt[a].add(i)

    fn = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    area2 = np.linalg.norm(fn, axis=1)
    nrm = fn / np.maximum(area2, 1e-12)[:, None]
    Q = np.zeros((n, 4, 4))
    for i, t in enumerate(tris):
        K = _plane_quadric(v[t[0]], nrm[i]) * area2[i]
        for a in t:
            Q[a] += K
    # boundary edges: constraint planes perpendicular to the face through the edge
    edge_count: dict[tuple[int, int], int] = {}
    for t in tris:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            key = (min(a, b), max(a, b))
            edge_count[key] = edge_count.get(key, 0) + 1
    boundary_edges = {k for k, c in edge_count.items() if c == 1}
    is_bnd = np.zeros(n, bool)
    mean_len2 = np.mean([np.sum((v[a] - v[b]) ** 2) for a, b in edge_count])
    for i, t in enumerate(tris):
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            if (min(a, b), max(a, b)) in boundary_edges:
                is_bnd[a] = is_bnd[b] = True
                e = v[b] - v[a]
                pn = np.cross(e, nrm[i])
                ln = np.linalg.norm(pn)
                if ln > 1e-12:
                    K = _plane_quadric(v[a], pn / ln) * boundary_weight * mean_len2
                    Q[a] += K
                    Q[b] += K
    bnd_nb: list[set[int]] = [set() for _ in range(n)]
    for a, b in boundary_edges:
        bnd_nb[a].add(b)
        bnd_nb[b].add(a)

    def neighbours(u):
        return {w for t in vt[u] for w in tris[t] if w != u}

    mid = np.zeros(n, bool) if mirror is None else (np.asarray(mirror) == np.arange(n))

    def cost(u, w):
        if locked[u] or not alive_v[u] or not alive_v[w]:
            return None
        if mirror is not None:
            if mid[u] != mid[w]:
                return None
            mu = mirror[u]
            if not mid[u] and (locked[mu] or not alive_v[mu] or mu == w or mirror[w] == u):
                return None
        if is_bnd[u] and (not is_bnd[w] or w not in bnd_nb[u]):
            return None
        p = np.append(v[w], 1.0)
        c = float(p @ Q[u] @ p) + length_weight * mean_len2 * float(np.sum((v[u] - v[w]) ** 2))
        return c * importance[u]

    version = np.zeros(n, np.int64)
    heap: list[tuple[float, int, int, int]] = []

    def push_vertex(u):
        version[u] += 1
        best = None
        for w in neighbours(u):
            c = cost(u, w)
            if c is not None and (best is None or c < best[0]):
                best = (c, w)
        if best is not None:
            heapq.heappush(heap, (best[0], int(u), int(best[1]), int(version[u])))

    for u in range(n):
        if alive_v[u]:
            push_vertex(u)

    def can_collapse(u, w):
        if mirror is not None and not mid[u]:
            mu, mw = int(mirror[u]), int(mirror[w])
            zone = {u, w} | neighbours(u) | neighbours(w)
            mzone = {mu, mw} | neighbours(mu) | neighbours(mw)
            if zone & mzone:
                return False
            return can_collapse_one(u, w) and can_collapse_one(mu, mw)
        return can_collapse_one(u, w)

    def can_collapse_one(u, w):
        nu, nw = neighbours(u), neighbours(w)
        common = nu & nw
        shared_t = [t for t in vt[u] if w in tris[t]]
        if is_bnd[u]:
            if len(shared_t) != 1 or len(common) != 1:
                return False
        elif len(shared_t) != 2 or len(common) != 2:
            return False
        for t in vt[u]:
            if w in tris[t]:
                continue
            tt = tris[t].copy()
            old = np.cross(v[tt[1]] - v[tt[0]], v[tt[2]] - v[tt[0]])
            tt[tt == u] = w
            new = np.cross(v[tt[1]] - v[tt[0]], v[tt[2]] - v[tt[0]])
            ln, lo = np.linalg.norm(new), np.linalg.norm(old)
            if ln < 1e-12 or float(new @ old) < 0.3 * ln * lo:
                return False
            # reject slivers: min angle proxy (area vs longest edge^2)
            e = max(np.sum((v[tt[0]] - v[tt[1]]) ** 2), np.sum((v[tt[1]] - v[tt[2]]) ** 2),
                    np.sum((v[tt[2]] - v[tt[0]]) ** 2))
            if ln / e < 0.12:
                return False
        return True

    def collapse(u, w):
        """Remove u by moving its triangles onto w; returns the vertices whose costs change."""
        affected = neighbours(u) | {w}
        for t in list(vt[u]):
            if w in tris[t]:
                alive_t[t] = False
                for a in tris[t]:
                    vt[a].discard(t)
            else:
                tris[t][tris[t] == u] = w
                vt[w].add(t)
        vt[u] = set()
        alive_v[u] = False
        Q[w] += Q[u]
        if is_bnd[u]:
            for x in bnd_nb[u]:
                bnd_nb[x].discard(u)
                if x != w:
                    bnd_nb[x].add(w)
                    bnd_nb[w].add(x)
            bnd_nb[w].discard(w)
        return affected

    n_alive = int(alive_v.sum())
    while n_alive > target_vertices and heap:
        c, u, w, ver = heapq.heappop(heap)
        if ver != version[u] or not alive_v[u] or not alive_v[w]:
            continue
        if cost(u, w) is None or not can_collapse(u, w):
            # try the next best neighbour later: re-push excluding this one by bumping cost
            version[u] += 1
            alts = []
            for x in neighbours(u):
                if x == w:
                    continue
                cx = cost(u, x)
                if cx is not None and can_collapse(u, x):
                    alts.append((cx, x))
            if alts:
                cx, x = min(alts)
                heapq.heappush(heap, (cx, u, int(x), int(version[u])))
            continue
        affected = collapse(u, w)
        n_alive -= 1
        if mirror is not None and not mid[u]:
            affected |= collapse(int(mirror[u]), int(mirror[w]))
            n_alive -= 1
        for x in affected:
            if alive_v[x]:
                push_vertex(x)

    kept = np.nonzero(alive_v)[0]
    remap = -np.ones(n, np.int64)
    remap[kept] = np.arange(len(kept))
    out = remap[tris[alive_t]]
    if (out < 0).any():
        raise RuntimeError("decimation left a triangle on a removed vertex")
    return kept, out

"""Expression transfer onto a user's head (facecore.transfer, issue 13 item 1): speed on a 30k-vertex head.

The head: the held-out identity 201 (``groundtruth.heldout``) subdivided until about 30,000 vertices (another topology),
in cm; landmarks given (the JSON override path; the automatic path adds Blender renders, not timed here).

Figures: the whole ``facecore.transfer.transfer`` (registration + correspondence + all keys; target < 30 s), its
stages (similarity + identity fit with non-rigid ICP; closest points + falloff; local rotations, the gradient-domain
step + the 102 keys), and a nearest-vertex copy of the same fields as the peer (what the local-frame transfer
replaces); the head's triangles turned over at all key ends (1 and slider_min), outside and inside the creases
that the model's own artist-made targets fold (``GeometryCheck.judged``, through the transfer's target -> model
triangle map; issue 13: none outside).
"""

from __future__ import annotations

import time

import numpy as np


def _head(n_target: int = 30000):
    import trimesh

    from facecore import model
    from groundtruth.heldout import heldout_identity

    m = model.load()
    Vh = heldout_identity(201)
    V, F = np.asarray(Vh), np.asarray(m.triangles)
    edge = 4.0
    while True:
        V2, F2 = trimesh.remesh.subdivide_to_size(V, F, max_edge=edge)
        if len(V2) >= n_target:
            return m, Vh, V2, F2
        edge *= 0.85


def run(ctx):
    from scipy.spatial import cKDTree

    from facecore import fdt as ffdt
    from facecore import transfer as T

    m, Vh, V, F = _head()
    f = ffdt.load()
    S = 0.1
    tgt, lm = S * V, S * m.landmarks_3d(Vh)
    T.keys.key_ranges(m, f)  # cached once; not part of a transfer
    rep = 1 if ctx.quick else 3
    whole = ctx.timeit(lambda: T.transfer(tgt, F, lm, model=m, fdt=f), repeat=rep, warmup=0)

    def stages():
        t0 = time.perf_counter()
        reg = T.register.register(m, tgt, lm)
        t1 = time.perf_counter()
        corr = T.deform.correspond(m, reg, tgt, F)
        t2 = time.perf_counter()
        fp = T.fapu.measure(m, f, reg)
        ft = T.deform.FieldTransfer(m, reg, corr, F, T.deform.SMOOTH_STEPS)
        ks = T.keys.build(m, f, ft, fp, T.keys.key_ranges(m, f))
        t3 = time.perf_counter()
        return reg, (t1 - t0, t2 - t1, t3 - t2), ks, ft.model_tri

    reg, (t_reg, t_corr, t_keys), ks, model_tri = stages()
    n_keys = len(ks.names)
    flips = _flips(m, tgt, F, ks, model_tri)
    fields = np.concatenate([np.asarray(f.basis, float), np.asarray(m.exp_basis[:52], float)])

    def nearest_copy():
        _, idx = cKDTree(reg.shape).query(reg.to_model(tgt), k=1)
        return reg.s * fields[:, idx] @ reg.R.T

    peer = ctx.timeit(nearest_copy, repeat=rep)
    note = f"{len(V)} vertices, {len(F)} triangles, cm; {n_keys} keys"
    return [
        dict(figure="transfer onto a 30k-vertex head (register + keys)", value=whole, unit="s",
             peer="nearest-vertex copy of the same fields", peer_value=peer, note=note + "; target < 30 s"),
        dict(figure="  registration (landmark fit + non-rigid ICP)", value=t_reg, unit="s", note=note),
        dict(figure="  correspondence (normal-aware closest points + falloff)", value=t_corr, unit="s", note=note),
        dict(figure="  key transfer (local rotations, gradients, FAPU, smoothing, all keys)", value=t_keys, unit="s",
             note=note),
        dict(figure="flipped triangles over all key ends, outside the creases the model's targets fold",
             value=flips[0], unit="triangles", note=f"{note}; inside those creases: {flips[1]}; target 0"),
    ]


def _flips(m, V, F, ks, model_tri):
    """(outside, inside) the exempt creases: target triangles turned over at every key's ends (1 and slider_min),
    summed over the keys (ears left out, as the transfer tests do)."""
    from facecore.retarget.avatar_spec import GeometryCheck
    from facecore.transfer.geometry import flipped_triangles

    judged = GeometryCheck(m).judged[model_tri]
    out = [0, 0]
    for j, nm in enumerate(ks.names):
        if nm.endswith("_ear"):
            continue
        for val in {1.0, ks.slider_min.get(nm, 1.0)}:
            fl = flipped_triangles(V, V + val * ks.offsets[j], F)
            out[0] += int((fl & judged).sum())
            out[1] += int((fl & ~judged).sum())
    return out

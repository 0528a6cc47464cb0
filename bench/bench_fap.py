"""FAP stage benchmarks: bounded least-squares solve time and accuracy, smoothing jitter/lag.

Figures (synthetic FDT-shaped table with known ground truth, facecore.fap.synthetic; 46 FAPs on
~2 000 vertices, the size of the real problem's unknowns):

* per-frame FAP solve, warm-started along a smooth 300-frame expression trajectory, including the
  per-frame right-hand side ``b = P e`` from 52 expression coefficients (P precomputed per clip);
  peer: ``scipy.optimize.lsq_linear`` (BVLS) on the same frames from the same precomputed matrices.
* the same solve cold-started on independent random frames (the worst case).
* round-trip accuracy: worst per-FAP RMS error in % of the FAP's range (0.15 mm noise).
* smoothing: jitter reduction and step lag of the default filter (facecore.fap.filter).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

from facecore.fap import solver, synthetic


def _problem(seed=0, frames=300):
    fdt = synthetic.make_fdt()
    n = len(fdt.fap_ids)
    C = fdt.basis.reshape(n, -1).T
    lo, hi = fdt.ranges[:, 0], fdt.ranges[:, 1]
    rng = np.random.default_rng(seed)
    # a 52-unit expression basis (mm per unit) spanning FDT bumps plus out-of-span noise
    M = rng.normal(0, 300, size=(52, n)) * (rng.random((52, n)) < 0.1)
    E = (M @ fdt.basis.reshape(n, -1)) + rng.normal(0, 0.05, size=(52, C.shape[0]))
    t = np.arange(frames) / 30.0
    freqs = rng.uniform(0.1, 1.2, size=52)
    phase = rng.uniform(0, 2 * np.pi, size=52)
    e = np.clip(np.sin(2 * np.pi * freqs[None] * t[:, None] + phase[None]), 0, None)  # (F, 52) 0..1
    return fdt, C, lo, hi, E, e


def run(ctx):
    rows = []
    fdt, C, lo, hi, E, e = _problem(frames=120 if ctx.quick else 300)
    s = solver.BoxLSQ(C, lo, hi)
    P = s.project(E.T)  # (n, 52)
    F = len(e)

    def ours():
        s.reset()  # every repetition solves the clip from scratch (cold cache)
        for f in range(F):
            s.solve_rhs(P @ e[f])

    t_ours = ctx.timeit(ours, repeat=3 if ctx.quick else 7) / F
    A, _ = s.augmented()
    # the peer gets the same per-clip precomputation (A and the per-frame target from E e)
    D = e @ E
    targets = np.concatenate([D, np.zeros((F, s.n))], axis=1)
    sub = targets[:: max(1, F // 40)]

    def peer():
        for tg in sub:
            lsq_linear(A, tg, bounds=(lo, hi), method="bvls", tol=1e-12)

    t_peer = ctx.timeit(peer, repeat=3, warmup=0) / len(sub)
    n_active = float(np.mean([np.sum((x == lo) | (x == hi)) for x in
                              [solver.BoxLSQ(C, lo, hi).solve_rhs(P @ e[f]) for f in range(0, F, 10)]]))
    rows.append({"figure": "FAP solve per frame, warm, synthetic stress clip (46 FAPs, all 52 units moving)", "value": t_ours * 1e3,
                 "unit": "ms/frame", "peer": "scipy lsq_linear bvls", "peer_value": t_peer * 1e3,
                 "note": f"target < 0.2 ms; includes b = P e (52 coefficients); mean {n_active:.1f} FAPs at a bound"})

    rng = np.random.default_rng(1)
    bs = [s.rhs(C @ rng.uniform(lo, hi)) for _ in range(100)]

    def cold():
        for b in bs:
            solver.solve_box_qp(s.G, b, lo, hi)

    t_cold = ctx.timeit(cold, repeat=3) / len(bs)
    its = np.mean([solver.solve_box_qp(s.G, b, lo, hi)[1] for b in bs])
    rows.append({"figure": "FAP solve per frame, cold start, random FAPs", "value": t_cold * 1e3,
                 "unit": "ms/frame", "note": f"worst case: independent frames, {its:.1f} active-set steps"})

    err = []
    for _ in range(100 if ctx.quick else 300):
        a = rng.uniform(lo, hi)
        x = s.solve(C @ a + rng.normal(0, 0.15, C.shape[0]))
        err.append((x - a) / (hi - lo))
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    rows.append({"figure": "FAP round trip, worst per-FAP RMS error", "value": float(rms.max() * 100),
                 "unit": "% of range", "note": f"0.15 mm noise; worst: {fdt.names[int(np.argmax(rms))]}; target < 5"})
    rows += _real_rows(ctx)
    rows += _filter_rows(ctx)
    rows += _io_rows(ctx)
    return rows


def _io_rows(ctx):
    """.fap write+read of a 1 500-frame clip (one minute at 25 fps) and the FAP -> ARKit mapping."""
    import tempfile
    from pathlib import Path

    from facecore.fap import fapfile
    from facecore.fap.clip import N_FAPS, FapClip

    rng = np.random.default_rng(0)
    F = 1500
    mask = np.zeros((F, N_FAPS), bool)
    mask[:, 2:] = True
    clip = FapClip("bench", 25.0, np.arange(F), rng.integers(-900, 900, (F, N_FAPS)).astype(float), mask)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "c.fap"
        t_w = ctx.timeit(lambda: fapfile.write_fap(clip, p), repeat=3)
        t_r = ctx.timeit(lambda: fapfile.read_fap(p), repeat=3)
    rows.append({"figure": ".fap write 1500 frames x 66 FAPs", "value": t_w * 1e3, "unit": "ms"})
    rows.append({"figure": ".fap read 1500 frames x 66 FAPs", "value": t_r * 1e3, "unit": "ms",
                 "note": "validating parser with line-numbered errors"})
    return rows
    small = FapClip("b", 25.0, np.arange(300), clip.values[:300] * 0.3, clip.mask[:300])
    t_a = ctx.timeit(lambda: mapper.weights(small.values, small.mask), repeat=3) / 300
    rows.append({"figure": "FAP -> ARKit-52 weights per frame", "value": t_a * 1e3, "unit": "ms/frame",
                 "note": "bounded least squares on the FAP signatures (fdt/arkit_map.json)"})
    return rows


def _real_rows(ctx):
    """The same figures on the packaged head model + FDT (50 FAPs, 3 260 vertices, 86 expression units)."""
    try:
        from facecore import fdt as fdtmod
        from facecore import model as hm

        f, m = fdtmod.load(), hm.load("full")
    except (ImportError, OSError) as exc:
        ctx.log(f"real FDT not available ({exc}); skipping its figures")
        return []
    n = len(f.fap_ids)
    C = np.asarray(f.basis, dtype=np.float64).reshape(n, -1).T
    lo, hi = f.ranges[:, 0], f.ranges[:, 1]
    s = solver.BoxLSQ(C, lo, hi)
    E = np.asarray(m.exp_basis, dtype=np.float64)
    P = s.project(E)
    rng = np.random.default_rng(0)
    F = 120 if ctx.quick else 300
    t = np.arange(F) / 25.0
    K = len(E)
    # a clip-like trajectory: a few units active at a time, each a slow 0..0.6 bump train
    active = rng.random(K) < 0.15
    e = np.clip(0.6 * np.sin(2 * np.pi * rng.uniform(0.1, 0.8, K)[None] * t[:, None]
                             + rng.uniform(0, 2 * np.pi, K)[None]), 0, None) * active[None]

    def ours():
        s.reset()
        for i in range(F):
            s.solve_rhs(P @ e[i])

    t_ours = ctx.timeit(ours, repeat=3 if ctx.quick else 7) / F
    A, _ = s.augmented()
    D = e @ E.reshape(K, -1)
    sub = range(0, F, max(1, F // 20))

    def peer():
        for i in sub:
            lsq_linear(A, np.concatenate([D[i], np.zeros(n)]), bounds=(lo, hi), method="bvls", tol=1e-12)

    t_peer = ctx.timeit(peer, repeat=3, warmup=0) / len(sub)
    err = []
    for _ in range(60 if ctx.quick else 200):
        a = rng.uniform(lo, hi)
        x = s.solve(C @ a + rng.normal(0, 0.15, C.shape[0]))
        err.append((x - a) / (hi - lo))
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    rows = []
    try:
        from facecore.fap import arkit
        from facecore.fap.clip import N_FAPS

        mapper = arkit.ArkitMapper()
        s.reset()
        vals = np.zeros((F, N_FAPS))
        vals[:, [int(k) - 1 for k in f.fap_ids]] = [s.solve_rhs(P @ e[i]) for i in range(F)]
        mask = np.zeros((F, N_FAPS), bool)
        mask[:, [int(k) - 1 for k in f.fap_ids]] = True
        t_a = ctx.timeit(lambda: mapper.weights(vals, mask), repeat=3) / F
        rows.append({"figure": "FAP -> ARKit-52 weights per frame (real FDT trajectory)", "value": t_a * 1e3,
                     "unit": "ms/frame", "note": "bounded least squares on the FAP signatures, warm start"})
    except Exception as exc:  # noqa: BLE001 - table missing in a partial build
        ctx.log(f"ARKit table not available ({exc})")
    return rows + [
        {"figure": "FAP solve per frame, real FDT (50 FAPs, 86 expression units), warm", "value": t_ours * 1e3,
         "unit": "ms/frame", "peer": "scipy lsq_linear bvls", "peer_value": t_peer * 1e3,
         "note": f"target < 0.2 ms; {F}-frame synthetic expression trajectory, cold cache each clip"},
        {"figure": "FAP round trip, real FDT, worst per-FAP RMS error", "value": float(rms.max() * 100),
         "unit": "% of range", "note": f"0.15 mm noise; worst: FAP {int(f.fap_ids[int(np.argmax(rms))])}; target < 5"},
    ]


def _filter_rows(ctx):
    try:
        from facecore.fap import filter as ffilter
    except ImportError:  # filter not written yet
        return []
    return ffilter.benchmark_rows()

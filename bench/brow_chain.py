"""Where a brow raise becomes browInnerUp between the landmarks, the tracker's units, the FAPs and the FAP -> ARKit
map (issue 12 item 3).

A diagnostic, from the cached peers and tracks (``bench/fidelity.py``)::

    .venv/bin/python bench/brow_chain.py [--clips cap12,cap13,carphone]

Frames are split by facecore's own browInnerUp (``facecore fap --arkit`` with the defaults): "burst" = above
``BURST``, "rest" = below ``REST``; frames where the tracker is usable and both peers found the face. For both sets it
prints the median of: dlib's brow points (17-21 the performer's right brow, outer to inner; 22-26 the left one, inner
to outer) as height above the line of the outer eye corners (:func:`brow_heights`: units of dlib's outer-eye-corner
distance of the same frame, so that roll and size drop out; a 2D measure, pitch changes it too); MediaPipe's and
facecore's brow channels; the brow FAPs 31-38 (FAP units, ENS0/1024); the tracker's expression units that change most.
Last, the map's reading (``facecore.fap.arkit.ArkitMapper``) of the burst's brow FAPs alone, with the inner FAPs
31/32 set to 0, and with the middle FAPs 33/34 at the mean of inner and outer: how much of browInnerUp each brow
point's FAP carries. Peers are measured against, never fitted to.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fidelity  # noqa: E402

BURST = 0.5
REST = 0.2
BROW_POINTS = tuple(range(17, 27))
BROW_FAPS = tuple(range(31, 39))  # raise_l/r_i, raise_l/r_m, raise_l/r_o, squeeze_l/r


def brow_heights(p68: np.ndarray) -> np.ndarray:
    """(F, 10) heights of dlib points 17..26 above the line through the outer eye corners p36, p45 (image y down,
    so up is positive), in units of ``|p45 - p36|`` of the same frame. ``p68``: (F, 68, 2) pixels."""
    p = np.asarray(p68, dtype=np.float64)
    o = 0.5 * (p[:, 36] + p[:, 45])
    ex = p[:, 45] - p[:, 36]
    d = np.linalg.norm(ex, axis=1)
    ex = ex / d[:, None]
    up = np.stack([ex[:, 1], -ex[:, 0]], axis=1)  # ex turned by -90 deg: image up for an upright face
    return np.einsum("fki,fi->fk", p[:, list(BROW_POINTS)] - o[:, None], up) / d[:, None]


def chain(name: str) -> str:
    from facecore.fap import arkit

    path = fidelity.clip_path(name)
    pe = fidelity.peers(path)
    tr = fidelity.track_clip(path)
    clip = fidelity.fap_clip(tr)
    fr = np.asarray(tr.frame, dtype=np.int64)
    pos = {int(f): i for i, f in enumerate(clip.frames)}
    sel = np.array([pos.get(int(f), -1) for f in fr])
    ok = (sel >= 0) & tr.usable(fidelity.MIN_CONFIDENCE) & pe["mp_ok"][fr].astype(bool) & pe["dlib_ok"][fr].astype(bool)
    ok[ok] &= np.asarray(clip.confidence)[sel[ok]] > 0
    f = fr[ok]
    W = np.asarray(clip.arkit)[sel[ok]]
    V = np.asarray(clip.values)[sel[ok]]
    E = np.asarray(tr.expression)[ok]
    B = pe["mp_blendshapes"][f].astype(np.float64)
    mpn = [str(n) for n in pe["mp_blend_names"]]
    bi = W[:, list(clip.arkit_names).index("browInnerUp")]
    burst, rest = bi > BURST, bi < REST
    out = [f"{name}: {ok.sum()} frames, burst (facecore browInnerUp > {BURST}) {burst.sum()}, "
           f"rest (< {REST}) {rest.sum()}"]
    if burst.sum() < 3 or rest.sum() < 3:
        return "\n".join(out + ["  too few burst or rest frames"])

    def line(label, x):
        a, b = float(np.median(x[rest])), float(np.median(x[burst]))
        out.append(f"  {label:40s} rest {a:8.3f}  burst {b:8.3f}  change {b - a:+8.3f}")

    H = brow_heights(pe["dlib_landmarks"][f])
    for k, pt in enumerate(BROW_POINTS):
        line(f"dlib p{pt} height (outer-eye-corner dist.)", H[:, k])
    for n in fidelity.BROWS:
        line(f"MediaPipe {n}", B[:, mpn.index(n)])
        line(f"facecore {n}", W[:, list(clip.arkit_names).index(n)])
    from facecore.fap.table import info

    for n in BROW_FAPS:
        line(f"FAP {n} {info(n).name}", V[:, n - 1])
    en = list(tr.expression_names)
    d = np.median(E[burst], axis=0) - np.median(E[rest], axis=0)
    for j in np.argsort(-np.abs(d), kind="stable")[:8]:
        line(f"unit {en[j]}", E[:, j])

    mapper = arkit.ArkitMapper()
    vb = np.zeros(V.shape[1])
    cols = [n - 1 for n in BROW_FAPS]
    vb[cols] = np.median(V[burst][:, cols], axis=0)
    no_inner = vb.copy()
    no_inner[[30, 31]] = 0.0
    flat_mid = vb.copy()
    flat_mid[[32, 33]] = 0.5 * (vb[[30, 31]] + vb[[34, 35]])
    for label, v in (("burst brow FAPs", vb), ("  inner 31/32 = 0", no_inner),
                     ("  middle 33/34 = mean(inner, outer)", flat_mid)):
        w = mapper.weights(v[None])[0]
        out.append(f"  map: {label:36s} " + "  ".join(f"{n} {w[arkit.NAMES.index(n)]:.2f}" for n in fidelity.BROWS))
    return "\n".join(out)


def main(argv=None) -> int:
    return fidelity.chain_main("brow_chain", "where a brow raise becomes browInnerUp (issue 12 item 3)", chain, argv)


if __name__ == "__main__":
    sys.exit(main())

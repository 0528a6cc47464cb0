"""How well can any read-out of the mouth's landmark geometry follow MediaPipe's smile (issue 12 item 3)?

A diagnostic, from the cached peers (``bench/fidelity.py``)::

    .venv/bin/python bench/smile_ceiling.py [--clips cap13,cap12]

Per clip it compares sets of 68 points (those of ``bench/mouth_chain.py``, whose tracker run it shares): dlib's
per-frame detection (the peer), the tracker's landmark cascade, the frame's fit (the fitted expression at the fitted
pose) and the tracked landmarks. Each set's points lose the rigid head pose (:func:`head_offsets`): PnP of the set's
own rigid points (the peers' ``rigid`` list) on the peers' generic 68-point face, then every point's offset from the
generic face's projection taken back into the head's x-y plane (through the projection's Jacobian), in units of the
generic face's outer-eye-corner distance.

The read-out is a ridge regression (:func:`ridge`) from the mouth points' offsets (48-67, 40 numbers) to MediaPipe's
mouthSmileLeft and mouthSmileRight, learned on the OTHER clips of ``TRAIN`` and tested on this one (its strength by
leave-one-block-out on the training frames, :func:`choose_lambda`): a clip smiles in a few episodes (cap12 in one),
so blocks of the same clip cannot train it. The r of the held-out clip is a ceiling for facecore's own reading, which
is not learned from a peer: a set that scores low here has lost the smile before any FAP or ARKit map reads it. The
same for three small cue sets (corners only; corners and the lip mid-points 51, 57, 62, 66; the upper lip's
heights) and, unlearned, the Pearson r of single cues: the mouth width, each corner's lift above the inner lip
middle (62/66) against that side's smile (p54 = the performer's left corner, mouthSmileLeft, on a video that is not
mirrored), and the upper inner lip's height (62). MediaPipe's own 68 points (its mesh vertices of the peers' table
``face68.MP_FOR_DLIB68``) are a fifth set: what the method reaches on the landmarks the smile weights were computed
from. Last, in 2D (:func:`heights`: each set's own outer-eye-corner frame, unit their distance, up positive), how
far the nose base p33, the upper lip p51 above p33, and each mouth corner rise from rest to smile (frames split as in
``bench/mouth_chain.py``) and their r with MediaPipe's smile: a smile's upper-lip raise seen from the nose base,
and whether the corners themselves rise. MediaPipe's weights are the regression's target for this measurement only;
nothing in facecore is fitted to them.
Frames: those where the tracker is usable (confidence >= ``fidelity.MIN_CONFIDENCE``), its cascade saw all 68
points, and both peers found the face.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent / "peers"))

import fidelity  # noqa: E402
import mouth_chain  # noqa: E402
from face68 import mediapipe_68  # noqa: E402

TRAIN = ("cap12", "cap13")
MOUTH = tuple(range(48, 68))
CUES = {"mouth 48-67": MOUTH, "corners 48, 54": (48, 54), "corners + 51, 57, 62, 66": (48, 54, 51, 57, 62, 66)}
UPPER_LIP_Y = (49, 50, 51, 52, 53, 61, 62, 63)
LAMBDAS = (1e-4, 1e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)
N_BLOCKS = 5
SMILES = ("mouthSmileLeft", "mouthSmileRight")


def head_offsets(P: np.ndarray, face: np.ndarray, rigid, K: np.ndarray) -> np.ndarray:
    """(F, 68, 2) head-frame (x, y) offsets of the image points ``P`` (F, 68, 2) px from the 3D face ``face`` (68, 3)
    posed by PnP of the points ``rigid`` (camera matrix ``K``), in units of the face's ``|p45 - p36|``: per point the
    d with ``J d = p - project(R X + t)``, J the projection's derivative along head x and y at the point."""
    obj = np.asarray(face, dtype=np.float64)
    rig = np.asarray(rigid, dtype=np.int64)
    f, c = K[0, 0], K[:2, 2]
    unit = float(np.linalg.norm(obj[45] - obj[36]))
    out = np.empty(P.shape, dtype=np.float64)
    for i, p in enumerate(np.asarray(P, dtype=np.float64)):
        R, t = fidelity.pnp(obj[rig], p[rig], K)
        X = obj @ R.T + t
        z = X[:, 2]
        u = f * X[:, :2] / z[:, None] + c
        # d(u, v)/d(x, y, z)_camera, then along the head's x and y axes (the first two columns of R)
        Jc = np.zeros((68, 2, 3))
        Jc[:, 0, 0] = Jc[:, 1, 1] = f / z
        Jc[:, :, 2] = -f * X[:, :2] / z[:, None] ** 2
        out[i] = np.linalg.solve(Jc @ R[:, :2], (p - u)[..., None])[..., 0] / unit
    return out


def ridge(X: np.ndarray, y: np.ndarray, lam: float):
    """A ridge regression of ``y`` (N,) on the standardised columns of ``X`` (N, D), penalty ``lam * N``: the
    predictor for new rows."""
    mu, sd = X.mean(axis=0), X.std(axis=0) + 1e-12
    Z = (X - mu) / sd
    ym = float(y.mean())
    w = np.linalg.solve(Z.T @ Z + lam * len(Z) * np.eye(Z.shape[1]), Z.T @ (y - ym))
    return lambda Xn: ((Xn - mu) / sd) @ w + ym


def choose_lambda(X: np.ndarray, y: np.ndarray, n_blocks: int = N_BLOCKS) -> float:
    """The ridge penalty of ``LAMBDAS`` whose leave-one-contiguous-block-out prediction of ``y`` has the highest r."""
    blocks = np.array_split(np.arange(len(X)), n_blocks)
    best, best_r = LAMBDAS[0], -np.inf
    for lam in LAMBDAS:
        pred = np.empty(len(X))
        for b in blocks:
            keep = np.ones(len(X), bool)
            keep[b] = False
            pred[b] = ridge(X[keep], y[keep], lam)(X[b])
        r = fidelity.pearson(pred, y)
        if np.isfinite(r) and r > best_r:
            best, best_r = lam, r
    return best


def held_out_r(train: list, test: tuple) -> float:
    """Pearson r on ``test`` = (X, y) of the ridge learned on the stacked ``train`` [(X, y), ...]."""
    X = np.concatenate([t[0] for t in train])
    y = np.concatenate([t[1] for t in train])
    return fidelity.pearson(ridge(X, y, choose_lambda(X, y))(test[0]), test[1])


@functools.lru_cache(maxsize=None)
def clip_sets(name: str):
    """(smile (F, 2) MediaPipe's [left, right], {set name: (F, 68, 2) head-frame offsets}, {set name: (F, 68, 2)
    image points px}) of one clip."""
    path = fidelity.clip_path(name)
    pe = fidelity.peers(path)
    rows, fr = mouth_chain.peer_rows(mouth_chain.run_tracker(path)[0], pe)
    if len(fr) < 10 * N_BLOCKS:
        raise ValueError(f"{name}: only {len(fr)} frames where the tracker and both peers see the face")
    mpn = [str(n) for n in pe["mp_blend_names"]]
    smile = np.stack([pe["mp_blendshapes"][fr, mpn.index(c)] for c in SMILES], axis=1).astype(np.float64)
    K = fidelity.peers_camera(pe)
    pts = {"MediaPipe": mediapipe_68(pe["mp_landmarks"][fr]),
           "dlib (peer)": pe["dlib_landmarks"][fr].astype(np.float64), "cascade": np.array([r[2] for r in rows]),
           "fit": np.array([r[6] for r in rows]), "tracked": np.array([r[3] for r in rows])}
    return smile, {k: head_offsets(P, pe["face68_mm"], pe["rigid"], K) for k, P in pts.items()}, pts


def single_cues(D: np.ndarray, smile: np.ndarray) -> dict:
    """Unlearned r of single cues of head-frame offsets ``D`` (F, 68, 2) with MediaPipe's ``smile`` (F, 2)."""
    mid = 0.5 * (D[:, 62, 1] + D[:, 66, 1])
    s = smile.mean(axis=1)
    return {"width": fidelity.pearson(D[:, 54, 0] - D[:, 48, 0], s),
            "lift p54 / L": fidelity.pearson(D[:, 54, 1] - mid, smile[:, 0]),
            "lift p48 / R": fidelity.pearson(D[:, 48, 1] - mid, smile[:, 1]),
            "lip 62 up": fidelity.pearson(D[:, 62, 1], s)}


def heights(P: np.ndarray) -> np.ndarray:
    """(F, 4) of image points ``P`` (F, 68, 2) in their own outer-eye-corner frame (origin the mid-point of p36 and
    p45, x towards p45, unit their distance, up positive): the nose base p33's height, the upper lip p51's height
    above p33, and the heights of the corners p48 and p54."""
    a, b = P[:, 36], P[:, 45]
    ex = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    up = np.stack([ex[:, 1], -ex[:, 0]], axis=1)  # x rotated a quarter turn towards image up (y grows downwards)
    h = ((P - 0.5 * (a + b)[:, None]) * up[:, None]).sum(-1) / np.linalg.norm(b - a, axis=1)[:, None]
    return np.stack([h[:, 33], h[:, 51] - h[:, 33], h[:, 48], h[:, 54]], axis=1)


def chain(name: str) -> str:
    smile, sets, images = clip_sets(name)
    others = [c for c in TRAIN if c != name]
    if not others:
        raise ValueError(f"{name}: no other clip of {TRAIN} to learn the read-out on")
    train = {c: clip_sets(c) for c in others}
    lines = [f"{name}: {len(smile)} frames, MediaPipe smile std L/R {smile[:, 0].std():.3f}/{smile[:, 1].std():.3f}; "
             f"ridge on head-frame point offsets learned on {'+'.join(others)}, r on {name} (L/R)",
             f"  {'points':12s} " + " ".join(f"{k:>26s}" for k in CUES) + f" {'upper lip heights':>19s} | single "
             f"cues (unlearned r): width, lift p54/L, lift p48/R, lip 62 up"]
    for k, D in sets.items():
        cells = []
        for cue, idx in list(CUES.items()) + [("upper lip", None)]:
            def x(E):
                return E[:, UPPER_LIP_Y, 1] if idx is None else E[:, list(idx)].reshape(len(E), -1)
            rs = [held_out_r([(x(t[1][k]), t[0][:, c]) for t in train.values()], (x(D), smile[:, c]))
                  for c in range(2)]
            cells.append(f"{rs[0]:.2f}/{rs[1]:.2f}")
        sc = single_cues(D, smile)
        lines.append(f"  {k:12s} " + " ".join(f"{c:>26s}" for c in cells[:-1]) + f" {cells[-1]:>19s} | "
                     + ", ".join(f"{v:+.2f}" for v in sc.values()))
    s = smile.mean(axis=1)
    hi, lo = mouth_chain.smile_rest(s)
    lines.append(f"  2D heights in each set's eye frame, smile minus rest ({hi.sum()} / {lo.sum()} frames) and (r with "
                 f"MediaPipe's smile; corners with their side's)")
    lines.append(f"  {'points':12s} {'nose base p33':>16s} {'p51 above p33':>16s} {'corner p48':>16s} {'corner p54':>16s}")
    for k, P in images.items():
        h = heights(P)
        d = h[hi].mean(axis=0) - h[lo].mean(axis=0)
        r = [fidelity.pearson(h[:, 0], s), fidelity.pearson(h[:, 1], s), fidelity.pearson(h[:, 2], smile[:, 1]),
             fidelity.pearson(h[:, 3], smile[:, 0])]
        lines.append(f"  {k:12s} " + " ".join(f"{f'{a:+.3f} ({b:+.2f})':>16s}" for a, b in zip(d, r)))
    return "\n".join(lines)


def main(argv=None) -> int:
    return fidelity.chain_main("smile_ceiling", "how well a learned read-out of each point set follows MediaPipe's "
                               "smile on a clip it was not learned on", chain, argv, clips=("cap13", "cap12"))


if __name__ == "__main__":
    sys.exit(main())

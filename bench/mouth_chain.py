"""Where the mouth-corner motion of a smile is lost between the landmarks and the tracked face (issue 12 item 3).

A diagnostic, from the cached peers (``bench/fidelity.py``)::

    .venv/bin/python bench/mouth_chain.py [--clips cap12,cap13]

Tracks each clip with the defaults (``TrackerConfig(debug=True)``: no track cache) and compares, per frame, six
sets of 68 points: dlib's per-frame detection (the peer), the tracker's own landmark cascade (its semantic
features, ``FrameResult.debug["semantic"]``), the frame's fit (the tracking state: the fitted expression at the
fitted pose, unsmoothed, with the performer's landmark offsets), the fitted expression at the reported pose (the
reported rotation is the rigid pose from the stable landmarks, ``Tracker._rigid_pose``, smoothed: this row against
the previous one is what the reported pose alone does to the mouth), the tracked landmarks
(``FrameResult.landmarks``: the reported, smoothed expression with the lid stage's lids at the reported pose, with
the offsets) and the fitted identity at zero expression projected at the reported pose (what the expression has
to move). Frames are split by MediaPipe's smile (mean of mouthSmileLeft/Right):
"smile" = above its 90th percentile and above ``fidelity.IDLE_MP`` (where a clip smiles in fewer than a tenth of its
frames, the percentile alone takes in faces at rest), "rest" = below its 30th. Per set it prints the mouth width
``|p54 - p48|`` and the corner lift (the corners above the mid-point of the inner lip points 62/66), both in units of
dlib's outer-eye-corner distance ``|p45 - p36|`` of the same frame, at rest, at the smile and the difference, the
Pearson r of the width with MediaPipe's smile, and the inner/outer lip width ratio ``|p64 - p60| / |p54 - p48|``
at rest.
Then each mouth corner on its own (:func:`corners`): how far it moves out (away from the mouth's middle) and up
(change of the mean from rest to smile), in the frame of dlib's outer eye corners of the same frame (origin their
mid-point, x along p36 -> p45, unit their distance), so that head roll and size drop out: p48 is the performer's
right corner, p54 the left one (a video that is not mirrored); the mid-point shift tells a mouth that moves sideways
from one that widens. Last, how much of the smile goes into the head pose (:func:`pose_shift`): the change from rest
to smile of facecore's and dlib+PnP's angles minus MediaPipe's (and facecore's minus dlib+PnP's); a rigid head does
not turn because its mouth smiles, so a change there is expression read as pose (or a peer's own). And the expression units of the fit that
change most from rest to smile (:func:`unit_changes`): a unit that shifts the whole mouth sideways
(``mouthLeft``/``mouthRight``) where the corners should part shows the fit reading a smile as a shift.
Frames: those where the tracker is usable (confidence >= ``fidelity.MIN_CONFIDENCE``), its cascade saw all 68
points, and both peers found the face. Peers are measured against, never fitted to.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fidelity  # noqa: E402


def run_tracker(path: Path):
    """Per frame: (index, confidence, cascade (68, 2) or None, tracked (68, 2), zero-expression model (68, 2),
    reported head quaternion (4,), fitted (68, 2), fitted expression at the reported pose (68, 2), the fitted
    expression coefficients (K_exp,)); image px. Second value: the model's expression unit names."""
    from facecore import video as fvideo
    from facecore.track.deformable import SurfacePoints
    from facecore.track.pose import quat_to_matrix
    from facecore.track.tracker import Tracker, TrackerConfig

    out = []
    with fvideo.open(path) as clip:
        tr = Tracker(*clip.size, config=TrackerConfig(debug=True))
        pts = SurfacePoints(tr.model.lm_tri, tr.model.lm_bary)
        for fr in clip.frames():
            r = tr.process(fr)
            if not np.isfinite(r.quaternion).all():
                continue
            sem = r.debug.get("semantic")
            cascade = np.asarray(sem, float) if sem is not None and len(sem) == 68 else None
            R = quat_to_matrix(r.quaternion)
            zero = tr.camera.project_head(R, r.translation, pts.eval(tr.neutral))
            if tr.R is None:  # no tracking state (the frame was lost after its result): no fit to show
                continue
            # the tracking state is the frame's fit (unsmoothed); the reported landmarks carry the offsets
            V = tr.model.shape(neutral=tr.neutral, a_exp=tr.a_exp)
            off = tr.lm_offset if tr.cfg.landmark_offsets else None
            fitted = tr.camera.project_head(tr.R, tr.T, pts.with_offset(off).eval(V))
            fit_rep = tr.camera.project_head(R, r.translation, pts.with_offset(off).eval(V))
            out.append((r.index, r.confidence, cascade, np.asarray(r.landmarks, float), zero,
                        np.asarray(r.quaternion, float), fitted, fit_rep, np.asarray(tr.a_exp, float).copy()))
    return out, [str(n) for n in tr.model.exp_names]


def measure(P: np.ndarray, iod: np.ndarray) -> tuple:
    """(width, lift, inner/outer) per frame of (F, 68, 2) points; width and lift in units of ``iod`` (F,)."""
    w = np.linalg.norm(P[:, 54] - P[:, 48], axis=1)
    mid_y = 0.5 * (P[:, 62, 1] + P[:, 66, 1])
    lift = mid_y - 0.5 * (P[:, 48, 1] + P[:, 54, 1])  # image y grows downwards: + = corners above the lip middle
    return w / iod, lift / iod, np.linalg.norm(P[:, 64] - P[:, 60], axis=1) / w


def corners(P: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(F, 2, 2) the mouth corners p48 and p54 of (F, 68, 2) image points ``P`` in the eye frame of ``ref`` (F, 68, 2):
    origin the mid-point of ref's p36 and p45, unit their distance, x towards p45, y towards the chin."""
    a, b = ref[:, 36], ref[:, 45]
    ex = b - a
    s = np.linalg.norm(ex, axis=1)
    ex = ex / s[:, None]
    ey = np.stack([-ex[:, 1], ex[:, 0]], axis=1)
    Q = P[:, [48, 54]] - 0.5 * (a + b)[:, None]
    return np.stack([(Q * ex[:, None]).sum(-1), (Q * ey[:, None]).sum(-1)], axis=-1) / s[:, None, None]


def unit_changes(A: np.ndarray, names, smile: np.ndarray, rest: np.ndarray, n: int = 6) -> list:
    """The ``n`` expression units whose mean coefficient changes most from the ``rest`` to the ``smile`` frames
    (boolean masks) of ``A`` (F, K) with unit ``names`` (K,): [(name, change)], largest magnitude first."""
    d = A[smile].mean(axis=0) - A[rest].mean(axis=0)
    order = np.argsort(-np.abs(d), kind="stable")[:n]
    return [(str(names[k]), float(d[k])) for k in order]


def pose_shift(E: np.ndarray, E_ref: np.ndarray, smile: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(3,) how much the angles ``E`` (F, 3) [pitch, yaw, roll] deg differ from ``E_ref`` more at the ``smile``
    frames than at the ``rest`` frames (boolean masks): mean of E - E_ref over smile minus that over rest."""
    d = E - E_ref
    return d[smile].mean(axis=0) - d[rest].mean(axis=0)


def peer_rows(tracked: list, pe: dict) -> tuple[list, np.ndarray]:
    """``(rows, frames (N,))``: the rows of :func:`run_tracker` where the tracker is usable (confidence >=
    ``fidelity.MIN_CONFIDENCE``), its cascade saw all 68 points, and both peers ``pe`` found the face."""
    rows = [r for r in tracked if r[1] >= fidelity.MIN_CONFIDENCE and r[2] is not None]
    fr = np.array([r[0] for r in rows], dtype=np.int64)
    ok = pe["mp_ok"][fr].astype(bool) & pe["dlib_ok"][fr].astype(bool)
    return [r for r, k in zip(rows, ok) if k], fr[ok]


def smile_rest(smile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(smile, rest)`` boolean masks of MediaPipe's smile ``smile`` (N,): above its 90th percentile and above
    ``fidelity.IDLE_MP``, below its 30th (module docstring)."""
    return smile > max(np.percentile(smile, 90), fidelity.IDLE_MP), smile < np.percentile(smile, 30)


def chain(name: str) -> str:
    path = fidelity.clip_path(name)
    pe = fidelity.peers(path)
    tracked, exp_names = run_tracker(path)
    rows, fr = peer_rows(tracked, pe)
    mpn = [str(n) for n in pe["mp_blend_names"]]
    smile = 0.5 * (pe["mp_blendshapes"][fr, mpn.index("mouthSmileLeft")]
                   + pe["mp_blendshapes"][fr, mpn.index("mouthSmileRight")])
    hi, lo = smile_rest(smile)
    dl = pe["dlib_landmarks"][fr].astype(np.float64)
    iod = np.linalg.norm(dl[:, 45] - dl[:, 36], axis=1)
    sets = {"dlib (peer)": dl, "cascade": np.array([r[2] for r in rows]), "fit": np.array([r[6] for r in rows]),
            "fit, rep. pose": np.array([r[7] for r in rows]), "tracked": np.array([r[3] for r in rows]),
            "zero expression": np.array([r[4] for r in rows])}
    lines = [f"{name}: {len(fr)} frames, MediaPipe smile p90 {np.percentile(smile, 90):.2f} ({hi.sum()} smile, "
             f"{lo.sum()} rest frames); widths and lifts in dlib outer-eye distances",
             f"  {'points':16s} {'width rest':>10s} {'smile':>7s} {'change':>7s} {'r smile':>8s} | "
             f"{'lift rest':>9s} {'smile':>7s} {'change':>7s} | inner/outer rest"]
    for k, P in sets.items():
        w, lift, io = measure(P, iod)
        lines.append(f"  {k:16s} {w[lo].mean():10.3f} {w[hi].mean():7.3f} {w[hi].mean() - w[lo].mean():+7.3f} "
                     f"{fidelity.pearson(w, smile):8.2f} | {lift[lo].mean():+9.3f} {lift[hi].mean():+7.3f} "
                     f"{lift[hi].mean() - lift[lo].mean():+7.3f} | {io[lo].mean():.3f}")
    lines.append(f"  {'points':16s} {'p48 (right) out':>15s} {'up':>7s} | {'p54 (left) out':>14s} {'up':>7s} | "
                 f"mid-point shift towards p54")
    for k, P in sets.items():
        c = corners(P, dl)
        d = c[hi].mean(axis=0) - c[lo].mean(axis=0)
        lines.append(f"  {k:16s} {-d[0, 0]:+15.3f} {-d[0, 1]:+7.3f} | {d[1, 0]:+14.3f} {-d[1, 1]:+7.3f} | "
                     f"{0.5 * (d[0, 0] + d[1, 0]):+.3f}")
    # which units the fit moves for the smile: a unit that shifts the whole mouth sideways takes a corner inwards
    ch = unit_changes(np.array([r[8] for r in rows]), exp_names, hi, lo)
    lines.append("  fit's expression at the smile minus at rest: " + ", ".join(f"{k} {v:+.2f}" for k, v in ch))
    # a smile the fit puts into the head pose: each tracker's angles against MediaPipe's, smile minus rest
    e_mp = fidelity.euler(fidelity.orthonormal(pe["mp_matrix"][fr][:, :3, :3]))
    e_dl = fidelity.euler(pe["pnp_H"][fr])
    e_fc = fidelity.euler(fidelity.h_from_quat(np.array([r[5] for r in rows])))
    ok = np.isfinite(e_dl).all(axis=1)
    lines.append(f"  head pose at the smile minus at rest (deg, [pitch + down, yaw, roll]), {ok.sum()} frames with "
                 f"dlib+PnP")
    for k, (a, b) in {"facecore - MediaPipe": (e_fc, e_mp), "dlib+PnP - MediaPipe": (e_dl, e_mp),
                      "facecore - dlib+PnP": (e_fc, e_dl)}.items():
        d = pose_shift(a[ok], b[ok], hi[ok], lo[ok])
        lines.append(f"  {k:22s} {d[0]:+7.2f} {d[1]:+7.2f} {d[2]:+7.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    return fidelity.chain_main("mouth_chain", "mouth width and corner lift: dlib, the cascade, the tracked face",
                               chain, argv, clips=("cap12", "cap13"))


if __name__ == "__main__":
    sys.exit(main())

"""Where the head-pose error after the constant offset comes from (issue 12, head pose: median angle to MediaPipe).

A diagnostic command (not a ``bench/run.py`` module; needs the cached peers and tracks of ``bench/fidelity.py``)::

    .venv/bin/python bench/pose_drift.py [--clips cap12,cap13,carphone] [--segment 100] [--track CLIP=TRACK.npz]

Per clip, on the frames facecore, MediaPipe and dlib + PnP all trust, the residual of each tracker after its own
constant offset to MediaPipe (:func:`residual`: the small rotation ``H_mp^T H Q`` as a rotation vector in degrees,
components about the head's x, y, z = pitch, yaw, roll) and the figures that tell the candidate causes apart:

* **segments**: median residual angle and mean residual per block of ``--segment`` frames, facecore and dlib + PnP
  (a slow departure both share is not facecore's tracking state);
* **shared**: Pearson r of the two trackers' residual pitch and yaw, low-passed (``LOWPASS`` frames box filter) and
  what is left (high-passed);
* **drift of the landmark fit**: per segment the median distance of facecore's reported landmarks (the model's
  points plus the held performer offsets) to dlib's per-frame points on the rigid points (eye corners, nose), in %
  of dlib's outer-eye-corner distance: a growing figure would mean the held identity or offsets stop fitting;
* **yaw**: median residual angle by MediaPipe's |yaw| bin;
* **re-initialisations**: median residual angle within ``REINIT_WINDOW`` frames after a ``reinit`` frame and
  elsewhere;
* **explained share** (:func:`heldout_r2`): two-fold (alternating blocks of ``R2_BLOCK`` frames) held-out R^2 of a
  ridge regression of each residual component on a set of regressors: facecore's expression units, MediaPipe's
  blendshapes, and the viewing direction of the face centre (:func:`view_angles`: atan of the track's T_x/T_z and
  T_y/T_z; the angle between the optical axis and the ray to the face, which a pinhole pose contains and a model
  with another camera would not in the same amount);
* **view scaling** (:func:`rescale_view`): the after-offset median when each tracker's rotation is re-expressed as
  if its camera saw the face along a ray whose angle to the axis is scaled by ``k`` (k = 1: as tracked; k = 0:
  relative to the line of sight). A diagnostic sweep over k, never a correction: k is not known from the clip;
* **MediaPipe against its own points** (:func:`pnp_on_mediapipe_points`): a pinhole PnP of MediaPipe's 2D
  landmarks at the peers' focal length, held against MediaPipe's matrix: a residual it shares with facecore and
  dlib + PnP lies between MediaPipe's matrix and a perspective pose, not in the 68-point landmarks.

Peers are measured against, never fitted to: the regressions only say how much of a residual a cause can
explain. Angles in degrees. Exit status 2 for a bad clip name or missing peers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fidelity  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent / "peers"))
from face68 import mediapipe_68  # noqa: E402

LOWPASS = 25  # frames of the box filter that separates the slow part of a residual
REINIT_WINDOW = 15
YAW_BINS = (0.0, 5.0, 10.0, 15.0, 25.0, 90.0)
VIEW_SCALES = (0.0, 0.5, 0.8, 1.0, 1.3)
#: dlib's rigid points (nose bridge, tip and base, eye corners): the landmark-drift figure's points, and those of the
#: PnP of MediaPipe's own 2D landmarks (the MediaPipe vertices of each point are the peers' table,
#: face68.MP_FOR_DLIB68) on the peers' generic face
RIGID_POINTS = tuple(range(27, 36)) + (36, 39, 42, 45)
RIDGE = 0.1  # ridge weight per frame, on standardised regressors
R2_BLOCK = 50  # frames per block of the two-fold held-out regression
MIN_REGRESSOR_STD = 1e-3  # regressors nearly constant on a training fold are dropped


def rotvec_deg(R: np.ndarray) -> np.ndarray:
    """(F, 3) rotation vectors (axis * angle, degrees) of (F, 3, 3) rotations (exact, any angle below 180)."""
    R = np.asarray(R, dtype=np.float64)
    ang = np.radians(fidelity.geodesic_deg(R))
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.sin(ang)
    scale = np.where(s > 1e-9, ang / (2 * np.maximum(s, 1e-12)), 0.5)
    return np.degrees(v * scale[:, None])


def residual(H_ref: np.ndarray, H: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(F, 3) rotation vector (deg) of ``H_ref^T H Q`` with Q the constant offset (``fidelity.offset``) over ``ok``."""
    Q = fidelity.offset(H_ref[ok], H[ok])
    return rotvec_deg(np.einsum("fji,fjk->fik", H_ref, H @ Q))


def box(x: np.ndarray, n: int) -> np.ndarray:
    """Centred running mean over ``n`` frames (ends: the mean of the frames that exist)."""
    x = np.asarray(x, dtype=np.float64)
    k = np.ones(n)
    return np.convolve(x, k, mode="same") / np.convolve(np.ones(len(x)), k, mode="same")


def view_angles(T: np.ndarray) -> np.ndarray:
    """(F, 2) degrees: atan(T_x / T_z), atan(T_y / T_z) of camera-frame positions (F, 3)."""
    T = np.asarray(T, dtype=np.float64)
    return np.degrees(np.stack([np.arctan2(T[:, 0], T[:, 2]), np.arctan2(T[:, 1], T[:, 2])], axis=1))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3, 3) the smallest rotations that take unit vectors ``a`` (F, 3) onto ``b`` (F, 3)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax = np.cross(a, b)
    s = np.linalg.norm(ax, axis=1)
    c = np.einsum("fi,fi->f", a, b)
    k = ax / np.maximum(s, 1e-12)[:, None]
    K = np.zeros((len(a), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    return np.eye(3) + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)


def rescale_view(H: np.ndarray, T: np.ndarray, k: float) -> np.ndarray:
    """``H`` (F, 3, 3, ``fidelity.h_from_quat``'s frame) as seen along the ray ``(k T_x/T_z, k T_y/T_z, 1)``
    instead of ``T`` (camera frame, F x 3): ``C S C H`` with S the rotation from the one ray to the other."""
    T = np.asarray(T, dtype=np.float64)
    d0 = T / np.linalg.norm(T, axis=1, keepdims=True)
    d1 = np.column_stack([k * T[:, 0] / T[:, 2], k * T[:, 1] / T[:, 2], np.ones(len(T))])
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    C = fidelity.C_FLIP
    return C @ rotation_between(d0, d1) @ C @ H


def heldout_r2(y: np.ndarray, X: np.ndarray, block: int = R2_BLOCK) -> float:
    """Two-fold held-out R^2 of a ridge regression (with intercept; regressors standardised on the training fold,
    those nearly constant there dropped) of ``y`` (N,) on ``X`` (N, K); the folds are alternating blocks of
    ``block`` consecutive rows, so both folds span the clip; the mean of the two. NaN under 4 blocks."""
    y = np.asarray(y, dtype=np.float64)
    X = np.asarray(X, dtype=np.float64).reshape(len(y), -1)
    n = len(y)
    fold = (np.arange(n) // block) % 2
    if n < 4 * block:
        return float("nan")
    out = []
    for k in (0, 1):
        tr, te = fold != k, fold == k
        mu, sd = X[tr].mean(0), X[tr].std(0)
        use = sd > MIN_REGRESSOR_STD
        pred = np.full(int(te.sum()), y[tr].mean())
        if use.any():
            A = (X[tr][:, use] - mu[use]) / sd[use]
            B = (X[te][:, use] - mu[use]) / sd[use]
            w = np.linalg.solve(A.T @ A + RIDGE * len(A) * np.eye(A.shape[1]), A.T @ (y[tr] - y[tr].mean()))
            pred = pred + B @ w
        out.append(1.0 - np.var(y[te] - pred) / max(np.var(y[te]), 1e-12))
    return float(np.mean(out))


def binned_median(x: np.ndarray, key: np.ndarray, edges) -> list:
    """[(lo, hi, n, median of x where lo <= key < hi)] (NaN median for an empty bin)."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (key >= lo) & (key < hi)
        out.append((lo, hi, int(m.sum()), float(np.median(x[m])) if m.any() else float("nan")))
    return out


def pnp_on_mediapipe_points(pe: dict, fr: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame ``ok``: cv2.solvePnP (SQPNP, then ITERATIVE) of MediaPipe's own 2D landmarks at ``RIGID_POINTS`` on
    the peers' generic 3D face (``face68_mm``) with the peers' pinhole (``focal_px``, image centre): ``(H (F, 3, 3)
    in ``pnp_H``'s frame, T (F, 3) mm)``; identity / (0, 0, 1) elsewhere. What a perspective pose of MediaPipe's
    landmarks gives, to hold against MediaPipe's transformation matrix."""
    obj = np.asarray(pe["face68_mm"], dtype=np.float64)[list(RIGID_POINTS)]
    K = fidelity.peers_camera(pe)
    lm = mediapipe_68(pe["mp_landmarks"][fr])[:, list(RIGID_POINTS)]
    Hs = np.tile(np.eye(3), (len(fr), 1, 1))
    Ts = np.tile([0.0, 0.0, 1.0], (len(fr), 1))
    # pnp_H = L @ pnp_R with one constant L (the runner's change of frame), read off a dlib frame
    dl = np.flatnonzero(pe["dlib_ok"][fr].astype(bool) & np.isfinite(pe["pnp_H"][fr]).all(axis=(1, 2)))
    L = pe["pnp_H"][fr][dl[0]] @ np.linalg.inv(pe["pnp_R"][fr][dl[0]]) if len(dl) else fidelity.C_FLIP
    for i in np.flatnonzero(ok):
        R, Ts[i] = fidelity.pnp(obj, lm[i], K)
        Hs[i] = L @ R
    return Hs, Ts


def _fmt3(v) -> str:
    return "/".join(f"{x:+.2f}" for x in v)


def analyse(name: str, segment: int = 100, track_path: str | None = None) -> list[str]:
    """The report lines of one clip (see the module docstring); ``track_path``: a TRACK.npz instead of tracking
    with the current facecore (``fidelity.track_clip``)."""
    from facecore.track.trackfile import STATUS_CODES, Track

    path = fidelity.clip_path(name)
    pe = fidelity.peers(path)
    tr = Track.load(track_path) if track_path else fidelity.track_clip(path)
    fr = np.asarray(tr.frame, dtype=np.int64)
    mp_ok = pe["mp_ok"][fr].astype(bool)
    H_mp = fidelity.orthonormal(np.where(mp_ok[:, None, None], pe["mp_matrix"][fr][:, :3, :3], np.eye(3)))
    dl_ok = pe["dlib_ok"][fr].astype(bool) & np.isfinite(pe["pnp_H"][fr]).all(axis=(1, 2))
    H_dl = np.where(dl_ok[:, None, None], pe["pnp_H"][fr], np.eye(3))
    fc_ok = tr.usable(fidelity.MIN_CONFIDENCE)
    H_fc = fidelity.h_from_quat(np.where(fc_ok[:, None], tr.quaternion, [1.0, 0, 0, 0]))
    ok = fc_ok & mp_ok & dl_ok
    if ok.sum() < 20:
        raise ValueError(f"{name}: fewer than 20 frames where facecore, MediaPipe and dlib all have a pose")
    v_fc, v_dl = residual(H_mp, H_fc, ok), residual(H_mp, H_dl, ok)
    a_fc, a_dl = np.linalg.norm(v_fc, axis=1), np.linalg.norm(v_dl, axis=1)
    e_mp = fidelity.euler(H_mp)
    L = [f"== {name}: {int(ok.sum())} frames; after offset fc {np.median(a_fc[ok]):.3f} dlib+PnP "
         f"{np.median(a_dl[ok]):.3f} deg; residual std p/y/r fc {_fmt3(v_fc[ok].std(0))} dlib {_fmt3(v_dl[ok].std(0))}"]

    # landmark fit against dlib's per-frame points (rigid points), % of dlib's outer-eye-corner distance
    p68 = pe["dlib_landmarks"][fr].astype(np.float64)
    iod = np.linalg.norm(p68[:, 45] - p68[:, 36], axis=1)
    lm_err = 100 * np.median(np.linalg.norm(tr.landmarks[:, list(RIGID_POINTS)].astype(np.float64)
                                            - p68[:, list(RIGID_POINTS)], axis=-1), axis=1) / iod
    L.append(f"  segments of {segment} frames: median angle fc / dlib, mean residual p/y/r fc | dlib, "
             "rigid-landmark distance fc-dlib (% IOD), MediaPipe mean pitch/yaw")
    for a in range(0, int(fr.max()) + 1, segment):
        m = ok & (fr >= a) & (fr < a + segment)
        if m.sum() < 5:
            continue
        L.append(f"    {a:5d}: {np.median(a_fc[m]):.2f} / {np.median(a_dl[m]):.2f}   {_fmt3(v_fc[m].mean(0))} | "
                 f"{_fmt3(v_dl[m].mean(0))}   lm {np.median(lm_err[m]):.2f}   MP {e_mp[m, 0].mean():+.1f}/"
                 f"{e_mp[m, 1].mean():+.1f}")

    # shared slow departure (contiguous frames only: the low pass runs over the trusted run)
    if ok.all() and len(fr) > 3 * LOWPASS:
        parts = []
        for k, ax in ((0, "pitch"), (1, "yaw")):
            lf, ld = box(v_fc[:, k], LOWPASS), box(v_dl[:, k], LOWPASS)
            parts.append(f"{ax} low r {fidelity.pearson(lf, ld):+.2f} (std fc {lf.std():.2f} dlib {ld.std():.2f}), "
                         f"high r {fidelity.pearson(v_fc[:, k] - lf, v_dl[:, k] - ld):+.2f}")
        L.append(f"  shared with dlib+PnP ({LOWPASS}-frame low pass): " + "; ".join(parts))
    agree = ok & (a_dl <= np.median(a_dl[ok]))
    L.append(f"  where dlib+PnP is within its median of MediaPipe: fc {np.median(a_fc[agree]):.2f}; elsewhere "
             f"{np.median(a_fc[ok & ~agree]):.2f}")

    # yaw bins, re-initialisations
    yb = binned_median(a_fc[ok], np.abs(e_mp[ok, 1]), YAW_BINS)
    ybd = binned_median(a_dl[ok], np.abs(e_mp[ok, 1]), YAW_BINS)
    L.append("  by MediaPipe |yaw| (n: fc / dlib): " + ", ".join(
        f"{lo:.0f}-{hi:.0f} ({n}: {m:.2f} / {md:.2f})" for (lo, hi, n, m), (_, _, _, md) in zip(yb, ybd) if n))
    re = np.flatnonzero(np.asarray(tr.status) == STATUS_CODES["reinit"])
    near = np.zeros(len(fr), bool)
    for i in re:
        near[i:i + REINIT_WINDOW] = True
    if (ok & near).any():
        L.append(f"  re-initialisations at frames {fr[re].tolist()[:12]}{'...' if len(re) > 12 else ''}: within "
                 f"{REINIT_WINDOW} frames after fc {np.median(a_fc[ok & near]):.2f} / dlib "
                 f"{np.median(a_dl[ok & near]):.2f} (n {int((ok & near).sum())}), elsewhere "
                 f"{np.median(a_fc[ok & ~near]):.2f} / {np.median(a_dl[ok & ~near]):.2f}")

    # explained share of each residual component (held-out R^2)
    T = np.where(fc_ok[:, None], tr.translation, [0.0, 0.0, 1.0])
    Tdl = np.where(dl_ok[:, None], pe["pnp_t"][fr].reshape(len(fr), 3), [0.0, 0.0, 1.0])
    va = view_angles(T)
    X_exp = np.asarray(tr.expression, dtype=np.float64)
    X_mp = pe["mp_blendshapes"][fr].astype(np.float64)
    blk = max(5, min(R2_BLOCK, int(ok.sum()) // 6))
    for lab, X in (("fc expression units", X_exp), ("MediaPipe blendshapes", X_mp), ("view angles", va),
                   ("MediaPipe pitch/yaw", e_mp[:, :2]), ("view + MP blendshapes", np.hstack([va, X_mp]))):
        r_fc = [heldout_r2(v_fc[ok, k], X[ok], blk) for k in range(3)]
        r_dl = [heldout_r2(v_dl[ok, k], X[ok], blk) for k in range(3)]
        L.append(f"  held-out R^2 ({blk}-frame blocks) of residual p/y/r on {lab:22s}: fc {_fmt3(r_fc)}  "
                 f"dlib {_fmt3(r_dl)}")
    L.append("  r(residual yaw, view x) fc {:+.2f} dlib {:+.2f}; r(residual pitch, view y) fc {:+.2f} dlib {:+.2f}; "
             "slopes fc {:+.2f} / {:+.2f}".format(
                 fidelity.pearson(v_fc[ok, 1], va[ok, 0]), fidelity.pearson(v_dl[ok, 1], va[ok, 0]),
                 fidelity.pearson(v_fc[ok, 0], va[ok, 1]), fidelity.pearson(v_dl[ok, 0], va[ok, 1]),
                 fidelity.slope(v_fc[ok, 1], va[ok, 0]), fidelity.slope(v_fc[ok, 0], va[ok, 1])))
    sweep = []
    for k in VIEW_SCALES:
        af = fidelity.pose_agreement(H_mp[ok], rescale_view(H_fc, T, k)[ok])["after_deg"]
        ad = fidelity.pose_agreement(H_mp[ok], rescale_view(H_dl, Tdl, k)[ok])["after_deg"]
        sweep.append(f"k {k:.1f}: {af:.2f} / {ad:.2f}")
    L.append("  after offset with the view ray's angle scaled by k (fc / dlib; diagnostic): " + ", ".join(sweep))

    # MediaPipe's matrix against a perspective pose of MediaPipe's own 2D landmarks
    H_mq, T_mq = pnp_on_mediapipe_points(pe, fr, ok)
    v_mq = residual(H_mp, H_mq, ok)
    va_mq = view_angles(T_mq)
    am = [fidelity.pose_agreement(H_mp[ok], rescale_view(H_mq, T_mq, k)[ok])["after_deg"] for k in (1.0, 0.5)]
    L.append(f"  PnP on MediaPipe's own 2D points vs its matrix: after offset {am[0]:.2f} (k 0.5: {am[1]:.2f}); "
             f"r(residual yaw, view x) {fidelity.pearson(v_mq[ok, 1], va_mq[ok, 0]):+.2f}, r(residual pitch, view y) "
             f"{fidelity.pearson(v_mq[ok, 0], va_mq[ok, 1]):+.2f}; r with fc's residual p/y "
             f"{fidelity.pearson(v_mq[ok, 0], v_fc[ok, 0]):+.2f}/{fidelity.pearson(v_mq[ok, 1], v_fc[ok, 1]):+.2f} "
             f"(dlib+PnP's with fc's {fidelity.pearson(v_dl[ok, 0], v_fc[ok, 0]):+.2f}/"
             f"{fidelity.pearson(v_dl[ok, 1], v_fc[ok, 1]):+.2f})")
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", default=",".join(fidelity.CLIPS))
    ap.add_argument("--segment", type=int, default=100, help="frames per segment of the segment table")
    ap.add_argument("--track", action="append", default=[], metavar="CLIP=TRACK.npz",
                    help="use this track for CLIP instead of tracking with the current facecore (repeatable)")
    args = ap.parse_args(argv)
    tracks = dict(t.split("=", 1) for t in args.track if "=" in t)
    for name in [c for c in args.clips.split(",") if c]:
        try:
            lines = analyse(name, args.segment, tracks.get(name))
        except (RuntimeError, ValueError, OSError) as e:
            print(f"pose_drift: {e}", file=sys.stderr)
            return 2
        print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

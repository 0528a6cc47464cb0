"""Off-line study of the tracker's output smoothing (issue 12 item 4): record the unfiltered state once, try filters in
seconds.

    .venv/bin/python bench/smooth_offline.py record [--clips cap12,cap13,carphone]
    .venv/bin/python bench/smooth_offline.py eval [--clips ...] [--filter default|none|NAME ...] [--sources]

``record`` tracks each clip with the output filter bypassed (the fit never sees the filter, so the tracking itself
is the same) and keeps per frame the unfiltered pose ``R, T``, expression ``a_exp``, status and the head-frame
positions of the 51 inner landmarks at zero expression (identity + the performer's landmark offsets as they
stood at that frame), plus the constant expression basis at those landmarks; cached under
``~/.cache/facecore/smooth-raw`` by clip and the facecore source without ``track/smoothing.py``.

``eval`` runs a filter over the recorded state (resetting at every re-initialisation and loss, as the tracker
does), re-projects the inner landmarks from the filtered pose and expression, and evaluates the resulting track
with ``bench/fidelity.py`` against the cached peers: corner second difference and the onset lags (yaw vs
MediaPipe / dlib+PnP, blink vs MediaPipe / dlib EAR), per onset. ``--sources`` also splits the corner jitter of
the unfiltered state into pose, expression and landmark-offset parts.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fidelity  # noqa: E402

INNER = 17


class _Bypass:
    """Stands in for the tracker's ``PoseSmoother``: passes the state through."""

    def reset(self):
        pass

    def __call__(self, time, R, T, a_exp):
        return np.asarray(R, float), np.asarray(T, float), np.asarray(a_exp, float)


def _raw_hash() -> str:
    import facecore

    h = hashlib.sha256()
    root = Path(facecore.__file__).resolve().parent
    for p in sorted(root.rglob("*.py")) + sorted(root.rglob("*.npz")):
        if "__pycache__" in p.parts or p.name == "smoothing.py":
            continue
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def raw_path(clip: Path) -> Path:
    from facecore.paths import cache_dir, sha256_file

    return cache_dir("smooth-raw") / f"{clip.stem}-{sha256_file(clip)[:16]}-{_raw_hash()}.npz"


def record(name: str, force: bool = False) -> Path:
    from facecore.track.driver import track_video
    from facecore.track.deformable import SurfacePoints
    from facecore.track.tracker import Tracker
    from facecore import video as fvideo

    clip = fidelity.clip_path(name)
    dest = raw_path(clip)
    if dest.exists() and not force:
        return dest
    with fvideo.open(clip) as v:
        w, h = v.width, v.height
    tr = Tracker(w, h)
    tr.smoother = _Bypass()
    X0 = []
    orig = tr.process

    def process(frame, *a, **k):
        r = orig(frame, *a, **k)
        off = tr.lm_embed[INNER:] + (tr.lm_offset[INNER:] if tr.cfg.landmark_offsets else 0.0)
        X0.append(SurfacePoints(tr.inner.tri, tr.inner.bary, off).eval(tr.neutral))
        return r

    tr.process = process
    track = track_video(clip, tracker=tr)
    J = tr.inner.basis(tr.model.exp_basis)  # (51, K, 3)
    tmp = dest.with_name(dest.name + ".tmp.npz")
    track.save(tmp)
    with np.load(tmp, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    np.savez_compressed(tmp, **d, _X0=np.asarray(X0), _J=J, _K=tr.camera.K if hasattr(tr.camera, "K") else
                        np.array([[tr.camera.focal_px, 0, tr.camera.cx], [0, tr.camera.focal_px, tr.camera.cy],
                                  [0, 0, 1.0]]))
    tmp.replace(dest)
    return dest


@dataclasses.dataclass
class Raw:
    track: object
    X0: np.ndarray  # (F, 51, 3) mm head frame
    J: np.ndarray  # (51, K, 3)
    K: np.ndarray  # (3, 3)


def load_raw(name: str) -> Raw:
    from facecore.track.trackfile import Track

    p = raw_path(fidelity.clip_path(name))
    if not p.exists():  # the newest recording of this clip (others may have edited facecore since)
        old = sorted(p.parent.glob(p.name.rsplit("-", 1)[0] + "-*.npz"), key=lambda x: x.stat().st_mtime)
        old = [x for x in old if ".tmp" not in x.name]
        if not old:
            raise SystemExit(f"{p}: not recorded (run: smooth_offline.py record --clips {name})")
        print(f"{name}: using the older recording {old[-1].name}", file=sys.stderr)
        p = old[-1]
    tr = Track.load(p)
    with np.load(p, allow_pickle=False) as z:
        return Raw(tr, z["_X0"], z["_J"], z["_K"])


def project(raw: Raw, R, T, a):
    """(F, 51, 2) px inner landmarks for per-frame R (F, 3, 3), T (F, 3), a (F, K)."""
    X = raw.X0 + np.einsum("fk,nkd->fnd", a, raw.J)
    Xc = np.einsum("fij,fnj->fni", R, X) + T[:, None, :]
    uv = Xc[..., :2] / Xc[..., 2:3]
    return uv * raw.K[0, 0] + raw.K[:2, 2]


def quat_R(q):
    return np.stack([fidelity.C_FLIP @ H for H in fidelity.h_from_quat(q)])  # C @ C @ R = R


def apply(raw: Raw, make_filter) -> object:
    """The recorded track with its pose, expression and inner landmarks replaced by ``make_filter()``'s output
    (an object like ``PoseSmoother``: ``reset()``, ``(time, R, T, a) -> (R, T, a)``)."""
    from facecore.track.pose import matrix_to_euler, matrix_to_quat
    from facecore.track.trackfile import STATUS_CODES

    t = raw.track
    F = t.n_frames
    sm = make_filter()
    q = t.quaternion.copy()
    Tr = t.translation.copy()
    A = t.expression.astype(np.float64).copy()
    Rs = np.tile(np.eye(3), (F, 1, 1))
    ok = np.isfinite(q).all(axis=1)
    for i in range(F):
        if t.status[i] in (STATUS_CODES["reinit"], STATUS_CODES["lost"]) or not ok[i]:
            sm.reset()
        if not ok[i]:
            continue
        R = quat_R(q[i:i + 1])[0]
        R, Ti, a = sm(float(t.time[i]), R, t.translation[i], A[i])
        Rs[i], Tr[i], A[i] = R, Ti, a
        q[i] = matrix_to_quat(R)
    lm = t.landmarks.astype(np.float64).copy()
    lm[ok, INNER:] = project(raw, Rs, Tr, A)[ok]
    eul = np.array([matrix_to_euler(R) for R in Rs])
    eul[~ok] = np.nan
    return dataclasses.replace(t, quaternion=q, translation=Tr, expression=A.astype(np.float32),
                               landmarks=lm.astype(np.float32), rotation_deg=eul)


def filters(raw: Raw) -> dict:
    """Named filter factories to compare (``--filter NAME``): ``none`` (the unfiltered state) and ``default``
    (``PoseSmoother`` with ``TrackerConfig``'s settings, on the recording's first-frame landmark geometry)."""
    from facecore.track.smoothing import PoseSmoother
    from facecore.track.tracker import TrackerConfig

    cfg = TrackerConfig()
    ids = np.arange(INNER, 68)
    return {"none": _Bypass,
            "default": lambda: PoseSmoother(raw.X0[0], raw.J, ids, cfg.output_min_cutoff_hz, cfg.output_lag_mm)}


ROWS = ("jitter", "lag_yaw_mp", "lag_yaw_dl", "lag_blink_mp", "lag_blink_dl", "pose_jitter")


def evaluate(name: str, track, pe) -> dict:
    clip = fidelity.fap_clip(track)
    cr = fidelity.evaluate(name, track, clip, pe)
    return {k: cr.row(k) for k in ROWS}


def sources(raw: Raw, pe, name: str) -> str:
    """Corner jitter of the unfiltered state with one part moving at a time (the others at their median)."""
    t = raw.track
    ok = t.usable(fidelity.MIN_CONFIDENCE)
    R = quat_R(np.where(np.isfinite(t.quaternion).all(1, keepdims=True), t.quaternion, [1.0, 0, 0, 0]))
    A = t.expression.astype(np.float64)
    T = t.translation
    fr = np.asarray(t.frame)
    p68 = pe["dlib_landmarks"][fr].astype(np.float64)
    iod = float(np.nanmedian(np.linalg.norm(p68[:, 36] - p68[:, 45], axis=-1)))
    six = [i - INNER for i in fidelity.DLIB6]
    medA = np.median(A[ok], axis=0)
    lines = []

    def jit(R_, T_, A_, X0=None):
        r = Raw(t, raw.X0 if X0 is None else X0, raw.J, raw.K)
        p = project(r, R_, T_, A_)[:, six]
        p[~ok] = np.nan
        sd = fidelity.second_diff(p)
        return 100 * np.nanmedian(sd) / iod

    Rm = np.tile(R[ok][len(R[ok]) // 2], (len(R), 1, 1))
    Tm = np.tile(np.median(T[ok], axis=0), (len(T), 1))
    Am = np.tile(medA, (len(A), 1))
    X0m = np.tile(raw.X0[-1], (len(A), 1, 1))
    lines.append(f"{name}: corner 2nd diff % eye dist: all {jit(R, T, A):.3f}  rotation only {jit(R, Tm, Am, X0m):.3f}"
                 f"  translation only {jit(Rm, T, Am, X0m):.3f}  pose only {jit(R, T, Am, X0m):.3f}"
                 f"  expression only {jit(Rm, Tm, A, X0m):.3f}  offsets/identity only {jit(Rm, Tm, Am):.3f}")
    # per expression coefficient: jitter with only that coefficient moving
    per = []
    for k in range(A.shape[1]):
        Ak = Am.copy()
        Ak[:, k] = A[:, k]
        per.append(jit(Rm, Tm, Ak, X0m))
    order = np.argsort(per, kind="stable")[::-1][:8]
    names = list(t.expression_names) or [str(k) for k in range(A.shape[1])]
    lines.append("   top coefficients: " + ", ".join(f"{names[k]} {per[k]:.3f}" for k in order))
    return "\n".join(lines)


def plot_zoom(items, path) -> Path:
    """Per clip: yaw around MediaPipe's steepest yaw onset, mean eyeBlink around its steepest blink onset and the
    x of the mouth corners there (facecore per filter, MediaPipe, dlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clips = list(dict.fromkeys(c for c, *_ in items))
    fig, axes = plt.subplots(len(clips), 3, figsize=(15, 3.4 * len(clips)), squeeze=False)
    for i, c in enumerate(clips):
        rows = [(n, tr, pe) for cc, n, tr, pe in items if cc == c]
        pe = rows[0][2]
        fr = np.asarray(rows[0][1].frame)
        mp_ok = pe["mp_ok"][fr].astype(bool)
        H_mp = fidelity.orthonormal(np.where(mp_ok[:, None, None], pe["mp_matrix"][fr][:, :3, :3], np.eye(3)))
        yaw_mp = np.where(mp_ok, fidelity.euler(H_mp)[:, 1], np.nan)
        dl_ok = pe["dlib_ok"][fr].astype(bool) & np.isfinite(pe["pnp_H"][fr]).all(axis=(1, 2))
        yaw_dl = np.where(dl_ok, fidelity.euler(np.where(dl_ok[:, None, None], pe["pnp_H"][fr], np.eye(3)))[:, 1],
                          np.nan)
        names = [str(x) for x in pe["mp_blend_names"]]
        B = pe["mp_blendshapes"][fr].astype(np.float64)
        blink_mp = np.where(mp_ok, 0.5 * (B[:, names.index("eyeBlinkLeft")] + B[:, names.index("eyeBlinkRight")]),
                            np.nan)
        mouth_mp = np.where(mp_ok, pe["mp_landmarks"][fr][:, [61, 291], 0].mean(axis=1), np.nan)
        mouth_dl = pe["dlib_landmarks"][fr][:, [48, 54], 0].mean(axis=1).astype(float)
        mouth_dl[~pe["dlib_ok"][fr].astype(bool)] = np.nan

        def centre(x):
            d = np.abs(np.gradient(x))
            d[~np.isfinite(d)] = -1
            k = int(np.argmax(d))
            return slice(max(0, k - 15), k + 16)

        w_yaw, w_blink = centre(yaw_mp), centre(blink_mp)
        ax = axes[i]
        t = np.arange(len(fr))
        ax[0].plot(t[w_yaw], yaw_mp[w_yaw], "b.-", lw=1, label="MediaPipe")
        ax[0].plot(t[w_yaw], yaw_dl[w_yaw], "g.-", lw=1, label="dlib+PnP")
        ax[2].plot(t[w_blink], mouth_mp[w_blink], "b.-", lw=1, label="MediaPipe")
        ax[2].plot(t[w_blink], mouth_dl[w_blink], "g.-", lw=1, label="dlib")
        ax[1].plot(t[w_blink], blink_mp[w_blink], "b.-", lw=1, label="MediaPipe")
        for (n, tr, _), col in zip(rows, ("0.6", "r", "m", "c", "k")):
            ok = tr.usable(fidelity.MIN_CONFIDENCE)
            H = fidelity.h_from_quat(np.where(ok[:, None], tr.quaternion, [1.0, 0, 0, 0]))
            yaw = np.where(ok, fidelity.euler(H)[:, 1], np.nan)
            ax[0].plot(t[w_yaw], yaw[w_yaw], ".-", color=col, lw=1, label=f"facecore {n}")
            fap = fidelity.fap_clip(tr)
            nm = list(fap.arkit_names)
            blink = np.full(len(fr), np.nan)
            pos = {int(f): j for j, f in enumerate(fr)}
            for j, f in enumerate(fap.frames):
                if int(f) in pos:
                    blink[pos[int(f)]] = 0.5 * (fap.arkit[j, nm.index("eyeBlinkLeft")]
                                                + fap.arkit[j, nm.index("eyeBlinkRight")])
            ax[1].plot(t[w_blink], blink[w_blink], ".-", color=col, lw=1, label=f"facecore {n}")
            mx = np.where(ok, tr.landmarks[:, [48, 54], 0].mean(axis=1), np.nan)
            ax[2].plot(t[w_blink], mx[w_blink], ".-", color=col, lw=1, label=f"facecore {n}")
        ax[0].set_title(f"{c}: yaw (deg) at MediaPipe's steepest turn")
        ax[1].set_title(f"{c}: mean eyeBlink at MediaPipe's steepest blink")
        ax[2].set_title(f"{c}: mouth-corner mean x (px), same frames")
        for a_ in ax:
            a_.grid(alpha=0.3)
            a_.legend(fontsize=6)
            a_.set_xlabel("track frame")
    return fidelity.save_figure(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cmd", choices=("record", "eval"))
    ap.add_argument("--clips", default=",".join(fidelity.CLIPS))
    ap.add_argument("--filter", action="append", help="filter name(s) (default: none, default)")
    ap.add_argument("--sources", action="store_true")
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--plot", metavar="PNG", help="eval: zoom on each clip's steepest head turn and blink onset "
                    "(unfiltered, each --filter, MediaPipe, dlib)")
    a = ap.parse_args(argv)
    clips = [c for c in a.clips.split(",") if c]
    if a.cmd == "record":
        for c in clips:
            print(record(c, a.force), flush=True)
        return 0
    names = a.filter or ["none", "default"]
    zoom = []
    for c in clips:
        raw = load_raw(c)
        fl = filters(raw)
        bad = [n for n in names if n not in fl]
        if bad:
            print(f"smooth_offline: unknown filter {bad[0]!r} (have {', '.join(fl)})", file=sys.stderr)
            return 2
        pe = fidelity.peers(fidelity.clip_path(c))
        if a.sources:
            print(sources(raw, pe, c))
        for n in names:
            tr = apply(raw, fl[n])
            rows = evaluate(c, tr, pe)
            zoom.append((c, n, tr, pe))
            j = rows["jitter"]
            lag = "  ".join(f"{k[4:]} {rows[k].value:+.2f} [{rows[k].peers.split(': ')[-1]}]" for k in ROWS[1:5])
            print(f"{c:9s} {n:14s} jit {j.value:.3f} (<= {1.2 * j.peer_value:.3f}) {'ok ' if j.passed else 'BAD'} "
                  f"| {lag} | {rows['pose_jitter'].peers}", flush=True)
    if a.plot:
        print(f"plot: {plot_zoom(zoom, a.plot)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

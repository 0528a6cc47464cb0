"""Fidelity of facecore on real performers against two real-face peers (issue 12): the metrics and the table.

Importable by tests and benchmarks (``.venv``; NumPy only, plus facecore for the track/FAP side). The peers run in
their own environment (``make peers``; ``bench/peers/run_peers.py``); :func:`peers` runs or loads them. Peers are
references to measure against: nothing here is fitted to them.

Definitions (``/work/shared/reference/real_face_peers.md``):

* Rotations are compared as matrices in one frame, head to camera with y up and z towards the viewer: facecore's
  quaternion q gives ``H = C @ R(q)``, ``C = diag(1, -1, -1)``; MediaPipe's facial transformation matrix is already
  there; dlib + PnP gives ``C @ R_pnp``. :func:`euler` reads ``H = Rz(roll) Ry(yaw) Rx(pitch)``, degrees.
* Constant offset (:func:`offset`): the rotation Q that best maps tracker b onto the reference a over the clip,
  ``Ha_i ~ Hb_i Q`` (orthogonal Procrustes of ``sum_i Hb_i^T Ha_i`` projected onto SO(3)); "angle after offset" =
  median geodesic angle of ``Ha_i^T Hb_i Q``; the offset itself is the geodesic angle of Q.
* Expressions: Pearson r per ARKit channel over the frames both trackers trust; amplitude = least-squares slope
  (with intercept) of facecore's weight on MediaPipe's. A channel is "idle" when MediaPipe's 95th percentile stays
  below ``IDLE_MP``; facecore's median there must stay below ``IDLE_FC``.
* Jitter (:func:`jitter_pct`): per frame the mean over the six shared points (eye corners, mouth corners) of
  ``|p[t+1] - 2 p[t] + p[t-1]|`` (pixels), median over frames, in % of the median outer-eye-corner distance of
  dlib's points 36-45. All trackers on the same frames (those where every tracker has the three frames).
* Onset lag (:func:`onset_lags`): at the ``N_ONSETS`` steepest onsets of a per-frame peer's signal (largest
  |first difference|, at least ``2 * LAG_WINDOW`` frames apart, every tracker valid in the window), the lag L in
  frames (parabolic sub-frame peak, |L| <= ``LAG_MAX``) that maximises the correlation of the first differences
  ``d_ref(t)`` and ``d_fc(t + L)`` over ``t`` in the window ``+-LAG_WINDOW``; positive = facecore later. Head turn:
  yaw against MediaPipe and against dlib + PnP. Blink: facecore's mean eyeBlink against MediaPipe's mean eyeBlink;
  against the negated eye aspect ratio of dlib's points, facecore's mean lid closure eyeBlink - eyeWide. The aspect
  ratio measures the lid opening both ways: its steepest drops include lids coming down from a wide-open eye to
  rest, where a one-sided eyeBlink stays 0 until the lids pass the neutral's, which is a threshold, not a lag.
  The figure is the peak of the correlation curve averaged over the onsets (the per-onset peaks are listed beside).
"""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
PEERS_PY = REPO / ".venv-peers" / "bin" / "python"
RUNNER = BENCH / "peers" / "run_peers.py"

CLIPS = ("cap12", "cap13", "carphone")
C_FLIP = np.diag([1.0, -1.0, -1.0])
#: The six points MediaPipe and dlib agree on: outer/inner eye corners, mouth corners.
MP6 = (33, 133, 362, 263, 61, 291)
DLIB6 = (36, 39, 42, 45, 48, 54)
MIN_CONFIDENCE = 0.35
IDLE_MP = 0.05
IDLE_FC = 0.1
SMILE_VARIES_STD = 0.05
N_ONSETS = 5
BROWS = ("browInnerUp", "browOuterUpLeft", "browOuterUpRight", "browDownLeft", "browDownRight")  # info rows
LAG_WINDOW = 8
LAG_MAX = 5


# ---------------------------------------------------------------------------------------------- rotations
def peers_camera(pe: dict) -> np.ndarray:
    """(3, 3) camera matrix of the peers' pinhole (``peers()``: ``focal_px``, principal point at the image centre
    ((W - 1) / 2, (H - 1) / 2) px)."""
    f, W, H = float(pe["focal_px"]), int(pe["width"]), int(pe["height"])
    return np.array([[f, 0.0, (W - 1) / 2.0], [0.0, f, (H - 1) / 2.0], [0.0, 0.0, 1.0]])


def pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t (3,) mm)`` of ``obj`` (N, 3) mm seen at ``img`` (N, 2) px by the camera ``K`` (camera frame
    ``X_cam = R X + t``): cv2.solvePnP SQPNP, refined by ITERATIVE, as the dlib + PnP peer does."""
    import cv2

    obj = np.ascontiguousarray(obj, np.float64)
    img = np.ascontiguousarray(img, np.float64)
    _, rv, tv = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
    _, rv, tv = cv2.solvePnP(obj, img, K, None, rvec=rv, tvec=tv, useExtrinsicGuess=True,
                             flags=cv2.SOLVEPNP_ITERATIVE)
    return cv2.Rodrigues(rv)[0], tv.ravel()


def h_from_quat(q: np.ndarray) -> np.ndarray:
    """(F, 3, 3) H = C @ R(q) for (F, 4) [w, x, y, z] quaternions (NaN rows stay NaN)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)
    return C_FLIP @ R


def orthonormal(M: np.ndarray) -> np.ndarray:
    """Nearest rotation(s) to (..., 3, 3) matrices."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def euler(H: np.ndarray) -> np.ndarray:
    """(F, 3) [pitch, yaw, roll] degrees of H = Rz(roll) Ry(yaw) Rx(pitch) (MPEG-4 signs: pitch + = head down)."""
    pitch = np.arctan2(H[:, 2, 1], H[:, 2, 2])
    yaw = np.arcsin(np.clip(-H[:, 2, 0], -1, 1))
    roll = np.arctan2(H[:, 1, 0], H[:, 0, 0])
    return np.degrees(np.stack([pitch, yaw, roll], axis=1))


def geodesic_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) of (..., 3, 3) rotations, degrees."""
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))


def offset(Ha: np.ndarray, Hb: np.ndarray) -> np.ndarray:
    """The constant rotation Q with Ha_i ~ Hb_i Q (orthogonal Procrustes over all frames, in SO(3))."""
    return orthonormal(np.einsum("fji,fjk->ik", Hb, Ha))


def pose_agreement(H_ref: np.ndarray, H: np.ndarray) -> dict:
    """Offset angle (deg), median angle after removing it (deg), median absolute angle (deg) of H against H_ref."""
    Q = offset(H_ref, H)
    after = geodesic_deg(np.einsum("fji,fjk->fik", H_ref, H @ Q))
    absolute = geodesic_deg(np.einsum("fji,fjk->fik", H_ref, H))
    return {"offset_deg": float(geodesic_deg(Q)), "after_deg": float(np.median(after)),
            "absolute_deg": float(np.median(absolute)), "Q": Q}


# ---------------------------------------------------------------------------------------------- statistics
def pearson(a: np.ndarray, b: np.ndarray, eps: float = 1e-9) -> float:
    """Pearson r, NaN when either side is constant (std <= eps) or fewer than 3 values."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) < 3 or a.std() <= eps or b.std() <= eps:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def slope(y: np.ndarray, x: np.ndarray) -> float:
    """Least-squares slope (with intercept) of y on x; NaN when x is constant."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    vx = x.var()
    return float(((x - x.mean()) * (y - y.mean())).mean() / vx) if vx > 1e-12 else float("nan")


def second_diff(p: np.ndarray) -> np.ndarray:
    """(F,) mean over points of |p[t+1] - 2 p[t] + p[t-1]| for (F, P, 2) points (NaN at the ends)."""
    out = np.full(len(p), np.nan)
    if len(p) >= 3:
        d = p[2:] - 2 * p[1:-1] + p[:-2]
        out[1:-1] = np.linalg.norm(d, axis=-1).mean(axis=-1)
    return out


def jitter_pct(points: dict, iod_px: float) -> dict:
    """Median second difference (:func:`second_diff`) in % of ``iod_px`` for each (F, 6, 2) array of ``points``,
    on the frames where every tracker's second difference is finite."""
    sd = {k: second_diff(np.asarray(v, dtype=np.float64)) for k, v in points.items()}
    ok = np.all([np.isfinite(v) for v in sd.values()], axis=0)
    return {k: (float(100 * np.median(v[ok]) / iod_px) if ok.any() else float("nan")) for k, v in sd.items()}


def eye_aspect_ratio(p68: np.ndarray) -> np.ndarray:
    """(F,) mean over both eyes of dlib's eye aspect ratio (|p1-p5| + |p2-p4|) / (2 |p0-p3|)."""
    out = []
    for s in (36, 42):
        e = p68[:, s:s + 6]
        v = np.linalg.norm(e[:, 1] - e[:, 5], axis=-1) + np.linalg.norm(e[:, 2] - e[:, 4], axis=-1)
        out.append(v / (2 * np.linalg.norm(e[:, 0] - e[:, 3], axis=-1)))
    return np.mean(out, axis=0)


def _steepest(d: np.ndarray, valid: np.ndarray, n: int, sep: int, sign: int = 0) -> list[int]:
    score = np.where(valid, np.abs(d) if sign == 0 else sign * d, -np.inf)
    picked = []
    for i in np.argsort(-score, kind="stable"):
        if not np.isfinite(score[i]) or score[i] <= 0 or len(picked) >= n:
            break
        if all(abs(int(i) - j) >= sep for j in picked):
            picked.append(int(i))
    return picked


def _peak(cc: np.ndarray, max_lag: int) -> float:
    """Lag of the maximum of a correlation curve over lags -max_lag..max_lag, parabolic sub-frame refinement."""
    k = int(np.nanargmax(cc))
    lag = float(k - max_lag)
    if 0 < k < len(cc) - 1 and np.isfinite(cc[k - 1]) and np.isfinite(cc[k + 1]):
        den = cc[k - 1] - 2 * cc[k] + cc[k + 1]
        if den < 0:
            lag += float(0.5 * (cc[k - 1] - cc[k + 1]) / den)
    return lag


def onset_lags(ref: np.ndarray, sig: np.ndarray, n: int = N_ONSETS, window: int = LAG_WINDOW,
               max_lag: int = LAG_MAX, sign: int = 0) -> tuple[float, list[float]]:
    """Lag (frames, + = ``sig`` later) of ``sig`` against ``ref`` at the ``n`` steepest onsets of ``ref`` (see the
    module docstring): the peak of the mean over the onsets of the per-window correlation curves, and the
    per-onset peaks. ``sign`` +1 picks only rising onsets of ``ref``. NaN frames are excluded from the windows;
    (NaN, []) when no onset qualifies."""
    ref = np.asarray(ref, dtype=np.float64)
    sig = np.asarray(sig, dtype=np.float64)
    dr = np.full(len(ref), np.nan)
    ds = np.full(len(sig), np.nan)
    dr[1:-1] = (ref[2:] - ref[:-2]) / 2
    ds[1:-1] = (sig[2:] - sig[:-2]) / 2
    F = len(ref)
    reach = window + max_lag
    ok = np.isfinite(dr) & np.isfinite(ds)
    # a centre is usable when both derivatives are finite over the whole lag reach around it
    good = np.array([i - reach >= 0 and i + reach < F and bool(ok[i - reach:i + reach + 1].all())
                     for i in range(F)], dtype=bool)
    curves, lags = [], []
    for c in _steepest(dr, good, n, 2 * window, sign):
        t = np.arange(c - window, c + window + 1)
        cc = np.array([pearson(dr[t], ds[t + L]) for L in range(-max_lag, max_lag + 1)])
        if not np.isfinite(cc).any():
            continue
        curves.append(cc)
        lags.append(_peak(cc, max_lag))
    if not curves:
        return float("nan"), []
    return _peak(np.nanmean(np.array(curves), axis=0), max_lag), lags


# ---------------------------------------------------------------------------------------------- data
def source_hash() -> str:
    """16 hex digits over the imported facecore package's files (source and data): the key of cached tracks."""
    import facecore

    h = hashlib.sha256()
    root = Path(facecore.__file__).resolve().parent
    for p in sorted(root.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc":
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def clip_path(name: str) -> Path:
    """A sample name (``facecore samples``) or a path to a video."""
    p = Path(name)
    if p.suffix and p.exists():
        return p
    from facecore import samples

    return Path(samples.fetch(name))


def peers(clip: Path, timeout: float = 1800) -> dict:
    """The peers' per-frame outputs for ``clip`` (runs ``run_peers.py`` in ``.venv-peers`` unless cached)."""
    if not PEERS_PY.exists():
        raise RuntimeError(f"{PEERS_PY}: the peers environment is missing (make peers)")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", GLOG_minloglevel="2",
               TF_CPP_MIN_LOG_LEVEL="2")
    r = subprocess.run([str(PEERS_PY), str(RUNNER), str(clip), "--quiet"], capture_output=True, text=True,
                       env=env, timeout=timeout)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{clip}: peers runner failed (exit {r.returncode}): {tail}")
    path = Path(r.stdout.strip().splitlines()[-1])
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def track_clip(clip: Path, cache: bool = True):
    """facecore's track of ``clip`` with the defaults (``facecore track``), cached by clip + facecore source."""
    from facecore.paths import cache_dir, sha256_file
    from facecore.track.driver import track_video
    from facecore.track.trackfile import Track

    folder = cache_dir("fidelity-tracks")
    stem = f"{clip.stem}-{sha256_file(clip)[:16]}"
    dest = folder / f"{stem}-{source_hash()}.npz"
    if cache and dest.exists():
        return Track.load(dest)
    tr = track_video(clip)
    if cache:
        tmp = dest.with_name(dest.name + ".tmp.npz")
        tr.save(tmp)
        tmp.replace(dest)
        # keep the newest few tracks of this clip (other source versions) and drop the rest
        old = sorted((p for p in folder.glob(f"{stem}-*.npz") if p != dest and ".tmp" not in p.name),
                     key=lambda p: p.stat().st_mtime, reverse=True)
        for p in old[3:]:
            p.unlink(missing_ok=True)
    return tr


def fap_clip(track, fap_path: str | Path | None = None):
    """facecore's FAP clip with ARKit weights: ``facecore fap TRACK --arkit`` (defaults) through the Python API,
    or read from ``fap_path`` (a ``.fap/.csv/.json`` clip, ARKit weights added when absent, or a
    ``facecore fap --arkit OUT.json`` document: then returned as (frames, weights, names))."""
    from facecore.fap import arkit, estimate, fapfile

    if fap_path is None:
        clip, _ = estimate.estimate(track, options=estimate.EstimateOptions(arkit=True), name=str(track.video))
        return clip
    p = Path(fap_path)
    if p.suffix.lower() == ".json":
        import json

        doc = json.loads(p.read_text())
        if doc.get("format") == "facecore-arkit":
            return _ArkitDoc.from_doc(doc, p)
    clip = fapfile.read(p)
    if clip.arkit is None:
        arkit.with_arkit(clip)
    return clip


@dataclass
class _ArkitDoc:
    frames: np.ndarray
    arkit: np.ndarray
    arkit_names: list
    confidence: np.ndarray

    @classmethod
    def from_doc(cls, doc: dict, path: Path) -> "_ArkitDoc":
        from facecore.fap import arkit

        names = [arkit.resolve(n) for n in doc["names"]]
        w = doc.get("weights")
        if w is None:
            raise ValueError(f"{path}: no 'weights' in the ARKit document")
        W = np.asarray([[row[n] for n in doc["names"]] for row in w] if isinstance(w[0], dict) else w, dtype=float)
        return cls(np.asarray(doc["frames"]), W, names, np.asarray(doc.get("confidence", np.ones(len(W)))))


# ---------------------------------------------------------------------------------------------- one clip
@dataclass
class Row:
    clip: str
    metric: str  # key used by tests
    label: str
    value: float
    target: str
    passed: bool | None  # None = not applicable / informational
    peers: str = ""
    unit: str = ""
    peer_name: str = ""  # the peer whose figure in the same unit stands beside (bench/run.py's peer column)
    peer_value: float | None = None

    def fmt(self) -> str:
        v = "n/a" if self.value is None or (isinstance(self.value, float) and math.isnan(self.value)) else \
            f"{self.value:.3f}"
        p = {True: "PASS", False: "FAIL", None: "-"}[self.passed]
        return f"{self.clip:9s} {self.label:52s} {v:>9s}  {self.target:14s} {p:4s}  {self.peers}"


@dataclass
class ClipResult:
    name: str
    rows: list = field(default_factory=list)
    channels: list = field(default_factory=list)  # per ARKit channel dicts
    curves: dict = field(default_factory=dict)  # for the plot

    def row(self, metric: str) -> Row:
        for r in self.rows:
            if r.metric == metric:
                return r
        raise KeyError(metric)


def evaluate(name: str, track, clip, pe: dict) -> ClipResult:
    """All acceptance figures of one clip. ``track``: a facecore Track; ``clip``: its FapClip with ARKit weights
    (or an ARKit document); ``pe``: :func:`peers` output for the same video."""
    from facecore.fap import arkit

    res = ClipResult(name)
    F_peer = len(pe["mp_ok"])
    fr = np.asarray(track.frame, dtype=np.int64)
    if fr.max() >= F_peer:
        raise ValueError(f"{name}: the track has frame {fr.max()}, the peers saw {F_peer} frames")
    mp_ok = pe["mp_ok"][fr].astype(bool)
    H_mp = orthonormal(np.where(mp_ok[:, None, None], pe["mp_matrix"][fr][:, :3, :3], np.eye(3)))
    dl_ok = pe["dlib_ok"][fr].astype(bool) & np.isfinite(pe["pnp_H"][fr]).all(axis=(1, 2))
    H_dl = np.where(dl_ok[:, None, None], pe["pnp_H"][fr], np.eye(3))
    fc_ok = track.usable(MIN_CONFIDENCE)
    q = np.where(fc_ok[:, None], track.quaternion, [1.0, 0, 0, 0])
    H_fc = h_from_quat(q)

    # ---- head pose (frames all three trust)
    both = fc_ok & mp_ok & dl_ok
    if both.sum() < 10:
        raise ValueError(f"{name}: fewer than 10 frames where facecore, MediaPipe and dlib all have a pose")
    a_fc = pose_agreement(H_mp[both], H_fc[both])
    a_dl = pose_agreement(H_mp[both], H_dl[both])
    e_fc, e_mp, e_dl = euler(H_fc), euler(H_mp), euler(H_dl)
    for E, ok in ((e_fc, fc_ok), (e_mp, mp_ok), (e_dl, dl_ok)):
        E[~ok] = np.nan
    qe_fc, qe_dl = euler(a_fc["Q"][None])[0], euler(a_dl["Q"][None])[0]
    pk = (f"dlib+PnP {a_dl['offset_deg']:.2f}; offset p/y/r fc " + "/".join(f"{x:+.1f}" for x in qe_fc)
          + ", dlib " + "/".join(f"{x:+.1f}" for x in qe_dl))
    res.rows.append(Row(name, "pose_offset", "head: constant offset to MediaPipe (deg)", a_fc["offset_deg"],
                        "<= 3", a_fc["offset_deg"] <= 3.0, pk, "deg", "dlib+PnP", a_dl["offset_deg"]))
    res.rows.append(Row(name, "pose_after", "head: median angle after offset (deg)", a_fc["after_deg"],
                        f"<= min(1.2,{a_dl['after_deg']:.2f})",
                        a_fc["after_deg"] <= 1.2 and a_fc["after_deg"] < a_dl["after_deg"],
                        f"dlib+PnP {a_dl['after_deg']:.2f}", "deg", "dlib+PnP", a_dl["after_deg"]))
    res.rows.append(Row(name, "pose_absolute", "head: median absolute angle to MediaPipe (deg)",
                        a_fc["absolute_deg"], "", None, f"dlib+PnP {a_dl['absolute_deg']:.2f}"))
    for k, ax in enumerate(("pitch", "yaw", "roll")):
        r_fc = pearson(e_fc[both, k], e_mp[both, k])
        r_dl = pearson(e_dl[both, k], e_mp[both, k])
        tgt, ok = (">= 0.9", r_fc >= 0.9) if ax == "pitch" else ("", None)
        res.rows.append(Row(name, f"r_{ax}", f"head: {ax} r vs MediaPipe", r_fc, tgt, ok, f"dlib+PnP {r_dl:.3f}",
                            "r", "dlib+PnP", r_dl))
    # sign test: each tracker's angles against simple dlib geometry (nose tip below / beside the eye midpoint,
    # eye-line angle); all must correlate positively, or a convention is wrong
    p68s = pe["dlib_landmarks"][fr].astype(np.float64)
    eye_mid = 0.5 * (p68s[:, 36] + p68s[:, 45])
    ev = p68s[:, 45] - p68s[:, 36]
    iod_f = np.linalg.norm(ev, axis=1)
    proxy = np.stack([(p68s[:, 30, 1] - eye_mid[:, 1]) / iod_f, (p68s[:, 30, 0] - eye_mid[:, 0]) / iod_f,
                      -np.degrees(np.arctan2(ev[:, 1], ev[:, 0]))], axis=1)
    signs = np.array([[pearson(E[both, k], proxy[both, k]) for k in range(3)] for E in (e_fc, e_mp, e_dl)])
    res.rows.append(Row(name, "sign_test", "check: min r of p/y/r vs dlib geometry", float(signs.min()), "> 0",
                        bool(signs.min() > 0), "p/y/r: " + ", ".join(
                            f"{who} " + "/".join(f"{x:.2f}" for x in row)
                            for who, row in zip(("fc", "MP", "dlib"), signs))))
    med = [float(np.median(E[both, 0])) for E in (e_fc, e_mp, e_dl)]
    res.rows.append(Row(name, "pitch_median", "head: median pitch (deg, + = down)", med[0], "", None,
                        f"MediaPipe {med[1]:.2f}, dlib+PnP {med[2]:.2f}", "deg", "MediaPipe", med[1]))

    # ---- ARKit vs MediaPipe blendshapes
    names = list(clip.arkit_names)
    W = np.asarray(clip.arkit, dtype=np.float64)
    cfr = np.asarray(clip.frames, dtype=np.int64)
    pos = {int(f): i for i, f in enumerate(fr)}
    sel = np.array([pos.get(int(f), -1) for f in cfr])
    W_full = np.full((len(fr), len(names)), np.nan)
    conf_full = np.zeros(len(fr))
    W_full[sel[sel >= 0]] = W[sel >= 0]
    conf_full[sel[sel >= 0]] = np.asarray(clip.confidence, dtype=np.float64)[sel >= 0]
    mp_names = [str(n) for n in pe["mp_blend_names"]]
    B = pe["mp_blendshapes"][fr].astype(np.float64)
    ex = fc_ok & mp_ok & (conf_full > 0) & np.isfinite(W_full).all(axis=1) & np.isfinite(B).all(axis=1)
    if ex.sum() < 10:
        raise ValueError(f"{name}: fewer than 10 frames with both facecore's and MediaPipe's expression weights")
    rs = []
    for cname in arkit.NAMES:
        a = W_full[ex, names.index(cname)] if cname in names else np.zeros(int(ex.sum()))
        b = B[ex, mp_names.index(cname)] if cname in mp_names else np.full(int(ex.sum()), np.nan)
        r = pearson(a, b)
        ch = {"name": cname, "r": r, "fc_median": float(np.median(a)), "mp_median": float(np.median(b)),
              "fc_std": float(a.std()), "mp_std": float(b.std()), "mp_p95": float(np.percentile(b, 95)),
              "slope": slope(a, b)}
        ch["idle"] = ch["mp_p95"] < IDLE_MP
        ch["idle_ok"] = (ch["fc_median"] < IDLE_FC) if ch["idle"] else None
        res.channels.append(ch)
        if np.isfinite(r):
            rs.append(r)
    chan = {c["name"]: c for c in res.channels}
    for cname, tgt in (("jawOpen", 0.85), ("eyeBlinkLeft", 0.7), ("eyeBlinkRight", 0.7)):
        c = chan[cname]
        res.rows.append(Row(name, f"r_{cname}", f"arkit: {cname} r", c["r"], f">= {tgt}",
                            bool(np.isfinite(c["r"]) and c["r"] >= tgt),
                            f"med {c['fc_median']:.2f}/{c['mp_median']:.2f} std {c['fc_std']:.2f}/{c['mp_std']:.2f}"))
    for cname in ("mouthSmileLeft", "mouthSmileRight"):
        c = chan[cname]
        varies = c["mp_std"] > SMILE_VARIES_STD
        res.rows.append(Row(name, f"r_{cname}", f"arkit: {cname} r", c["r"],
                            ">= 0.7" if varies else "n/a (MP std<.05)",
                            bool(np.isfinite(c["r"]) and c["r"] >= 0.7) if varies else None,
                            f"med {c['fc_median']:.2f}/{c['mp_median']:.2f} std {c['fc_std']:.2f}/{c['mp_std']:.2f}"))
    res.rows.extend(info_rows(name, chan, BROWS))
    idle = [c for c in res.channels if c["idle"]]
    bad = [c["name"] for c in idle if not c["idle_ok"]]
    res.rows.append(Row(name, "idle", "arkit: idle channels with facecore median<0.1", len(idle) - len(bad),
                        f"== {len(idle)}", not bad, ("over: " + ", ".join(bad[:4]) + ("..." if len(bad) > 4 else ""))
                        if bad else ""))
    mr = float(np.median(rs)) if rs else float("nan")
    res.rows.append(Row(name, "median_r", f"arkit: median r ({len(rs)} channels both produce)", mr, ">= 0.5",
                        bool(mr >= 0.5)))
    for cname in ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight"):
        s = chan[cname]["slope"]
        res.rows.append(Row(name, f"slope_{cname}", f"amplitude: {cname} slope on MediaPipe", s, "0.7..1.4",
                            bool(np.isfinite(s) and 0.7 <= s <= 1.4)))

    # ---- smoothness of the six shared points
    lm_fc = np.where(fc_ok[:, None, None], track.landmarks[:, list(DLIB6)].astype(np.float64), np.nan)
    lm_mp = np.where(mp_ok[:, None, None], pe["mp_landmarks"][fr][:, list(MP6)].astype(np.float64), np.nan)
    p68 = pe["dlib_landmarks"][fr].astype(np.float64)
    p68[~pe["dlib_ok"][fr].astype(bool)] = np.nan
    lm_dl = p68[:, list(DLIB6)]
    iod = float(np.nanmedian(np.linalg.norm(p68[:, 36] - p68[:, 45], axis=-1)))
    jit = jitter_pct({"fc": lm_fc, "mp": lm_mp, "dl": lm_dl}, iod)
    res.rows.append(Row(name, "jitter", "smooth: corner 2nd diff (% eye dist)", jit["fc"],
                        f"<= {1.2 * jit['mp']:.3f}", jit["fc"] <= 1.2 * jit["mp"],
                        f"MediaPipe {jit['mp']:.3f}, dlib {jit['dl']:.3f}", "%", "MediaPipe", jit["mp"]))

    # ---- onset lag
    blink_fc = np.full(len(fr), np.nan)
    lid_fc = np.full(len(fr), np.nan)
    if "eyeBlinkLeft" in names:
        blink_fc = 0.5 * (W_full[:, names.index("eyeBlinkLeft")] + W_full[:, names.index("eyeBlinkRight")])
        blink_fc[~(fc_ok & (conf_full > 0))] = np.nan
        lid_fc = blink_fc - 0.5 * (W_full[:, names.index("eyeWideLeft")] + W_full[:, names.index("eyeWideRight")]) \
            if "eyeWideLeft" in names else blink_fc
    blink_mp = 0.5 * (B[:, mp_names.index("eyeBlinkLeft")] + B[:, mp_names.index("eyeBlinkRight")])
    blink_mp[~mp_ok] = np.nan
    ear = -eye_aspect_ratio(p68)
    lag_rows = []
    for label, ref, sig, sign, pname in (
            ("head turn (yaw) vs MediaPipe", e_mp[:, 1], e_fc[:, 1], 0, "mp"),
            ("head turn (yaw) vs dlib+PnP", e_dl[:, 1], e_fc[:, 1], 0, "dl"),
            ("blink onset vs MediaPipe", blink_mp, blink_fc, 1, "mp"),
            ("lid closure onset vs dlib EAR", ear, lid_fc, 1, "dl")):
        v, lags = onset_lags(ref, sig, sign=sign)
        key = ("lag_yaw_" if "yaw" in label else "lag_blink_") + pname
        lag_rows.append(Row(name, key, f"lag: {label} (frames)", v, "<= 1",
                            bool(np.isfinite(v) and v <= 1.0) if lags else None,
                            f"{len(lags)} onsets: " + " ".join(f"{x:+.1f}" for x in lags), "frames"))
    res.rows.extend(lag_rows)
    jp = {k: [float(np.nanmedian(np.abs(np.diff(E[:, a], 2)))) for a in range(3)]
          for k, E in (("fc", e_fc), ("mp", e_mp), ("dl", e_dl))}
    res.rows.append(Row(name, "pose_jitter", "smooth: pose 2nd diff p/y/r (deg, info)", float(np.mean(jp["fc"])),
                        "", None, "fc " + "/".join(f"{x:.2f}" for x in jp["fc"]) + " MP " +
                        "/".join(f"{x:.2f}" for x in jp["mp"]) + " dlib " + "/".join(f"{x:.2f}" for x in jp["dl"])))

    # the peers' own cost, process CPU time per frame (as measured when their output was cached)
    for key, label in (("mp_cpu_s", "MediaPipe Face Landmarker"), ("dlib_cpu_s", "dlib HOG + 68 points"),
                       ("pnp_cpu_s", "cv2.solvePnP SQPNP+ITERATIVE")):
        res.rows.append(Row(name, f"cpu_{key[:-6]}", f"peer cost: {label} (CPU ms/frame)",
                            float(1e3 * np.median(pe[key])), "", None, "", "ms/frame"))

    def col(mat_names, mat, n, ok):
        if n not in mat_names:
            return np.full(len(fr), np.nan)
        v = mat[:, mat_names.index(n)].copy()
        v[~ok] = np.nan
        return v

    fc_exp_ok = fc_ok & (conf_full > 0)
    res.curves = {"frame": fr, "euler": {"facecore": e_fc, "MediaPipe": e_mp, "dlib+PnP": e_dl},
                  "arkit": {n: {"facecore": col(names, W_full, n, fc_exp_ok), "MediaPipe": col(mp_names, B, n, mp_ok)}
                            for n in ("eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft", "mouthSmileRight",
                                      "jawOpen", "browInnerUp")},
                  "ear": -ear}
    return res


def info_rows(clip_name: str, chan: dict, names) -> list:
    """Information rows (no target) for the ARKit channels ``names``: facecore's r vs MediaPipe's blendshape
    (``r_<name>``) with both medians and spreads as detail; ``chan``: {name: channel dict of :func:`evaluate`}."""
    rows = []
    for cname in names:
        c = chan[cname]
        rows.append(Row(clip_name, f"r_{cname}", f"arkit: {cname} r (info)", c["r"], "", None,
                        f"med {c['fc_median']:.2f}/{c['mp_median']:.2f} std {c['fc_std']:.2f}/{c['mp_std']:.2f}",
                        "r"))
    return rows


# ---------------------------------------------------------------------------------------------- output
def table(results: list) -> str:
    lines = [f"{'clip':9s} {'figure':52s} {'value':>9s}  {'target':14s} {'':4s}  peers / detail", "-" * 120]
    for cr in results:
        lines += [r.fmt() for r in cr.rows]
        lines.append("")
    return "\n".join(lines)


def channel_table(cr: ClipResult) -> str:
    lines = [f"{cr.name}: ARKit vs MediaPipe, all 52 channels (r, median fc/MP, std fc/MP, slope, idle rule)"]
    for c in cr.channels:
        idle = "" if not c["idle"] else (" idle ok" if c["idle_ok"] else " IDLE FAIL")
        r = "   n/a" if not np.isfinite(c["r"]) else f"{c['r']:+.3f}"
        s = "  n/a" if not np.isfinite(c["slope"]) else f"{c['slope']:+.2f}"
        lines.append(f"  {c['name']:20s} r {r}  med {c['fc_median']:.3f}/{c['mp_median']:.3f}  "
                     f"std {c['fc_std']:.3f}/{c['mp_std']:.3f}  slope {s}{idle}")
    return "\n".join(lines)


def save_figure(fig, path) -> Path:
    """Lay out ``fig``, write it to ``path`` (PNG, parent folders made), close it; returns the path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path


def plot(results: list, path: str | Path) -> Path:
    """One row per clip: pitch, yaw, roll of the three trackers; blinks, smiles, jaw of facecore vs MediaPipe."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig, axes = plt.subplots(n, 6, figsize=(30, 3.6 * n), squeeze=False)
    colors = {"facecore": "tab:red", "MediaPipe": "tab:blue", "dlib+PnP": "tab:green"}
    for i, cr in enumerate(results):
        c = cr.curves
        t = c["frame"]
        for k, ax_name in enumerate(("pitch (+down)", "yaw", "roll")):
            ax = axes[i, k]
            for who, E in c["euler"].items():
                ax.plot(t, E[:, k], lw=0.8, color=colors[who], label=who)
            ax.set_title(f"{cr.name}: {ax_name} (deg)")
        for k, (a, b) in enumerate((("eyeBlinkLeft", "eyeBlinkRight"), ("mouthSmileLeft", "mouthSmileRight"),
                                    ("jawOpen", "browInnerUp"))):
            ax = axes[i, 3 + k]
            for nm, ls in ((a, "-"), (b, ":")):
                for who, v in c["arkit"][nm].items():
                    ax.plot(t, v, ls, lw=0.8, color=colors[who], label=f"{who} {nm}")
            ax.set_ylim(-0.05, 1.05)
            ax.set_title(f"{cr.name}: {a} (-) / {b} (:)")
        for ax in axes[i]:
            ax.legend(fontsize=6, loc="upper right")
            ax.grid(alpha=0.3)
    return save_figure(fig, path)


def chain_main(prog: str, description: str, chain, argv=None, clips=CLIPS) -> int:
    """The command line of a per-clip diagnostic (``bench/*_chain.py``): ``--clips`` comma-separated sample names or
    videos (default ``clips``), ``chain(name)`` -> text printed per clip; a clip that cannot be read or evaluated
    (an unknown sample name included) -> ``prog: message`` on stderr and exit 2."""
    import argparse

    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--clips", default=",".join(clips), help="comma-separated sample names or videos (%(default)s)")
    a = ap.parse_args(argv)
    try:
        for name in [c for c in a.clips.split(",") if c]:
            print(chain(name), flush=True)
    except (RuntimeError, ValueError, OSError, KeyError) as exc:
        print(f"{prog}: {exc.args[0] if isinstance(exc, KeyError) and exc.args else exc}", file=sys.stderr)
        return 2
    return 0


def run(clips=CLIPS, tracks: dict | None = None, faps: dict | None = None, cache_tracks: bool = True,
        log=None) -> list:
    """Evaluate ``clips`` (sample names or video paths). ``tracks`` / ``faps``: {clip: path} overrides (an
    experimental TRACK.npz, a FAP clip or ARKit document) instead of tracking with the current facecore."""
    from facecore.track.trackfile import Track

    tracks = tracks or {}
    faps = faps or {}
    out = []
    for name in clips:
        path = clip_path(name)
        if log:
            log(f"{name}: peers")
        pe = peers(path)
        if name in tracks:
            tr = Track.load(tracks[name])
        else:
            if log:
                log(f"{name}: facecore track")
            tr = track_clip(path, cache=cache_tracks)
        if log:
            log(f"{name}: facecore fap --arkit")
        clip = fap_clip(tr, faps.get(name))
        out.append(evaluate(name, tr, clip, pe))
    return out

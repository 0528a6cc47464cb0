"""Can the clip itself fix the head pitch? Bundle adjustment of the rigid landmarks' 3D layout (issue 12 item 2).

A diagnostic command (not a ``bench/run.py`` module; needs the cached peers and tracks of ``bench/fidelity.py``)::

    .venv/bin/python bench/pitch_sfm.py [--clips cap12,cap13,carphone] [--renders 201,202,203] [--brows] [--check]
                                        [--sigma-mm 4] [--plot out/pitch_sfm/pitch_sfm.png]

Per clip, from facecore's own track (``fidelity.track_clip``, the defaults) and facecore's own landmark cascade
re-run in the box of the tracked landmarks on every usable frame (as the tracker does while tracking):

* ``S`` (N, 3) mm, head frame: where the rigid points (eye corners 36/39/42/45, nose 27-35, optionally the brows
  17-26) sit on this performer, and per frame the pose ``R_i, T_i`` (``X_cam = R_i S + T_i``), are fitted jointly to
  the located points (reprojection error in px, soft-L1 with ``F_SCALE_PX``), starting at the track's poses and the
  model's layout ``M`` (the track's identity at zero expression), with the prior ``|S_j - M_j| / sigma_mm``. A
  common rotation, translation and scale of ``S`` (with the inverse on every pose) leaves the image unchanged:
  only the prior sets that gauge, i.e. ``S`` ends up aligned to ``M`` in 3D (least squares over the points), not
  through each frame's 2D projection as the tracker's per-frame fit aligns ``M``. The yaw parallax of the head
  turns is what fixes each point's depth.
* Figures against MediaPipe (``fidelity.pose_agreement``, the frames facecore, MediaPipe and dlib all trust; peers
  for measuring only, nothing is fitted to them): ``track`` = the tracked pose as is; ``pnp M`` = per-frame PnP of
  ``M`` on the same located points (what the layout alone gives); ``BA`` = the adjusted per-frame poses;
  ``track*G`` = the track composed with the clip's constant head-frame rotation ``G`` (chordal mean of
  ``R_track^T R_BA``: the tilt the adjustment found, from the clip alone).
* ``--check``: how well the clip fixes that tilt: G's pitch on each half of the clip and with other priors, and on
  synthetic points (the recovered ``S`` projected at the adjusted poses with 0.7 px noise, started at ``M``: the
  pitch error of the recovered poses to the ideal, ``S`` aligned onto ``M``).
* Renders (``--renders``, ``groundtruth.rendered_clips``, cached Cycles clips, truth known): the same on facecore's
  tracker run over the rendered clip; figures are the error to the true rotation (median / p95 deg, pitch bias =
  median of tracked - true pitch), and how far ``M`` and ``S`` sit from the rendered identity's own landmark
  vertices (rms mm after a similarity alignment, and that alignment's tilt); ``BA truth`` = the adjustment on the
  rendered mesh's own projected landmarks (``clip.lm2d``) instead of the cascade's.
* The plot: pitch curves of MediaPipe, the track, BA and track*G per clip, and ``M`` vs ``S`` in side view.

Angles in degrees, pitch + = head down. Exit status 2 for a bad clip name or missing peers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from facecore.transfer.geometry import umeyama as similarity  # s, Q, t with s Q A + t ~ B

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fidelity  # noqa: E402

EYE_CORNERS = [36, 39, 42, 45]
NOSE = list(range(27, 36))
BROWS = list(range(17, 27))
F_SCALE_PX = 2.0
RC_N = 96  # frames of a rendered clip (as tests/test_track_rendered.py)


def _rodrigues_stack(w):
    th = np.linalg.norm(w, axis=1)[:, None, None]
    K = np.zeros((len(w), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    ths = np.maximum(th, 1e-12)
    a = np.where(th > 1e-9, np.sin(ths) / ths, 1.0)
    b = np.where(th > 1e-9, (1 - np.cos(ths)) / ths ** 2, 0.5)
    return np.eye(3)[None] + a * K + b * K @ K


def bundle_adjust(uv, ok, R0, T0, M, focal, cx, cy, sigma_px=1.5, sigma_mm=4.0, max_nfev=60):
    """Joint fit of the layout ``S`` (N, 3) mm and poses. ``uv`` (F, N, 2) px, ``ok`` (F, N) bool, ``R0`` (F, 3, 3),
    ``T0`` (F, 3) mm start poses, ``M`` (N, 3) mm prior layout. Returns ``(S, R (F,3,3), T (F,3), rms_px)``."""
    F, N = ok.shape
    fi, pj = np.nonzero(ok)
    obs = uv[fi, pj]

    def unpack(x):
        w = x[:3 * F].reshape(F, 3)
        T = x[3 * F:6 * F].reshape(F, 3)
        S = M + x[6 * F:].reshape(N, 3)
        return _rodrigues_stack(w) @ R0, T, S

    def resid(x):
        R, T, S = unpack(x)
        Xc = np.einsum("kab,kb->ka", R[fi], S[pj]) + T[fi]
        p = np.stack([focal * Xc[:, 0] / Xc[:, 2] + cx, focal * Xc[:, 1] / Xc[:, 2] + cy], 1)
        r = ((p - obs) / sigma_px).ravel()
        return np.concatenate([r, (x[6 * F:] / sigma_mm)])

    n_par = 6 * F + 3 * N
    J = lil_matrix((2 * len(fi) + 3 * N, n_par), dtype=np.int8)
    rows = np.arange(len(fi))
    for r2 in (2 * rows, 2 * rows + 1):
        for c in range(3):
            J[r2, 3 * fi + c] = 1
            J[r2, 3 * F + 3 * fi + c] = 1
            J[r2, 6 * F + 3 * pj + c] = 1
    for c in range(3 * N):
        J[2 * len(fi) + c, 6 * F + c] = 1
    x0 = np.concatenate([np.zeros(3 * F), T0.ravel(), np.zeros(3 * N)])
    sol = least_squares(resid, x0, jac_sparsity=J.tocsr(), loss="soft_l1", f_scale=F_SCALE_PX / sigma_px,
                        x_scale="jac", max_nfev=max_nfev, method="trf", tr_solver="lsmr")
    R, T, S = unpack(sol.x)
    rr = sol.fun[:2 * len(fi)].reshape(-1, 2) * sigma_px
    return S, R, T, float(np.sqrt(np.mean(np.sum(rr ** 2, 1))))


def pnp_layout(X, uv, ok, R0, T0, focal, cx, cy):
    """Per-frame PnP of layout ``X`` (N, 3) on ``uv`` (F, N, 2), refined from the start poses (ITERATIVE)."""
    import cv2

    K = np.array([[focal, 0, cx], [0, focal, cy], [0, 0, 1.0]])
    R = np.array(R0, copy=True)
    for i in range(len(uv)):
        m = ok[i]
        if m.sum() < 6:
            continue
        rv = cv2.Rodrigues(R0[i])[0]
        _, rv, tv = cv2.solvePnP(X[m].astype(np.float64), uv[i, m].astype(np.float64), K, None, rvec=rv,
                                 tvec=T0[i].reshape(3, 1).astype(np.float64).copy(), useExtrinsicGuess=True,
                                 flags=cv2.SOLVEPNP_ITERATIVE)
        R[i] = cv2.Rodrigues(rv)[0]
    return R


def chordal_mean(Rs):
    return fidelity.orthonormal(np.sum(Rs, axis=0))


def model_layout(identity, rows):
    """(len(rows), 3) mm: the model's landmark points ``rows`` (>= 17) at ``identity``, zero expression."""
    from facecore import model as hm
    from facecore.track.deformable import DeformableModel, SurfacePoints

    dm = DeformableModel.from_head_model(hm.load(resolution="tracking"))
    V = dm.neutral(np.asarray(identity, float))
    r = np.asarray(rows)
    return SurfacePoints(dm.lm_tri[r], dm.lm_bary[r]).eval(V)


def locate_all(frames_iter, boxes_from):
    """The cascade's 68 points per frame (F, 68, 2), run from its mean shape in the box of ``boxes_from[i]``."""
    from facecore.landmarks import ShapePredictor

    sp = ShapePredictor.load()
    out = []
    for img, shape in zip(frames_iter, boxes_from):
        g = img if img.ndim == 2 else img.mean(2).astype(np.uint8)
        if not np.isfinite(shape).all():
            out.append(np.full((68, 2), np.nan))
            continue
        out.append(np.asarray(sp.predict(g, sp.box_from_shape(shape), mode="subpixel"), float))
    return np.array(out)


def layout_rows(L, rows):
    """Height / depth (% outer eye-corner distance) of the nose points and outer brows vs the eye-corner centroid."""
    idx = {r: k for k, r in enumerate(rows)}
    ec = np.mean([L[idx[r]] for r in EYE_CORNERS], axis=0)
    iod = np.linalg.norm(L[idx[45]] - L[idx[36]])
    show = [r for r in (27, 30, 33, 17, 26) if r in idx]
    return " ".join(f"{r}:{100 * (L[idx[r]][1] - ec[1]) / iod:+.1f}/{100 * (L[idx[r]][2] - ec[2]) / iod:+.1f}"
                    for r in show)


def run_fit(uv68, usable, R0, T0, identity, focal, cx, cy, rows, sigma_mm, step=1):
    M = model_layout(identity, rows)
    sel = np.flatnonzero(usable)[::step]
    uv = uv68[sel][:, rows]
    ok = np.isfinite(uv).all(axis=2)
    S, R_ba, T_ba, rms = bundle_adjust(uv, ok, R0[sel], T0[sel], M, focal, cx, cy, sigma_mm=sigma_mm)
    R_pnpM = pnp_layout(M, uv, ok, R0[sel], T0[sel], focal, cx, cy)
    G = chordal_mean(np.einsum("fji,fjk->fik", R0[sel], R_ba))
    return dict(sel=sel, M=M, S=S, R_ba=R_ba, R_pnpM=R_pnpM, G=G, rms=rms)


def _agree(H_ref, H):
    a = fidelity.pose_agreement(H_ref, H)
    e, er = fidelity.euler(H), fidelity.euler(H_ref)
    return a["offset_deg"], a["after_deg"], fidelity.pearson(e[:, 0], er[:, 0]), float(np.median(e[:, 0]))


def real_clip(name, rows, sigma_mm, step, check=False):
    from facecore.track.pose import quat_to_matrix
    from facecore.video import Video

    path = fidelity.clip_path(name)
    pe = fidelity.peers(path)
    tr = fidelity.track_clip(path)
    fr = np.asarray(tr.frame)
    usable = tr.usable(fidelity.MIN_CONFIDENCE)
    R0 = np.array([quat_to_matrix(q) if u else np.eye(3) for q, u in zip(tr.quaternion, usable)])
    T0 = np.where(usable[:, None], tr.translation, 0.0)
    cx, cy = tr.principal_point if tr.principal_point else ((tr.width - 1) / 2.0, (tr.height - 1) / 2.0)
    cache = fidelity.REPO / "out" / "pitch_sfm" / f"{path.stem}-{fidelity.source_hash()}-lm.npy"
    if cache.exists():
        uv68 = np.load(cache)
    else:
        with Video(path) as v:
            imgs = (f.gray() for f in v.frames(0))
            uv68 = locate_all(imgs, [tr.landmarks[i] if usable[i] else np.full((68, 2), np.nan)
                                     for i in range(len(fr))])
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.save(cache, uv68)
    res = run_fit(uv68, usable, R0, T0, tr.identity, tr.focal_px, cx, cy, rows, sigma_mm, step)
    sel = res["sel"]
    f = fr[sel]
    mp_ok = pe["mp_ok"][f].astype(bool)
    dl_ok = pe["dlib_ok"][f].astype(bool) & np.isfinite(pe["pnp_H"][f]).all(axis=(1, 2))
    both = mp_ok & dl_ok
    H_mp = fidelity.orthonormal(pe["mp_matrix"][f][:, :3, :3])[both]
    C = fidelity.C_FLIP
    yaw = fidelity.euler(C @ R0[sel])[:, 1]
    out = {"clip": name, "frames": int(both.sum()), "yaw_p5_p95": (float(np.percentile(yaw, 5)),
                                                                   float(np.percentile(yaw, 95))),
           "rms_px": res["rms"]}
    # G is a head-frame rotation; its pitch part read in the same Euler convention via C G C
    out["G_pyr"] = fidelity.euler((C @ res["G"] @ C)[None])[0]
    variants = {"track": C @ R0[sel], "pnp M": C @ res["R_pnpM"], "BA": C @ res["R_ba"],
                "track*G": C @ R0[sel] @ res["G"], "dlib+PnP": pe["pnp_H"][f]}
    out["rows"] = {k: _agree(H_mp, H[both]) for k, H in variants.items()}
    out["mp_pitch"] = float(np.median(fidelity.euler(H_mp)[:, 0]))
    out["layout"] = (layout_rows(res["M"], rows), layout_rows(res["S"], rows))
    out["curves"] = dict(frames=f[both], mp=fidelity.euler(H_mp)[:, 0],
                         **{k: fidelity.euler(variants[k][both])[:, 0] for k in ("track", "BA", "track*G")})
    out["M"], out["S"] = res["M"], res["S"]
    if check:
        out["check"] = gauge_checks(uv68, usable, R0, T0, tr.identity, tr.focal_px, cx, cy, rows, sigma_mm, res)
    return out


def gauge_checks(uv68, usable, R0, T0, identity, focal, cx, cy, rows, sigma_mm, res):
    """How well the clip fixes the tilt: the BA's head-frame rotation G (pitch part, deg) on each half of the
    clip and for other priors, and on synthetic points (the recovered layout S projected at the BA poses with
    0.7 px noise, start at M): the pitch error of the recovered rotations to the ideal (S aligned onto M)."""
    C = fidelity.C_FLIP
    pitch = lambda G: float(fidelity.euler((C @ G @ C)[None])[0, 0])  # noqa: E731
    sel = np.flatnonzero(usable)
    halves = []
    for part in (sel[:len(sel) // 2], sel[len(sel) // 2:]):
        u = np.zeros_like(usable)
        u[part] = True
        halves.append(pitch(run_fit(uv68, u, R0, T0, identity, focal, cx, cy, rows, sigma_mm)["G"]))
    priors = {s: pitch(run_fit(uv68, usable, R0, T0, identity, focal, cx, cy, rows, s)["G"])
              for s in (2.0, 8.0, 16.0)}
    rng = np.random.default_rng(0)
    S, Rb = res["S"], res["R_ba"]
    Tb = T0[res["sel"]]
    # exact projection of S at the BA poses (translations from the BA's own fit are close to the track's)
    Xc = np.einsum("fab,nb->fna", Rb, S) + Tb[:, None]
    uv = np.stack([focal * Xc[..., 0] / Xc[..., 2] + cx, focal * Xc[..., 1] / Xc[..., 2] + cy], -1)
    uv = uv + rng.normal(0, 0.7, uv.shape)
    ok = np.ones(uv.shape[:2], bool)
    S2, R2, _, _ = bundle_adjust(uv, ok, R0[res["sel"]], Tb, res["M"], focal, cx, cy, sigma_mm=sigma_mm)
    s, Q, t = similarity(S, res["M"])  # the ideal: S aligned onto M, poses R_b Q^T
    ideal = np.einsum("fab,cb->fac", Rb, Q)
    d = np.array([pitch(a.T @ b) for a, b in zip(ideal, R2)])
    R2m = pnp_layout(res["M"], uv, ok, R0[res["sel"]], Tb, focal, cx, cy)
    dm = np.array([pitch(a.T @ b) for a, b in zip(ideal, R2m)])
    return dict(halves=halves, priors=priors, synth_ba=float(np.median(d)), synth_pnpM=float(np.median(dm)))


def render_clip(seed, rows, sigma_mm):
    from facecore.track.pose import euler_to_matrix, quat_to_matrix
    from facecore.track.tracker import Tracker, TrackerConfig
    from groundtruth import rendered_clips as RC

    rot, arkit = RC.motion(RC_N, seed)
    clip = RC.render_clip(seed, rot, arkit, renderer="cycles", identity="heldout")
    tk = Tracker(RC.SIZE[0], RC.SIZE[1], config=TrackerConfig(focal_px=clip.focal_px))
    res = [tk.process(im, index=i, time=i / 24.0) for i, im in enumerate(clip.images)]
    usable = np.array([r.status in ("ok", "reinit") and r.confidence >= 0.35 for r in res])
    R0 = np.array([quat_to_matrix(r.quaternion) if u else np.eye(3) for r, u in zip(res, usable)])
    T0 = np.array([r.translation if u else np.zeros(3) for r, u in zip(res, usable)])
    lms = np.array([r.landmarks for r in res])
    uv68 = locate_all(iter(clip.images), [lms[i] if usable[i] else np.full((68, 2), np.nan) for i in range(len(res))])
    cam_cx, cam_cy = (RC.SIZE[0] - 1) / 2.0, (RC.SIZE[1] - 1) / 2.0
    fit = run_fit(uv68, usable, R0, T0, tk.identity, clip.focal_px, cam_cx, cam_cy, rows,
                  sigma_mm)
    sel = fit["sel"]
    Rt = np.array([euler_to_matrix(e) for e in clip.rot_deg[sel]])
    out = {"clip": f"render {seed}", "frames": len(sel), "rms_px": fit["rms"]}
    # the performer's true layout at the model's landmark vertices, and where M and S sit against it
    from facecore import model as hm

    L = hm.load().landmarks_3d(RC.identity_vertices(seed, "heldout"))[rows]
    C = fidelity.C_FLIP
    for k, X in (("M", fit["M"]), ("S", fit["S"])):
        s, Q, t = similarity(L, X)
        out[f"vs_truth_{k}"] = (float(np.sqrt(np.mean(np.sum((s * L @ Q.T + t - X) ** 2, 1)))),
                                float(fidelity.euler((C @ Q @ C)[None])[0, 0]))
    from facecore.track.pose import matrix_to_euler

    # the same adjustment on the rendered mesh's own projected landmarks (no detector): what the method gives when
    # the 2D points are exactly the model vertices
    fit_t = run_fit(np.asarray(clip.lm2d, float), usable, R0, T0, tk.identity, clip.focal_px, cam_cx, cam_cy,
                    rows, sigma_mm)
    for k, R in (("track", R0[sel]), ("pnp M", fit["R_pnpM"]), ("BA", fit["R_ba"]), ("track*G", R0[sel] @ fit["G"]),
                 ("BA truth", fit_t["R_ba"])):
        err = fidelity.geodesic_deg(np.einsum("fji,fjk->fik", Rt, R))
        dp = np.array([matrix_to_euler(a)[0] for a in R]) - clip.rot_deg[sel, 0]
        out[k] = (float(np.median(err)), float(np.percentile(err, 95)), float(np.median(dp)))
    return out


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(13, 3.4 * len(results)), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for ax, r in zip(axes, results):
        c = r["curves"]
        for k, st in (("mp", "k-"), ("track", "r-"), ("BA", "b-"), ("track*G", "g-")):
            ax[0].plot(c["frames"], c[k], st, lw=0.8, label=k)
        ax[0].set_title(f"{r['clip']}: pitch (deg, + = down)")
        ax[0].legend(fontsize=7)
        M, S = r["M"], r["S"]
        ax[1].plot(M[:, 2], M[:, 1], "ro", ms=4, label="model M")
        ax[1].plot(S[:, 2], S[:, 1], "b+", ms=7, label="recovered S")
        for a, b in zip(M, S):
            ax[1].plot([a[2], b[2]], [a[1], b[1]], "c-", lw=0.6)
        ax[1].set_aspect("equal")
        ax[1].set_xlabel("z (mm, ahead)")
        ax[1].set_ylabel("y (mm, up)")
        ax[1].set_title("side view")
        ax[1].legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", default="cap12,cap13,carphone")
    ap.add_argument("--renders", default="")
    ap.add_argument("--brows", action="store_true", help="include the brows 17-26 in the rigid set")
    ap.add_argument("--rows", default="", help="the rigid set instead, e.g. 36,39,42,45,30-35 (each must be >= 17 "
                    "and hold the four eye corners)")
    ap.add_argument("--sigma-mm", type=float, default=4.0)
    ap.add_argument("--check", action="store_true", help="gauge checks: halves, priors, synthetic points")
    ap.add_argument("--step", type=int, default=1)
    ap.add_argument("--plot", default=str(fidelity.REPO / "out" / "pitch_sfm" / "pitch_sfm.png"))
    a = ap.parse_args(argv)
    rows = EYE_CORNERS + NOSE + (BROWS if a.brows else [])
    if a.rows:
        rows = []
        for part in a.rows.split(","):
            lo, _, hi = part.partition("-")
            rows += list(range(int(lo), int(hi or lo) + 1))
        if min(rows) < 17 or not set(EYE_CORNERS) <= set(rows):
            print("pitch_sfm: --rows must be landmarks >= 17 including 36, 39, 42, 45", file=sys.stderr)
            return 2
    results = []
    try:
        for name in [c for c in a.clips.split(",") if c]:
            r = real_clip(name, rows, a.sigma_mm, a.step, a.check)
            results.append(r)
            print(f"{name}: {r['frames']} frames, yaw p5..p95 {r['yaw_p5_p95'][0]:+.1f}..{r['yaw_p5_p95'][1]:+.1f}, "
                  f"BA rms {r['rms_px']:.2f} px, G p/y/r {'/'.join(f'{x:+.2f}' for x in r['G_pyr'])}, "
                  f"MP median pitch {r['mp_pitch']:+.2f}")
            for k, (off, aft, rp, mp) in r["rows"].items():
                print(f"   {k:9s} offset {off:6.2f}  after {aft:5.2f}  pitch r {rp:.3f}  median pitch {mp:+6.2f}")
            print(f"   layout M  {r['layout'][0]}\n   layout S  {r['layout'][1]}")
            if "check" in r:
                c = r["check"]
                print(f"   G pitch on halves {c['halves'][0]:+.2f} / {c['halves'][1]:+.2f}; with sigma_mm "
                      + ", ".join(f"{k:g}: {v:+.2f}" for k, v in c["priors"].items())
                      + f"; synthetic (S at the BA poses, 0.7 px): median pitch error to the ideal BA "
                      f"{c['synth_ba']:+.2f}, PnP of M {c['synth_pnpM']:+.2f}")
        for s in [int(x) for x in a.renders.split(",") if x]:
            r = render_clip(s, rows, a.sigma_mm)
            print(f"{r['clip']}: {r['frames']} frames, BA rms {r['rms_px']:.2f} px; true layout (model vertices of "
                  f"the rendered identity) aligned onto M: rms {r['vs_truth_M'][0]:.2f} mm, tilt "
                  f"{r['vs_truth_M'][1]:+.2f} deg; onto S: rms {r['vs_truth_S'][0]:.2f} mm, tilt "
                  f"{r['vs_truth_S'][1]:+.2f} deg")
            for k in ("track", "pnp M", "BA", "track*G", "BA truth"):
                md, p95, bias = r[k]
                print(f"   {k:9s} median {md:5.2f}  p95 {p95:5.2f}  pitch bias {bias:+.2f}")
    except (RuntimeError, ValueError, FileNotFoundError, KeyError) as e:
        print(f"pitch_sfm: {e.args[0] if isinstance(e, KeyError) else e}", file=sys.stderr)
        return 2
    if results and a.plot:
        print("plot:", plot(results, a.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Tracker benchmarks: speed against MediaPipe with a per-stage breakdown, and the ablation without silhouettes /
interest points.

Speed (issue 17: as many frames per CPU-second as MediaPipe Face Landmarker): frames per CPU-second of facecore
and of MediaPipe Face Landmarker (VIDEO mode, one face, blendshapes and matrix on; run by
``bench/peers/mp_speed.py`` in the peers environment ``.venv-peers``) on the first frames of cap12 at its own
400x300 and resized to 640x480, measured in the same run, round-robin (facecore, MediaPipe, next size) for
``SPEED_REPEATS`` rounds; medians over the rounds. CPU time is the process CPU time over the frame calls only
(frames decoded and resized beforehand for both; all threads; less sensitive to the other processes on the
machine than the wall clock). facecore runs as ``facecore track`` runs it: OpenCV and OpenBLAS on one thread.
Also carphone (176x144, facecore only), the wall-clock fps, 640x480 once more with OpenCV's default thread count,
and the per-stage breakdown in ms/frame (``FrameResult.timings``: interest = LK of the previous frame and
key-frames, ransac, landmarks = ERT cascade seeded from the projected model, silhouette, fit, corners = new
interest points; ``other`` = the rest of ``Tracker.process``: shape, results, bookkeeping). Ablation on carphone
(and cap12 unless --quick): share of frames with confidence >= 0.35, lost frames, landmark agreement with
per-frame detection (median inter-ocular NME) and frame-to-frame landmark jitter against per-frame detection's.
Rendered ground truth: head rotation error on the demo clip (``facecore/data/demo/performer.mp4``, known pose,
render focal length) against per-frame landmarks + PnP.
"""

from __future__ import annotations

import time

import cv2
import numpy as np


def _frames(ctx, name, n, size=None):
    from facecore import video

    out = []
    with video.open(ctx.sample(name)) as clip:
        for _, f in zip(range(n), clip):
            im = f.image
            if size is not None:
                im = cv2.resize(im, size, interpolation=cv2.INTER_LINEAR)
            out.append(im)
    return out


SPEED_REPEATS = 3
SPEED_FRAMES = 300
STAGES = ("interest", "ransac", "landmarks", "silhouette", "fit", "corners")


def _run(frames, config=None, cv_threads=1):
    """Track ``frames`` with a fresh tracker: (results, wall seconds, CPU seconds, stage seconds summed).

    ``cv_threads``: OpenCV threads during the clip, 1 as ``facecore track`` runs it (``track_video``), None = leave
    OpenCV's default."""
    import contextlib

    from facecore.threads import opencv_threads
    from facecore.track.tracker import Tracker

    h, w = frames[0].shape[:2]
    tr = Tracker(w, h, config=config)
    res, stages = [], {}
    with opencv_threads(cv_threads) if cv_threads else contextlib.nullcontext():
        t0, c0 = time.perf_counter(), time.process_time()
        for i, im in enumerate(frames):
            r = tr.process(im, index=i)
            for k, v in r.timings.items():
                stages[k] = stages.get(k, 0.0) + v
            res.append(r)
        sec, cpu = time.perf_counter() - t0, time.process_time() - c0
    return res, sec, cpu, stages


PEERS_PY = ".venv-peers/bin/python"


def _mediapipe_cpu(clip_path, n, size):
    """MediaPipe's (CPU seconds, wall seconds, frames with a face) on the first ``n`` frames of ``clip_path``
    resized to ``size`` (None: as decoded), one fresh landmarker (``bench/peers/mp_speed.py`` in ``.venv-peers``);
    None when the peers environment is missing."""
    import json
    import os
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    py = root / PEERS_PY
    if not py.exists():
        return None
    cmd = [str(py), str(root / "bench" / "peers" / "mp_speed.py"), str(clip_path), "--frames", str(n)]
    if size is not None:
        cmd += ["--size", str(size[0]), str(size[1])]
    env = dict(os.environ, GLOG_minloglevel="2", TF_CPP_MIN_LOG_LEVEL="2")
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"mp_speed.py {clip_path}: exit {r.returncode}: {tail}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if out["frames"] != n:
        raise RuntimeError(f"mp_speed.py {clip_path}: {out['frames']} frames, expected {n}")
    return out["cpu_s"][0], out["wall_s"][0], out["faces"]


def _load():
    import os

    try:
        return "load average %.1f %.1f %.1f" % os.getloadavg()
    except OSError:
        return "load average unknown"


def _speed_rows(clips, repeats):
    """Per clip ``(label, frames, peer)`` (``peer``: ``(clip path, size)`` to time MediaPipe on the same frames, or
    None): facecore's and MediaPipe's frames per CPU-second, wall fps, CPU ms/frame and per-stage ms/frame, medians
    over ``repeats`` round-robin rounds."""
    import statistics

    import cv2

    default_threads = cv2.getNumThreads()
    runs = {label: [] for label, _, _ in clips}
    mp_runs = {label: [] for label, _, _ in clips}
    last = clips[-1]
    runs_default = []
    loads = []
    for _ in range(repeats):
        for label, fr, peer in clips:
            _, sec, cpu, stages = _run(fr)
            runs[label].append((sec, cpu, stages))
            if peer is not None:
                m = _mediapipe_cpu(peer[0], len(fr), peer[1])
                if m is not None:
                    mp_runs[label].append(m)
        # the largest size once more with OpenCV's default thread count, for comparison
        runs_default.append(len(last[1]) / _run(last[1], cv_threads=None)[1])
        loads.append(_load())
    med = statistics.median
    rows = []
    for label, fr, peer in clips:
        n = len(fr)
        cps = [n / cpu for _, cpu, _ in runs[label]]
        if peer is not None:
            mp = mp_runs[label]
            fig = {"figure": f"track frames per CPU-second {label}", "value": med(cps), "unit": "frames/CPU-s",
                   "note": f"median of {repeats} rounds of the first {n} frames (facecore min {min(cps):.1f}, max "
                           f"{max(cps):.1f}); one process each, process CPU time over the frame calls; "
                           f"facecore with OpenCV/OpenBLAS on 1 thread; target: facecore >= MediaPipe; "
                           f"{'; '.join(loads)}"}
            if mp:
                mcps = [n / c for c, _, _ in mp]
                fig.update(peer="MediaPipe Face Landmarker (VIDEO mode)", peer_value=med(mcps))
                fig["note"] += (f"; MediaPipe min {min(mcps):.1f}, max {max(mcps):.1f}, face on "
                                f"{min(f for _, _, f in mp)}/{n} frames")
            else:
                fig["note"] += f"; MediaPipe not measured ({PEERS_PY} missing: make peers)"
            rows.append(fig)
        fps = [n / sec for sec, _, _ in runs[label]]
        rows.append({"figure": f"track fps {label}", "value": med(fps), "unit": "frames/s", "peer": "target",
                     "peer_value": 30.0, "note": f"wall clock, median of {repeats} runs of {n} frames (min "
                                                  f"{min(fps):.1f}, max {max(fps):.1f}), one process, OpenCV on "
                                                  f"1 thread as in facecore track, shared 2-core machine"})
        if label == last[0]:
            rows.append({"figure": f"track fps {label}, OpenCV default threads", "value": med(runs_default),
                         "unit": "frames/s", "note": f"cv2.getNumThreads() = {default_threads}, median of "
                                                      f"{repeats} runs"})
        rows.append({"figure": f"track CPU {label}", "value": med([1000 * cpu / n for _, cpu, _ in runs[label]]),
                     "unit": "ms/frame", "note": "process CPU time (all threads), median over the runs"})
        stage_ms = {}
        for _, _, st in runs[label]:
            named = sum(v for k, v in st.items() if k != "total")
            st = dict(st, other=st.get("total", named) - named)
            for k, v in st.items():
                stage_ms.setdefault(k, []).append(1000 * v / n)
        order = [k for k in STAGES if k in stage_ms] + sorted(set(stage_ms) - set(STAGES) - {"other", "total"})
        for k in order + ["other", "total"]:
            if k in stage_ms:
                rows.append({"figure": f"track stage {k} {label}", "value": med(stage_ms[k]), "unit": "ms/frame"})
    return rows


def _baseline(frames):
    from facecore.landmarks import ShapePredictor
    from facecore.landmarks.detect import FaceDetector

    det, sp = FaceDetector(), ShapePredictor.load()
    out = []
    for im in frames:
        d = det.detect(im)
        out.append(sp.predict(im, max(d, key=lambda x: x.width).box, mode="subpixel") if d else None)
    return out


def run(ctx):
    from facecore.track.tracker import TrackerConfig

    n = 60 if ctx.quick else SPEED_FRAMES
    cap12 = ctx.sample("cap12")
    clips = [("carphone 176x144", _frames(ctx, "carphone", n), None),
             ("cap12 400x300", _frames(ctx, "cap12", n), (cap12, None)),
             ("cap12 640x480", _frames(ctx, "cap12", n, (640, 480)), (cap12, (640, 480)))]
    rows = _speed_rows(clips, 1 if ctx.quick else SPEED_REPEATS)
    abl_clips = clips[:1] if ctx.quick else clips[:2]
    for label, fr, _ in abl_clips:
        base = _baseline(fr)
        for name, cfg in (("full", TrackerConfig()), ("no silhouette", TrackerConfig(use_silhouette=False)),
                          ("no interest points", TrackerConfig(use_interest=False))):
            res = _run(fr, cfg)[0]
            conf = np.array([r.confidence for r in res])
            lost = sum(r.status == "lost" for r in res)
            nme = [np.linalg.norm(r.landmarks - b, axis=1).mean() / np.linalg.norm(b[36] - b[45])
                   for r, b in zip(res, base) if b is not None and r.status in ("ok", "reinit")]
            rows.append({"figure": f"ablation {name} {label}: confidence>=0.35", "value": 100 * float((conf >= 0.35).mean()),
                         "unit": "%"})
            rows.append({"figure": f"ablation {name} {label}: lost frames", "value": int(lost), "unit": "frames"})
            if nme:
                rows.append({"figure": f"ablation {name} {label}: NME vs detection", "value": 100 * float(np.median(nme)),
                             "unit": "% IOD"})
            # frame-to-frame landmark motion (median over consecutive usable frames), per-frame detection as peer
            jt = [np.linalg.norm(res[i + 1].landmarks - res[i].landmarks, axis=1).mean()
                  / np.linalg.norm(base[i][36] - base[i][45]) for i in range(len(res) - 1)
                  if base[i] is not None and base[i + 1] is not None
                  and res[i].status in ("ok", "reinit") and res[i + 1].status in ("ok", "reinit")]
            jd = [np.linalg.norm(base[i + 1] - base[i], axis=1).mean() / np.linalg.norm(base[i][36] - base[i][45])
                  for i in range(len(res) - 1) if base[i] is not None and base[i + 1] is not None
                  and res[i].status in ("ok", "reinit") and res[i + 1].status in ("ok", "reinit")]
            if jt:
                rows.append({"figure": f"ablation {name} {label}: landmark jitter", "value": 100 * float(np.median(jt)),
                             "unit": "% IOD/frame", "peer": "per-frame detection",
                             "peer_value": 100 * float(np.median(jd))})
    rows += _rendered_truth()
    return rows


def _rendered_truth():
    """Rotation error of the tracker and of per-frame landmarks + PnP on the demo clip (rendered, known pose)."""
    import json
    from pathlib import Path

    import sys

    from facecore import video

    root = Path(__file__).resolve().parent.parent
    if str(root) not in sys.path:  # groundtruth/ is a top-level package of the repository, not installed
        sys.path.insert(0, str(root))
    from groundtruth.rendered_clips import Clip, pnp_baseline, rotation_errors, track_clip

    demo = root / "facecore" / "data" / "demo"
    truth = json.loads((demo / "performer.json").read_text())
    with video.open(demo / "performer.mp4") as cl:
        images = [f.image for f in cl.frames(0, None)]
    n = min(len(images), len(truth["rotation_deg"]))
    clip = Clip(images[:n], float(truth["focal_px"]), np.asarray(truth["rotation_deg"], float)[:n], {}, 7)
    est, _, _ = track_clip(clip)
    base = pnp_baseline(clip)
    e, eb = rotation_errors(est, clip.rot_deg), rotation_errors(base, clip.rot_deg)
    rows = [{"figure": "demo clip rotation error median", "value": float(np.nanmedian(e)), "unit": "deg",
             "peer": "per-frame landmarks + PnP", "peer_value": float(np.nanmedian(eb)), "note": "target < 2"},
            {"figure": "demo clip rotation error p95", "value": float(np.nanpercentile(e, 95)), "unit": "deg",
             "peer": "per-frame landmarks + PnP", "peer_value": float(np.nanpercentile(eb, 95)), "note": "target < 5"}]
    for k, axis in enumerate(("pitch", "yaw", "roll")):
        d = est[:, k] - clip.rot_deg[:, k]
        db = base[:, k] - clip.rot_deg[:, k]
        rows.append({"figure": f"demo clip {axis} MAE", "value": float(np.nanmean(np.abs(d))), "unit": "deg",
                     "peer": "per-frame landmarks + PnP", "peer_value": float(np.nanmean(np.abs(db))),
                     "note": f"mean signed error {np.nanmean(d):+.2f} deg"})
    return rows


def speed(ctx, frames: int | None = None, repeats: int | None = None):
    """Only the speed figures of ``run`` (cap12 at 400x300 and 640x480 with MediaPipe, carphone)."""
    n = frames or (60 if ctx.quick else SPEED_FRAMES)
    cap12 = ctx.sample("cap12")
    clips = [("carphone 176x144", _frames(ctx, "carphone", n), None),
             ("cap12 400x300", _frames(ctx, "cap12", n), (cap12, None)),
             ("cap12 640x480", _frames(ctx, "cap12", n, (640, 480)), (cap12, (640, 480)))]
    return _speed_rows(clips, repeats or (1 if ctx.quick else SPEED_REPEATS))


if __name__ == "__main__":  # the speed figures alone: python bench/bench_track.py [--frames N] [--repeats R]
    import argparse
    import sys
    import tempfile
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from run import Context

    ap = argparse.ArgumentParser(description="bench_track speed figures only (facecore vs MediaPipe)")
    ap.add_argument("--frames", type=int, default=SPEED_FRAMES)
    ap.add_argument("--repeats", type=int, default=SPEED_REPEATS)
    a = ap.parse_args()
    for r in speed(Context(False, Path(tempfile.mkdtemp())), a.frames, a.repeats):
        peer = f"  [{r['peer']}: {r['peer_value']:.1f}, ratio {r['value'] / r['peer_value']:.2f}]" if "peer_value" in r else ""
        print(f"{r['figure']:<52} {r['value']:8.2f} {r['unit']}{peer}")
        if "MediaPipe" in r.get("peer", ""):
            print("    " + r["note"])

"""Tracker benchmarks: speed with a per-stage breakdown, and the ablation without silhouettes / interest points.

Speed (issue 5, target >= 30 fps at 640x480): frames per second on carphone (176x144) and on cap12 resized to
320x240 and 640x480, one process, OpenCV on one thread as ``facecore track`` runs it (and 640x480 once more with
OpenCV's default thread count), each clip tracked ``SPEED_REPEATS`` times round-robin (the machine is shared:
medians over the repeats), with the per-stage breakdown in ms/frame (``FrameResult.timings``: interest = LK of the
previous frame and key-frames, ransac, landmarks = ERT cascade seeded from the projected model, silhouette,
fit, corners = new interest points; ``other`` = the rest of ``Tracker.process``: shape, results, bookkeeping) and
the process CPU time per frame (less sensitive to other processes than the wall clock; the note gives the load
average). Ablation on carphone (and cap12 unless --quick): share of frames with confidence >= 0.35,
lost frames, landmark agreement with per-frame detection (median inter-ocular NME) and frame-to-frame landmark
jitter against per-frame detection's. Rendered ground truth: head rotation error on the demo clip
(``facecore/data/demo/performer.mp4``, known pose, render focal length) against per-frame landmarks + PnP.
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
STAGES = ("interest", "ransac", "landmarks", "silhouette", "fit", "corners")


def _run(frames, config=None, cv_threads=1):
    """Track ``frames`` with a fresh tracker: (results, wall seconds, CPU seconds, stage seconds summed).

    ``cv_threads``: OpenCV threads during the clip, 1 as ``facecore track`` runs it (``track_video``), None = leave
    OpenCV's default."""
    import contextlib

    from facecore.track.blas import opencv_threads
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


def _speed_rows(clips, repeats):
    """fps (median over ``repeats`` round-robin runs), CPU ms/frame and per-stage ms/frame of each clip."""
    import os
    import statistics

    import cv2

    default_threads = cv2.getNumThreads()
    runs = {label: [] for label, _ in clips}
    last = clips[-1]
    runs_default = []
    for _ in range(repeats):
        for label, fr in clips:
            _, sec, cpu, stages = _run(fr)
            runs[label].append((sec, cpu, stages))
        # the largest size once more with OpenCV's default thread count, for comparison
        runs_default.append(len(last[1]) / _run(last[1], cv_threads=None)[1])
    try:
        load = "load average %.1f %.1f %.1f" % os.getloadavg()
    except OSError:
        load = "load average unknown"
    rows = []
    for label, fr in clips:
        n = len(fr)
        med = lambda xs: statistics.median(xs)
        fps = [n / sec for sec, _, _ in runs[label]]
        rows.append({"figure": f"track fps {label}", "value": med(fps), "unit": "frames/s", "peer": "target",
                     "peer_value": 30.0, "note": f"median of {repeats} runs of {n} frames (min {min(fps):.1f}, max "
                                                  f"{max(fps):.1f}), one process, OpenCV on 1 thread as in "
                                                  f"facecore track, shared 2-core machine, {load}"})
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

    n = 60 if ctx.quick else 300
    clips = [("carphone 176x144", _frames(ctx, "carphone", n)),
             ("cap12 320x240", _frames(ctx, "cap12", n, (320, 240))),
             ("cap12 640x480", _frames(ctx, "cap12", n, (640, 480)))]
    rows = _speed_rows(clips, 1 if ctx.quick else SPEED_REPEATS)
    abl_clips = clips[:1] if ctx.quick else clips[:2]
    for label, fr in abl_clips:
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
    if str(root) not in sys.path:  # fdt/ is a top-level package of the repository, not installed
        sys.path.insert(0, str(root))
    from fdt.calibrate_clips import Clip, pnp_baseline, rotation_errors, track_clip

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

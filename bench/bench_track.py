"""Tracker benchmarks: speed with a per-stage breakdown, and the ablation without silhouettes / interest points.

Speed: frames per second on carphone (176x144) and cap12 (400x300), and on cap12 resized to 320x240 and
640x480, one process. Ablation on carphone (and cap12 unless --quick): share of frames with confidence >= 0.35,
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


def _run(frames, config=None):
    from facecore.track.tracker import Tracker

    h, w = frames[0].shape[:2]
    tr = Tracker(w, h, config=config)
    res, stages = [], {}
    t0 = time.perf_counter()
    for i, im in enumerate(frames):
        r = tr.process(im, index=i)
        for k, v in r.timings.items():
            stages[k] = stages.get(k, 0.0) + v
        res.append(r)
    return res, time.perf_counter() - t0, stages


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

    rows = []
    n = 60 if ctx.quick else 200
    clips = [("carphone 176x144", _frames(ctx, "carphone", n)),
             ("cap12 320x240", _frames(ctx, "cap12", n, (320, 240))),
             ("cap12 640x480", _frames(ctx, "cap12", n, (640, 480)))]
    for label, fr in clips:
        res, sec, stages = _run(fr)
        rows.append({"figure": f"track fps {label}", "value": len(fr) / sec, "unit": "frames/s", "peer": "target",
                     "peer_value": 30.0, "note": f"{len(fr)} frames, one process, shared machine"})
        for k, v in sorted(stages.items()):
            if k != "total":
                rows.append({"figure": f"track stage {k} {label}", "value": 1000 * v / len(fr), "unit": "ms/frame"})
    abl_clips = clips[:1] if ctx.quick else clips[:2]
    for label, fr in abl_clips:
        base = _baseline(fr)
        for name, cfg in (("full", TrackerConfig()), ("no silhouette", TrackerConfig(use_silhouette=False)),
                          ("no interest points", TrackerConfig(use_interest=False))):
            res, _, _ = _run(fr, cfg)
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

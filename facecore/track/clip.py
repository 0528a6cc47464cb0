"""Track a whole video file into a ``Track`` (TRACK.npz), optionally writing an overlay video.

The tracker streams (constant memory); only the per-frame output arrays grow with the clip.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import facecore

from .blas import opencv_threads
from .trackfile import STATUS_CODES, Track
from .tracker import Tracker, TrackerConfig


def results_to_track(results, video: str, fps: float, width: int, height: int, tracker: Tracker,
                     meta: dict | None = None) -> Track:
    """Assemble ``FrameResult``s (in frame order) into a ``Track``."""
    n = len(results)
    k_exp = tracker.model.k_exp
    cam = tracker.camera

    def arr(name, shape, dtype):
        out = np.empty((n,) + shape, dtype)
        for i, r in enumerate(results):
            out[i] = getattr(r, name)
        return out

    return Track(
        video=str(video), fps=float(fps), width=int(width), height=int(height), focal_px=float(cam.focal_px),
        frame=np.array([r.index for r in results], np.int64), time=np.array([r.time for r in results], np.float64),
        status=np.array([STATUS_CODES[r.status] for r in results], np.int8),
        confidence=np.array([r.confidence for r in results], np.float32),
        quaternion=arr("quaternion", (4,), np.float64), rotation_deg=arr("rotation_deg", (3,), np.float64),
        translation=arr("translation", (3,), np.float64), expression=arr("expression", (k_exp,), np.float32),
        identity=np.asarray(tracker.identity, np.float32), landmarks=arr("landmarks", (68, 2), np.float32),
        expression_names=list(tracker.model.exp_names),
        principal_point=(float(cam.cx), float(cam.cy)),
        n_semantic=np.array([r.n_semantic for r in results], np.int32),
        n_silhouette=np.array([r.n_silhouette for r in results], np.int32),
        n_interest=np.array([r.n_interest for r in results], np.int32),
        model_version=tracker.model.version, meta={"camera": cam.describe(), "facecore_version": facecore.__version__, **(meta or {})},
    )


def track_video(path, *, start: int = 0, end: int | None = None, config: TrackerConfig | None = None,
                overlay: str | Path | None = None, progress=None, tracker: Tracker | None = None) -> Track:
    """Track frames ``[start, end)`` of the video at ``path``. ``progress(done, total)`` is called per frame."""
    from facecore import video as fvideo

    from . import overlay as ov

    cfg = config or TrackerConfig()
    if overlay is not None:
        cfg.debug = True
    results = []
    stage = {}
    t0 = time.perf_counter()
    with fvideo.open(path) as clip, opencv_threads(1):
        n_total = clip.frame_count
        stop = n_total if end is None else min(end, n_total) if n_total else end
        if start < 0 or (stop is not None and stop <= start):
            raise ValueError(f"{path}: empty frame range [{start}, {stop})")
        tr = tracker or Tracker(clip.width, clip.height, config=cfg)
        writer = None
        if overlay is not None:
            Path(overlay).parent.mkdir(parents=True, exist_ok=True)
            writer = fvideo.writer(str(overlay), fps=clip.fps, size=clip.size)
        try:
            total = (stop - start) if stop else None
            for fr in clip.frames(start, stop):
                r = tr.process(fr)
                for k, v in r.timings.items():
                    stage[k] = stage.get(k, 0.0) + v
                if writer is not None:
                    writer.write(ov.draw(fr.image, r, tr.model.triangles))
                r.debug = {}
                results.append(r)
                if progress:
                    progress(len(results), total)
        finally:
            if writer is not None:
                writer.close()
        fps = clip.fps
        size = clip.size
    if not results:
        raise ValueError(f"{path}: no frames in [{start}, {stop})")
    wall = time.perf_counter() - t0
    meta = {"seconds": round(wall, 3), "stage_seconds": {k: round(v, 4) for k, v in stage.items()},
            "config": {"use_silhouette": cfg.use_silhouette, "use_interest": cfg.use_interest,
                       "use_keyframes": cfg.use_keyframes, "T_rho": cfg.fit.T_rho, "unit_mm": cfg.fit.unit_mm}}
    return results_to_track(results, str(path), fps, size[0], size[1], tr, meta)

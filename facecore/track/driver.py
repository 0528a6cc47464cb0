"""Track a whole video file into a ``Track`` (TRACK.npz), optionally writing an overlay video.

Memory does not grow with the clip: the tracker streams, and of each ``FrameResult`` only the values the
``Track`` stores are handed to a ``trackfile.TrackWriter``, which spools them to disk in fixed-size chunks and
assembles the TRACK.npz at the end (``track_to_file``; ``track_video`` loads the result back for short clips).

The track's header records what it was made from (``Track.meta``): ``video_sha256`` (the video's bytes),
``settings`` (``tracker_settings``: frame range and the full ``TrackerConfig``), ``facecore_version`` and the
head model version, so a cached track can be checked before it is reused (``Track.made_from``).

Several faces: the tracker runs the detector only to (re)initialise, so while it tracks the driver runs it
itself every ``DETECT_EVERY`` frames (``bench/bench_faces.py`` prints the cost). The first time it sees more
than one face, ``warn`` is called once with the frame number; ``meta["faces"]`` records how many, where, the
boxes seen that first time and which of them is followed (``trackfile.FOLLOWED_FACE``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np

import facecore

from ..threads import opencv_threads
from .trackfile import FOLLOWED_FACE, STATUS_CODES, Track, TrackSummary, TrackWriter
from .tracker import Tracker, TrackerConfig


def tracker_settings(config: TrackerConfig, start: int = 0, end: int | None = None,
                     fps: float | None = None) -> dict:
    """The settings a track depends on, as plain JSON values (what ``meta["settings"]`` holds)."""
    cfg = dataclasses.asdict(config)
    cfg.pop("debug", None)  # overlays only; the track is the same
    return json.loads(json.dumps({"start": int(start), "end": None if end is None else int(end),
                                  "fps": None if fps is None else float(fps), "config": cfg}))


def frame_values(r) -> dict:
    """The values one ``FrameResult`` contributes to the track's per-frame arrays (``trackfile.columns``)."""
    return {"frame": r.index, "time": r.time, "status": STATUS_CODES[r.status], "confidence": r.confidence,
            "quaternion": r.quaternion, "rotation_deg": r.rotation_deg, "translation": r.translation,
            "expression": r.expression, "landmarks": r.landmarks, "n_semantic": r.n_semantic,
            "n_silhouette": r.n_silhouette, "n_interest": r.n_interest, "gaze": r.gaze,
            "gaze_confidence": r.gaze_confidence}


def _header(video, fps, width, height, tracker: Tracker) -> dict:
    cam = tracker.camera
    return {"video": str(video), "fps": float(fps), "width": int(width), "height": int(height),
            "focal_px": float(cam.focal_px), "principal_point": (float(cam.cx), float(cam.cy)),
            "expression_names": list(tracker.model.exp_names), "model_version": tracker.model.version}


def _meta(tracker: Tracker, meta: dict | None) -> dict:
    return {"camera": tracker.camera.describe(), "facecore_version": facecore.__version__, **(meta or {})}


# frames between the driver's own detections while the tracker tracks: a face that comes into view is noticed
# within about a second of 25-30 fps video, at a small fraction of the per-frame cost
DETECT_EVERY = 25


def _landmark_box(landmarks) -> list[float] | None:
    """The box (left, top, right, bottom) px of the finite landmarks, or None."""
    lm = np.asarray(landmarks, float).reshape(-1, 2)
    lm = lm[np.isfinite(lm).all(axis=1)]
    if not len(lm):
        return None
    return [round(float(v), 1) for v in (*lm.min(axis=0), *lm.max(axis=0))]


def _inside(box, point) -> bool:
    return box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3]


class _Faces:
    """How many faces the detector saw, per frame where it ran, summarised as it goes (``meta["faces"]``)."""

    def __init__(self, warn=None):
        self.max = self.several = 0
        self.frames: list[int] = []
        self.first: dict | None = None
        self.warn = warn

    def add(self, frame: int, n: int, boxes=None, followed=None) -> None:
        self.max = max(self.max, int(n))
        if n > 1:
            self.several += 1
            if len(self.frames) < 20:
                self.frames.append(int(frame))
            if self.first is None:
                self.first = {"boxes": [[round(float(v), 1) for v in b[:4]] for b in (boxes or [])],
                              "followed_box": followed}
                if self.warn is not None:
                    self.warn(f"{n} faces in view at frame {frame}: following {FOLLOWED_FACE}"
                              + (f" (landmarks in {followed})" if followed else ""))

    def check(self, frame: int, image, detector, landmarks, seen: int = 0) -> None:
        """Run ``detector`` on a frame with landmarks: the followed face (the box of ``landmarks``) plus each
        detection whose centre lies outside it. ``seen``: faces the tracker's own detection found in this frame
        (then the detector runs again only to record the boxes the first time there are several)."""
        own = _landmark_box(landmarks)
        if seen and (seen < 2 or self.first is not None or own is None):
            self.add(frame, seen)
            return
        if own is None:
            return
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        boxes = [np.asarray(b, float).ravel()[:4] for b in detector(gray)]
        others = [b for b in boxes if not _inside(own, ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2))]
        self.add(frame, max(seen, 1 + len(others)), boxes=[own, *others], followed=own)

    def summary(self) -> dict | None:
        if not self.several:
            return None
        return {"max_in_view": self.max, "frames_with_several": self.several, "first_frame": self.frames[0],
                "frames": self.frames, "followed": FOLLOWED_FACE, "detect_every": DETECT_EVERY, **self.first}


def track_to_file(path, output, *, start: int = 0, end: int | None = None, config: TrackerConfig | None = None,
                  overlay: str | Path | None = None, progress=None, tracker: Tracker | None = None,
                  fps: float | None = None, warn=None) -> TrackSummary:
    """Track frames ``[start, end)`` of the video at ``path`` into the TRACK.npz ``output``; returns its summary.

    Each frame's values go to a ``TrackWriter`` (spooled to disk in chunks), so memory does not grow with the
    clip; ``output`` appears (atomically) only when the whole clip is tracked. ``progress(done, total)`` is
    called per frame. ``fps`` overrides the container's frame rate (frames/s); without it a container with no
    plausible frame rate raises ``VideoError`` naming the file. ``overlay`` is written through a temporary file
    beside it and renamed into place at the end. ``warn(message)`` is called once, the first time the detector
    sees several faces (the message names the frame)."""
    from facecore import paths
    from facecore import video as fvideo

    from . import overlay as ov

    cfg = config or TrackerConfig()
    settings = tracker_settings(cfg, start, end, fps)
    if overlay is not None:
        cfg = dataclasses.replace(cfg, debug=True)
    if fps is not None and not fvideo.plausible_fps(fps):
        raise ValueError(f"--fps {fps}: must be within {fvideo.FPS_MIN:g}..{fvideo.FPS_MAX:g} frames per second")
    stage = {}
    faces = _Faces(warn)
    since_detect = 0
    t0 = time.perf_counter()
    with fvideo.open(path) as clip, opencv_threads(1), \
            (paths.atomic_output(overlay) if overlay is not None else contextlib.nullcontext()) as overlay_tmp:
        digest = paths.sha256_file(path)
        rate = float(fps) if fps is not None else clip.require_fps()
        n_total = clip.frame_count
        stop = n_total if end is None else min(end, n_total) if n_total else end
        if start < 0 or (stop is not None and stop <= start):
            raise ValueError(f"{path}: empty frame range [{start}, {stop})")
        tr = tracker or Tracker(clip.width, clip.height, config=cfg)
        writer = None
        if overlay_tmp is not None:
            writer = fvideo.writer(str(overlay_tmp), fps=rate, size=clip.size)
        try:
            with TrackWriter(output, **_header(path, rate, clip.width, clip.height, tr)) as out:
                total = (stop - start) if stop else None
                for fr in clip.frames(start, stop):
                    if fps is not None:
                        fr = fvideo.Frame(fr.index, fr.index / rate, fr.image)
                    r = tr.process(fr)
                    for k, v in r.timings.items():
                        stage[k] = stage.get(k, 0.0) + v
                    if writer is not None:
                        writer.write(ov.draw(fr.image, r, tr.model.triangles))
                    out.append(frame_values(r))
                    since_detect += 1
                    if r.faces_detected:  # the tracker ran the detector ((re)initialisation, recovery)
                        faces.check(r.index, fr.image, tr.detector, r.landmarks, seen=r.faces_detected)
                        since_detect = 0
                    elif r.status in ("ok", "low_confidence") and since_detect >= DETECT_EVERY:
                        faces.check(r.index, fr.image, tr.detector, r.landmarks)
                        since_detect = 0
                    del r, fr
                    if progress:
                        progress(out.n_frames, total)
                if not out.n_frames:
                    raise ValueError(f"{path}: no frames in [{start}, {stop})")
                meta = {"seconds": round(time.perf_counter() - t0, 3),
                        "stage_seconds": {k: round(v, 4) for k, v in stage.items()},
                        "video_sha256": digest, "settings": settings}
                if faces.summary() is not None:
                    meta["faces"] = faces.summary()
                return out.close(np.asarray(tr.identity, np.float32), _meta(tr, meta))
        finally:
            if writer is not None:
                writer.close()


def track_video(path, *, start: int = 0, end: int | None = None, config: TrackerConfig | None = None,
                overlay: str | Path | None = None, progress=None, tracker: Tracker | None = None,
                fps: float | None = None) -> Track:
    """``track_to_file`` into a temporary file, loaded back as a ``Track`` (in memory: for short clips and tests;
    ``facecore track`` writes with ``track_to_file``)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="facecore-track-") as tmp:
        out = track_to_file(path, Path(tmp) / "track.npz", start=start, end=end, config=config, overlay=overlay,
                            progress=progress, tracker=tracker, fps=fps)
        return Track.load(out.path)

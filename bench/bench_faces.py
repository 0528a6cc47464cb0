"""Several faces in view: what the clip driver's extra detection costs (``facecore.track.driver.DETECT_EVERY``).

While the tracker tracks, ``track_to_file`` runs the tracker's face detector itself every ``DETECT_EVERY``
frames to notice a face that comes into view. Per sample clip:

* one detection, ms (median over frames spread over the clip), and that cost spread over ``DETECT_EVERY``
  frames, ms/frame, with as peer the tracker's own time per frame on the same clip (``track_video`` over the
  first frames, measured in the same run);
* the detections (one every ``DETECT_EVERY`` frames over the whole clip) that return more than one box: an
  upper bound on false "several faces" warnings on these one-face clips (the driver also ignores a box centred
  inside the followed face).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

CLIPS = ("carphone", "cap13", "cap12")


def run(ctx):
    from facecore import video
    from facecore.track.driver import DETECT_EVERY, track_video
    from facecore.track.tracker import _default_detector

    det = _default_detector()
    n_track = 15 if ctx.quick else 40
    out = []
    for name in CLIPS:
        path = ctx.sample(name)
        with video.open(path) as v:
            grays = [cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY) for i, f in enumerate(v) if i % DETECT_EVERY == 0]
            size = v.size
        several = sum(len(det(g)) > 1 for g in grays)
        picks = grays[:: max(1, len(grays) // 9)]
        ms = 1e3 * float(np.median([ctx.timeit(lambda g=g: det(g), repeat=3) for g in picks]))
        t0 = time.perf_counter()
        tr = track_video(path, end=n_track)
        per_frame = 1e3 * (time.perf_counter() - t0) / tr.n_frames
        out.append({"figure": f"{name} {size[0]}x{size[1]}: detection every {DETECT_EVERY} frames, spread per frame",
                    "value": round(ms / DETECT_EVERY, 3), "unit": "ms/frame",
                    "peer": f"tracking ({n_track} frames, track_video wall time)", "peer_value": round(per_frame, 2),
                    "note": f"one detection {ms:.1f} ms (median of {len(picks)} frames)"})
        out.append({"figure": f"{name}: detections with more than one box (one-face clip)", "value": several,
                    "unit": "detections", "peer": "detections run", "peer_value": len(grays)})
    return out

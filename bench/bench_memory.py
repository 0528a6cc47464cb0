"""Memory over a long clip: resident memory of ``facecore.track.driver.track_to_file`` (what ``facecore track``
runs) streaming 20,000 frames into a TRACK.npz.

The clip is carphone's 120 frames played forwards and backwards (so the motion stays continuous) and written
once to a temporary MJPG file of 20,000 frames (2,000 with ``--quick``); ``track_to_file`` tracks all of it while
its progress callback samples the resident set size (``/proc/self/statm``) every 250 frames.

Figures:
* RSS growth after the warm-up (the first 1,000 frames: identity, landmark offsets, key-frame pool, lazy
  imports) to the end, MB (target: within 5 MB over 20,000 frames), with as peer what the track's arrays
  would add if they were kept in memory (bytes per frame of ``trackfile.columns`` x frames after the warm-up);
* the growth per frame, bytes (least-squares slope over the samples after the warm-up), with as peer the
  bytes per frame that keeping every ``FrameResult`` costs (``tracemalloc`` over 200 frames held in a list);
* the TRACK.npz written, bytes per frame, and the time ``TrackWriter.close`` takes to assemble it.
"""

from __future__ import annotations

import gc
import os
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

WARMUP = 1000
EVERY = 250


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _write_clip(src, out: Path, n: int):
    from facecore import video

    with video.open(src) as v:
        imgs = [f.image for f in v]
        fps = v.fps
    seq = imgs + imgs[-2:0:-1]
    with video.writer(out, fps=fps, size=(imgs[0].shape[1], imgs[0].shape[0]), fourcc="MJPG") as w:
        for i in range(n):
            w.write(seq[i % len(seq)])
    return imgs


def _frame_result_bytes(imgs, n: int = 200) -> float:
    """Bytes per frame that holding the tracker's ``FrameResult`` objects costs (the old ``track_video``)."""
    from facecore.track.tracker import Tracker

    tr = Tracker(imgs[0].shape[1], imgs[0].shape[0])
    for i in range(5):
        tr.process(imgs[i], index=i)
    gc.collect()
    tracemalloc.start()
    try:
        kept = []
        base = None
        for i in range(5, 5 + n):
            r = tr.process(imgs[i % len(imgs)], index=i)
            r.debug = {}
            kept.append(r)
            if base is None:
                gc.collect()
                base = tracemalloc.get_traced_memory()[0]
        gc.collect()
        held = tracemalloc.get_traced_memory()[0]
        del kept
        gc.collect()
        freed = held - tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    return freed / (n - 1)


def run(ctx):
    from facecore.track.driver import track_to_file
    from facecore.track.trackfile import Track, columns
    from facecore.track.tracker import TrackerConfig

    n = 2000 if ctx.quick else 20000
    warm = min(WARMUP, n // 4)
    samples = []
    closing = {}

    def progress(done, total):
        if done % EVERY == 0 or done == warm:
            gc.collect()
            samples.append((done, _rss_mb()))
            if done % 2000 == 0:
                ctx.log(f"{done}/{total} frames, RSS {samples[-1][1]:.1f} MB")
        if done == total:
            closing["t0"] = time.perf_counter()

    with tempfile.TemporaryDirectory() as tmp:
        clip = Path(tmp) / "long.avi"
        imgs = _write_clip(ctx.sample("carphone"), clip, n)
        summary = track_to_file(clip, Path(tmp) / "long.npz", config=TrackerConfig(), progress=progress)
        close_s = time.perf_counter() - closing["t0"]
        file_bytes = summary.path.stat().st_size
        n_exp = len(Track.load(summary.path).expression_names)
    per_frame = sum(np.dtype(dt).itemsize * int(np.prod(shape, dtype=np.int64))
                    for shape, dt in columns(n_exp).values())
    s = np.array([(d, m) for d, m in samples if d >= warm], dtype=np.float64)
    grown = s[-1, 1] - s[0, 1]
    in_memory = (s[-1, 0] - s[0, 0]) * per_frame / 2**20
    slope = np.polyfit(s[:, 0], s[:, 1], 1)[0] * 2**20 if len(s) > 2 else float("nan")
    peer = _frame_result_bytes(imgs)
    note = (f"carphone 176x144 ping-pong, {n} frames, {100 * summary.usable_fraction:.0f} % usable, RSS sampled "
            f"every {EVERY} frames after a {warm}-frame warm-up")
    return [
        {"figure": f"track_to_file RSS growth after warm-up ({n} frames; target <= 5 MB)", "value": round(grown, 2),
         "unit": "MB", "note": note, "peer": f"the track's arrays kept in memory ({per_frame} B/frame)",
         "peer_value": round(in_memory, 2)},
        {"figure": "RSS growth per frame", "value": round(slope, 1), "unit": "bytes/frame",
         "peer": "holding every FrameResult", "peer_value": round(peer, 1)},
        {"figure": "TRACK.npz size", "value": round(file_bytes / summary.n_frames, 1), "unit": "bytes/frame",
         "note": "compressed"},
        {"figure": "assembling the TRACK.npz from the spool", "value": round(close_s, 2), "unit": "s",
         "note": f"{summary.n_frames} frames"},
    ]

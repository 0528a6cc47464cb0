"""Video decoding speed: facecore.video versus raw cv2.VideoCapture on the same clip.

Figures (median of several full passes over the clip, in one process):
* decode ms/frame through ``facecore.video.open`` (Frame objects, index/time bookkeeping),
  peer: a bare ``cv2.VideoCapture.read`` loop on the same file;
* the same with ``.gray()`` conversion per frame, peer: read + cv2.cvtColor;
* seek + read of a random frame (ms), peer: cv2 set(CAP_PROP_POS_FRAMES) + read;
* resident-memory growth over repeated full passes (MB): streaming must not grow with clip length.
"""

from __future__ import annotations

import cv2
import numpy as np

from facecore import video


def _rss_mb() -> float:
    import os

    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _raw_pass(path, gray=False):
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    n = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if gray:
            cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        n += 1
    cap.release()
    return n


def _facecore_pass(path, gray=False):
    n = 0
    with video.open(path) as clip:
        for f in clip:
            if gray:
                f.gray()
            n += 1
    return n


def run(ctx):
    path = ctx.sample("cap12")
    n = _raw_pass(path)
    assert n == _facecore_pass(path), "facecore.video and cv2 disagree on the frame count"
    repeat = 3 if ctx.quick else 7
    rows = []
    for gray, label in ((False, "BGR"), (True, "gray")):
        t_fc = ctx.timeit(lambda: _facecore_pass(path, gray), repeat=repeat) / n
        t_cv = ctx.timeit(lambda: _raw_pass(path, gray), repeat=repeat) / n
        rows.append({
            "figure": f"decode cap12 {label} (facecore.video)",
            "value": 1e3 * t_fc, "unit": "ms/frame",
            "peer": "cv2.VideoCapture loop", "peer_value": 1e3 * t_cv,
            "note": f"{n} frames 400x300 mp4, median of {repeat} full passes",
        })

    rng = np.random.default_rng(0)
    targets = rng.integers(0, n, size=10 if ctx.quick else 30)
    with video.open(path) as clip:
        def fc_seek():
            for i in targets:
                clip.read_frame(int(i))
        t_fc = ctx.timeit(fc_seek, repeat=3) / len(targets)
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)

    def cv_seek():
        for i in targets:
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            cap.read()
    t_cv = ctx.timeit(cv_seek, repeat=3) / len(targets)
    cap.release()
    rows.append({
        "figure": "random seek+read cap12 (facecore.video)",
        "value": 1e3 * t_fc, "unit": "ms",
        "peer": "cv2 set(POS_FRAMES)+read", "peer_value": 1e3 * t_cv,
        "note": f"{len(targets)} random frames, median of 3",
    })

    passes = 2 if ctx.quick else 4
    _facecore_pass(path, gray=True)
    base = _rss_mb()
    for _ in range(passes):
        _facecore_pass(path, gray=True)
    rows.append({
        "figure": "RSS growth streaming cap12 (facecore.video)",
        "value": _rss_mb() - base, "unit": "MB",
        "note": f"{passes} more full passes ({passes * n} frames) after one warm-up pass; "
                f"all frames kept would be {passes * n * 400 * 300 * 3 / 2**20:.0f} MB",
    })
    return rows

"""Thread pinning for the library's small, many-times-repeated work (one owner for the tracker and recognition).

``single_threaded()``: OpenBLAS (the BLAS of the numpy/scipy wheels) on one thread for the duration of a ``with``
block, the previous count restored afterwards; the tracker runs each frame inside it (``facecore.track.tracker``).
Its matrices are small (a few hundred rows, < 150 columns): multi-threaded OpenBLAS spends more time synchronising
its threads than computing on them, and on a loaded machine it is several times slower (``bench/bench_track.py``
prints the per-stage times). Where OpenBLAS cannot be found (other BLAS, no ``/proc``) it does nothing.

``opencv_threads(n)``: OpenCV's thread pool at ``n`` threads for a whole clip (``facecore.track.driver`` while it
tracks, ``facecore.recognize.frames`` while it reads a clip's faces).
"""

from __future__ import annotations

import contextlib
import ctypes
import threading

_lock = threading.Lock()
_funcs = None


def _find():
    out = []
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line}
    except OSError:
        return out
    for p in sorted(paths):
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for suffix in ("64_", ""):
            get = getattr(lib, "openblas_get_num_threads" + suffix, None)
            set_ = getattr(lib, "openblas_set_num_threads" + suffix, None)
            if get is not None and set_ is not None:
                get.restype = ctypes.c_int
                set_.argtypes = [ctypes.c_int]
                out.append((get, set_))
                break
    return out


def _libs():
    global _funcs
    if _funcs is None:
        import numpy  # noqa: F401  (make sure numpy's OpenBLAS is loaded before scanning)

        _funcs = _find()
    return _funcs


@contextlib.contextmanager
def single_threaded():
    """Context manager: OpenBLAS on one thread inside the block (no-op without OpenBLAS)."""
    libs = _libs()
    if not libs:
        yield
        return
    with _lock:
        prev = [get() for get, _ in libs]
        for _, set_ in libs:
            set_(1)
    try:
        yield
    finally:
        with _lock:
            for (_, set_), n in zip(libs, prev):
                set_(max(1, n))


@contextlib.contextmanager
def opencv_threads(n: int = 1):
    """Context manager: OpenCV's thread pool at ``n`` threads inside the block, the previous count restored after.

    For a whole clip (``facecore.track.driver.track_video``), not per frame: ``cv2.setNumThreads`` tears the pool down
    and rebuilds it (per frame that cost more than it saved). The tracker's OpenCV work is on the face region (LK on
    ~100 points, corners in the face's box), where a second thread mostly waits for a core on a shared machine
    (``bench/bench_track.py`` times 640x480 once more with OpenCV's default thread count).
    """
    try:
        import cv2
    except ImportError:  # pragma: no cover - cv2 is a dependency of facecore
        yield
        return
    prev = cv2.getNumThreads()
    if prev != n:
        cv2.setNumThreads(int(n))
    try:
        yield
    finally:
        if prev != n:
            cv2.setNumThreads(prev)

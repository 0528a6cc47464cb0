"""Landmark front end: facecore's NumPy ERT predictor versus dlib-bin, Haar detection, NME.

Figures (all peers measured in the same run, same images, same boxes):

* per-face prediction time, median over faces (sample images + cap12 frames, boxes from Haar /
  video mode), two protocols:
  - "interleaved": each face predicted once by facecore then once by dlib, several passes over all
    faces; per face the median over passes (caches see a different face each call, as in a video);
  - "same face repeated": 200 calls in a row on one face (the best case for both);
  each in wall time and in process CPU time (``time.process_time``: less disturbed when other jobs
  share the 2 cores);
* per-face time of ``predict_many`` on the 3 faces of einstein.jpg (batched) vs dlib one by one,
  alternating;
* exact agreement: faces whose 68 integer points all equal dlib's;
* Haar detection time per 640x480 frame (alt2, facecore.landmarks.detect), peer: dlib's HOG
  detector (upsample 0) on the same frames;
* NME (outer-eye-corner normalisation, %) against the human .pts annotations of takeo, lenna and
  breakingbad, peer dlib on the same box (Haar box on the annotated face, else the mean-shape
  placement on the annotation, ``ShapePredictor.box_from_shape``; Haar misses Walter White);
* model loading: parse of the 100 MB .dat without cache, and the cached load.

Run alone: ``.venv/bin/python bench/bench_landmarks.py [--quick]``.
"""

from __future__ import annotations

import statistics
import time

import cv2
import numpy as np

from facecore.landmarks import ShapePredictor
from facecore.landmarks.detect import FaceDetector
from facecore.landmarks.metrics import nme


def _dlib():
    import dlib

    return dlib


def _faces(ctx, sp, detector, n_frames):
    """(image RGB, box) pairs: every Haar face of the sample images + frames of cap12."""
    from facecore import video
    from facecore.landmarks.video import VideoLandmarker

    faces = []
    for name in ("takeo", "lenna", "breakingbad", "einstein", "astronaut"):
        bgr = cv2.imread(str(ctx.sample(name)))
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        for d in detector.detect(bgr):
            faces.append((rgb, d.box))
    vl = VideoLandmarker(sp, detector)
    with video.open(ctx.sample("cap12")) as v:
        for f in v:
            if f.index >= n_frames * 5:
                break
            r = vl.process(f.image, f.index, f.time)
            if f.index % 5 == 0 and r.found:
                faces.append((np.ascontiguousarray(f.image[:, :, ::-1]), r.box))
    return faces


def _dlib_pts(dsp, img, box):
    dlib = _dlib()
    s = dsp(img, dlib.rectangle(*[int(v) for v in box]))
    return np.array([[p.x, p.y] for p in s.parts()])


def run(ctx):
    dlib = _dlib()
    rows = []
    quick = ctx.quick
    from facecore.landmarks import default_model_path

    model_path = default_model_path()

    # -- model loading -----------------------------------------------------------------------
    if not quick:
        t = time.perf_counter()
        ShapePredictor.load(model_path, cache=False)
        t_parse = time.perf_counter() - t
        rows.append({"figure": "parse shape_predictor_68 .dat (no cache)", "value": t_parse,
                     "unit": "s", "note": "99.7 MB, vectorised token chain + bulk decode"})
    sp = ShapePredictor.load(model_path)  # makes sure the cache exists
    from facecore.landmarks.dlib_format import load_model

    # a fresh ShapePredictor from the cached .npz (ShapePredictor.load would return the
    # in-process shared instance)
    t_load = ctx.timeit(lambda: ShapePredictor(load_model(model_path), model_path), repeat=3)
    t_dlib_load = ctx.timeit(lambda: dlib.shape_predictor(str(model_path)), repeat=1, warmup=0)
    rows.append({"figure": "load shape_predictor_68 (cached .npz)", "value": t_load, "unit": "s",
                 "peer": "dlib.shape_predictor(path)", "peer_value": t_dlib_load,
                 "note": "includes the SHA-256 of the .dat that keys the cache"})
    dsp = dlib.shape_predictor(str(model_path))
    detector = FaceDetector()

    # -- prediction time ---------------------------------------------------------------------
    faces = _faces(ctx, sp, detector, 20 if quick else 60)
    passes = 3 if quick else 7
    for img, box in faces:  # warm-up
        sp.predict(img, box)
        _dlib_pts(dsp, img, box)
    rect = [dlib.rectangle(*[int(v) for v in b]) for _, b in faces]
    # wall time and process CPU time (the box is shared: CPU time is less disturbed by others)
    clocks = (("wall", time.perf_counter), ("cpu", time.process_time))
    ours = {c: [[] for _ in faces] for c, _ in clocks}
    theirs = {c: [[] for _ in faces] for c, _ in clocks}
    for _ in range(passes):
        for k, (img, box) in enumerate(faces):
            for c, clk in clocks:
                t0 = clk()
                sp.predict(img, box)
                t1 = clk()
                dsp(img, rect[k])
                t2 = clk()
                ours[c][k].append(t1 - t0)
                theirs[c][k].append(t2 - t1)
    for c, _ in clocks:
        med_o = statistics.median(statistics.median(x) for x in ours[c]) * 1e3
        med_d = statistics.median(statistics.median(x) for x in theirs[c]) * 1e3
        rows.append({"figure": f"predict one face, interleaved, {c} time (facecore exact)",
                     "value": med_o, "unit": "ms/face",
                     "peer": f"dlib {dlib.__version__} shape_predictor", "peer_value": med_d,
                     "note": f"{len(faces)} faces (5 images + cap12 frames), {passes} passes, "
                             "median over faces of the per-face median"})
    img, box = faces[1]
    n_rep = 60 if quick else 200
    for c, clk in clocks:
        to, td = [], []
        for _ in range(n_rep):
            t0 = clk()
            sp.predict(img, box)
            t1 = clk()
            to.append(t1 - t0)
        for _ in range(n_rep):
            t0 = clk()
            dsp(img, rect[1])
            t1 = clk()
            td.append(t1 - t0)
        rows.append({"figure": f"predict one face, same face repeated, {c} time (facecore exact)",
                     "value": statistics.median(to) * 1e3, "unit": "ms/face",
                     "peer": "dlib shape_predictor", "peer_value": statistics.median(td) * 1e3,
                     "note": f"lenna, {n_rep} calls in a row each, median"})
    ein = np.ascontiguousarray(cv2.imread(str(ctx.sample("einstein")))[:, :, ::-1])
    eboxes = [d.box for d in detector.detect(ein[:, :, ::-1].copy())]
    if len(eboxes) >= 2:
        er = [dlib.rectangle(*b) for b in eboxes]
        tb, tdb = [], []
        for _ in range(n_rep // 2):  # interleaved, like the per-face figure above
            t0 = time.perf_counter()
            sp.predict_many(ein, eboxes)
            t1 = time.perf_counter()
            for r in er:
                dsp(ein, r)
            t2 = time.perf_counter()
            tb.append(t1 - t0)
            tdb.append(t2 - t1)
        rows.append({"figure": f"predict_many, {len(eboxes)} faces batched (facecore exact)",
                     "value": statistics.median(tb) / len(eboxes) * 1e3, "unit": "ms/face",
                     "peer": "dlib, one call per face",
                     "peer_value": statistics.median(tdb) / len(eboxes) * 1e3,
                     "note": "einstein.jpg, batch and dlib calls alternating, median"})
    same = sum(np.array_equal(sp.predict(i, b), _dlib_pts(dsp, i, b)) for i, b in faces)
    rows.append({"figure": "faces with output identical to dlib (exact mode)", "value": same,
                 "unit": "faces", "peer": "faces compared", "peer_value": len(faces)})

    # -- detection time per 640x480 frame ----------------------------------------------------
    from facecore import video

    frames = []
    with video.open(ctx.sample("cap12")) as v:
        for f in v:
            if f.index % 50 == 0:
                frames.append(cv2.resize(f.image, (640, 480), interpolation=cv2.INTER_LINEAR))
            if len(frames) >= (6 if quick else 20):
                break
    hog = dlib.get_frontal_face_detector()
    t_h = ctx.timeit(lambda: [detector.detect(fr) for fr in frames], repeat=3) / len(frames)
    rgbs = [np.ascontiguousarray(fr[:, :, ::-1]) for fr in frames]
    t_hog = ctx.timeit(lambda: [hog(fr, 0) for fr in rgbs], repeat=3) / len(frames)
    found = sum(bool(detector.detect(fr)) for fr in frames)
    rows.append({"figure": "Haar face detection per 640x480 frame (alt2)", "value": t_h * 1e3,
                 "unit": "ms/frame", "peer": "dlib HOG detector (upsample 0)",
                 "peer_value": t_hog * 1e3,
                 "note": f"{len(frames)} cap12 frames upscaled to 640x480; face found in "
                         f"{found}/{len(frames)}"})

    # -- NME vs human annotations ------------------------------------------------------------
    from facecore import samples

    for name in ("takeo", "lenna", "breakingbad"):
        bgr = cv2.imread(str(ctx.sample(name)))
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        gt = samples.read_pts(samples.landmarks_path(name))
        x0, y0 = gt.min(0)
        x1, y1 = gt.max(0)
        box, how = None, "Haar box"
        for d in detector.detect(bgr):
            cx, cy = d.center
            if x0 <= cx <= x1 and y0 <= cy <= y1:
                box = d.box
        if box is None:
            box, how = tuple(int(round(v)) for v in sp.box_from_shape(gt)), "box from annotation"
        e_o = nme(sp.predict(rgb, box), gt) * 100
        e_d = nme(_dlib_pts(dsp, rgb, box), gt) * 100
        e_s = nme(sp.predict(rgb, box, mode="subpixel"), gt) * 100
        rows.append({"figure": f"NME {name} (facecore exact)", "value": e_o, "unit": "% IOD",
                     "peer": "dlib, same box", "peer_value": e_d,
                     "note": f"{how} {list(box)}; subpixel mode {e_s:.2f} %"})
    return rows


if __name__ == "__main__":
    import argparse
    import sys
    from pathlib import Path

    class _Ctx:
        def __init__(self, quick):
            self.quick = quick
            self.out_dir = Path("/tmp")

        def timings(self, fn, repeat=5, number=1, warmup=1):
            for _ in range(warmup):
                fn()
            out = []
            for _ in range(repeat):
                t = time.perf_counter()
                for _ in range(number):
                    fn()
                out.append((time.perf_counter() - t) / number)
            return out

        def timeit(self, fn, repeat=5, number=1, warmup=1):
            return statistics.median(self.timings(fn, repeat, number, warmup))

        def sample(self, name):
            from facecore import samples

            return samples.fetch(name)

        def log(self, *a):
            print(*a, file=sys.stderr)

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    for r in run(_Ctx(ap.parse_args().quick)):
        ratio = f"  ratio {r['value'] / r['peer_value']:.2f}" if r.get("peer_value") else ""
        peer = f"  | {r['peer']}: {r['peer_value']:.3f}" if "peer" in r else ""
        print(f"{r['figure']}: {r['value']:.3f} {r['unit']}{peer}{ratio}")

"""The NumPy ERT predictor against dlib-bin on real images and video frames (same boxes)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facecore.landmarks import ShapePredictor
from facecore.landmarks.detect import FaceDetector
from facecore.landmarks.metrics import nme

dlib = pytest.importorskip("dlib")

IMAGES = ["takeo", "lenna", "breakingbad", "einstein", "astronaut"]


@pytest.fixture(scope="module")
def sp():
    return ShapePredictor.load()


@pytest.fixture(scope="module")
def dsp(sp):
    return dlib.shape_predictor(str(sp.source))


@pytest.fixture(scope="module")
def hog():
    return dlib.get_frontal_face_detector()


def dlib_points(dsp, image_rgb, box):
    r = dlib.rectangle(*[int(v) for v in box])
    return np.array([[p.x, p.y] for p in dsp(image_rgb, r).parts()], dtype=np.int64)


def boxes_for(image_bgr, hog, detector):
    rgb = image_bgr[:, :, ::-1].copy()
    boxes = [(r.left(), r.top(), r.right(), r.bottom()) for r in hog(rgb, 1)]
    boxes += [d.box for d in detector.detect(image_bgr)]
    return boxes


def test_exact_on_every_sample_image(sp, dsp, hog, samples):
    detector = FaceDetector()
    n = 0
    for name in IMAGES:
        bgr = cv2.imread(str(samples(name)))
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        boxes = boxes_for(bgr, hog, detector)
        # also the box around the human annotation, and one half outside the image
        if name != "astronaut":
            gt = samples.pts(name)
            boxes.append(tuple(int(v) for v in (*gt.min(0), *gt.max(0))))
        boxes.append((-40, -40, 80, 80))
        assert boxes, name
        for box in boxes:
            ref = dlib_points(dsp, rgb, box)
            assert np.array_equal(sp.predict(rgb, box), ref), (name, box)
            assert np.array_equal(sp.predict(bgr, box), ref), (name, box)  # channel mean: same
            assert np.array_equal(sp.predict(gray, box), dlib_points(dsp, gray, box)), (name, box)
            n += 1
    assert n >= 15


def test_predict_many_equals_single(sp, samples):
    bgr = cv2.imread(str(samples("einstein")))
    boxes = [(138, 631, 188, 681), (11, 360, 64, 413), (266, 618, 341, 693), (300, 100, 500, 300)]
    many = sp.predict_many(bgr, boxes)
    assert many.shape == (4, 68, 2) and many.dtype == np.int64
    for b, m in zip(boxes, many):
        assert np.array_equal(sp.predict(bgr, b), m)
    sub = sp.predict_many(bgr, boxes, mode="subpixel")
    assert sub.dtype == np.float64
    assert np.array_equal(np.floor(sub + 0.5).astype(np.int64), many)
    assert np.abs(sub - many).max() <= 0.5


@pytest.mark.slow
def test_exact_on_video_frames(sp, dsp, samples):
    """>= 300 frames of the sample videos, boxes from our own video mode (as used in practice)."""
    from facecore import video
    from facecore.landmarks.video import VideoLandmarker

    checked = 0
    for name, step in (("cap12", 4), ("cap13", 6), ("carphone", 2)):
        vl = VideoLandmarker(sp, FaceDetector())
        with video.open(samples(name)) as v:
            for f in v:
                r = vl.process(f.image, f.index, f.time)
                if f.index % step or not r.found:
                    continue
                rgb = np.ascontiguousarray(f.image[:, :, ::-1])
                assert np.array_equal(r.landmarks, dlib_points(dsp, rgb, r.box)), (name, f.index)
                checked += 1
    assert checked >= 300


def test_nme_against_human_annotations(sp, dsp, samples):
    """takeo, lenna, breakingbad: our NME within 0.5 percentage points of dlib's, same boxes
    (the Haar box if its centre lies on the annotated face, else the box from the annotation: the
    similarity placement of the model's mean shape on it, ``box_from_shape``; Haar misses Walter
    White's 3/4 view in breakingbad)."""
    detector = FaceDetector()
    for name in ("takeo", "lenna", "breakingbad"):
        bgr = cv2.imread(str(samples(name)))
        rgb = np.ascontiguousarray(bgr[:, :, ::-1])
        gt = samples.pts(name)
        x0, y0 = gt.min(0)
        x1, y1 = gt.max(0)
        box = None
        for d in detector.detect(bgr):
            cx, cy = d.center
            if x0 <= cx <= x1 and y0 <= cy <= y1:
                box = d.box
        if box is None:
            box = tuple(int(round(v)) for v in sp.box_from_shape(gt))
        ours = nme(sp.predict(rgb, box), gt)
        theirs = nme(dlib_points(dsp, rgb, box), gt)
        assert abs(ours - theirs) <= 0.005, (name, ours, theirs)
        assert ours < 0.08, (name, ours)  # and the prediction is a real fit of the face


def test_predict_from_shape(sp, samples):
    bgr = cv2.imread(str(samples("lenna")))
    box = (223, 223, 383, 383)
    # the model's own initial shape placed in the box reproduces predict(box) exactly
    init = sp.model.initial_shape.astype(np.float64)
    placed = np.array(box[:2]) + init * (box[2] - box[0])
    derived = sp.box_from_shape(placed)
    assert np.allclose(derived, box, atol=1e-9)
    out, used = sp.predict_from_shape(bgr, placed, mode="exact", return_box=True)
    assert np.array_equal(out, sp.predict(bgr, box))
    # starting from the converged result stays on the face (small change), rotated start too
    ref = sp.predict(bgr, box, mode="subpixel")
    again = sp.predict_from_shape(bgr, ref)
    assert again.dtype == np.float64 and nme(again, ref) < 0.02
    c = ref.mean(0)
    a = np.deg2rad(10)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    rotated = (ref - c) @ R.T + c + [4.0, -3.0]
    back = sp.predict_from_shape(bgr, rotated)
    assert nme(back, ref) < nme(rotated, ref) / 2
    # batched
    both = sp.predict_from_shape(bgr, np.stack([ref, rotated]))
    assert both.shape == (2, 68, 2) and np.allclose(both[0], again)
    # the later stages alone: first_stage=0 is the whole cascade; from the converged result the fine stages stay
    # on the face too, and from the shifted start they still pull it back (less far than the whole cascade)
    assert np.array_equal(sp.predict_from_shape(bgr, ref, first_stage=0), again)
    late = sp.predict_from_shape(bgr, ref, first_stage=7)
    assert nme(late, ref) < 0.02 and not np.array_equal(late, again)
    assert nme(sp.predict_from_shape(bgr, rotated, first_stage=7), ref) < nme(rotated, ref)
    with pytest.raises(ValueError, match="first_stage"):
        sp.predict_from_shape(bgr, ref, first_stage=len(sp._cascades))


def test_bad_inputs(sp):
    img = np.zeros((100, 120), np.uint8)
    with pytest.raises(ValueError, match="empty"):
        sp.predict(np.zeros((0, 10), np.uint8), (0, 0, 5, 5))
    with pytest.raises(TypeError, match="uint8"):
        sp.predict(img.astype(np.float32), (10, 10, 50, 50))
    with pytest.raises(TypeError, match="numpy"):
        sp.predict([[0, 1], [2, 3]], (0, 0, 1, 1))
    with pytest.raises(ValueError, match="shape"):
        sp.predict(np.zeros((10, 10, 4), np.uint8), (0, 0, 5, 5))
    with pytest.raises(ValueError, match="outside"):
        sp.predict(img, (200, 10, 260, 70))
    with pytest.raises(ValueError, match="outside"):
        sp.predict(img, (-80, -80, -10, -10))
    with pytest.raises(ValueError, match="empty"):
        sp.predict(img, (50, 50, 50, 80))
    with pytest.raises(ValueError, match="finite"):
        sp.predict(img, (0, 0, np.nan, 10))
    with pytest.raises(ValueError, match="left, top, right, bottom"):
        sp.predict(img, (0, 0, 10))
    with pytest.raises(ValueError, match="mode"):
        sp.predict(img, (10, 10, 50, 50), mode="fast")
    with pytest.raises(ValueError, match=r"\(68, 2\)"):
        sp.predict_from_shape(img, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="degenerate"):
        sp.predict_from_shape(img, np.full((68, 2), 30.0))
    # a box partly outside the image is fine (pixels outside read 0, as in dlib)
    assert sp.predict(img, (-30, -30, 40, 40)).shape == (68, 2)

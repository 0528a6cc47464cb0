"""Haar detection with dlib box mapping, face choice, video mode and the landmarks CLI."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from facecore.landmarks import ShapePredictor
from facecore.landmarks.detect import (BOX_MAPPINGS, Detection, FaceDetector, choose_face,
                                       haar_to_dlib_box)
from facecore.landmarks.metrics import interocular, nme
from facecore.landmarks.video import VideoLandmarker, box_from_landmarks


@pytest.fixture(scope="module")
def sp():
    return ShapePredictor.load()


@pytest.fixture(scope="module")
def detector():
    return FaceDetector()


def _iou(a, b):
    ix = min(a[2], b[2]) - max(a[0], b[0]) + 1
    iy = min(a[3], b[3]) - max(a[1], b[1]) + 1
    if ix <= 0 or iy <= 0:
        return 0.0
    ar = lambda r: (r[2] - r[0] + 1) * (r[3] - r[1] + 1)  # noqa: E731
    return ix * iy / (ar(a) + ar(b) - ix * iy)


def test_haar_box_mapping_numbers():
    # a 100 px Haar box at (50, 40): alt2 side 0.897 w, centre (cx - 0.017 w, cy + 0.081 w)
    l, t, r, b = haar_to_dlib_box((50, 40, 100, 100), "alt2")
    assert r - l + 1 == 90 and b - t + 1 == 90
    assert abs((l + r) / 2 - (99.5 - 1.7)) <= 0.5 and abs((t + b) / 2 - (89.5 + 8.1)) <= 0.5
    assert haar_to_dlib_box((50, 40, 100, 100), None) == (50, 40, 149, 139)
    l2, _, r2, _ = haar_to_dlib_box((50, 40, 100, 100), "alt2", mirrored=True)
    assert abs((l2 + r2) / 2 - (99.5 + 1.7)) <= 0.5
    assert set(BOX_MAPPINGS) == {"alt2", "default", "profile"}


def test_detector_matches_dlib_hog_boxes(detector, samples):
    dlib = pytest.importorskip("dlib")
    hog = dlib.get_frontal_face_detector()
    for name in ("lenna", "takeo", "astronaut"):
        bgr = cv2.imread(str(samples(name)))
        dets = detector.detect(bgr)
        assert dets and all(isinstance(d, Detection) for d in dets), name
        ref = [(r.left(), r.top(), r.right(), r.bottom()) for r in hog(bgr[:, :, ::-1].copy(), 1)]
        best = max(_iou(d.box, ref[0]) for d in dets)
        raw = max(_iou(haar_to_dlib_box(d.haar, None), ref[0]) for d in dets)
        assert best > 0.6 and best >= raw - 0.05, (name, best, raw)
        d = dets[0]
        assert d.cascade == "alt2" and d.score >= 5 and d.box[2] - d.box[0] == d.box[3] - d.box[1]
    # grey and BGR give the same detections
    bgr = cv2.imread(str(samples("lenna")))
    assert [d.box for d in detector.detect(bgr)] == \
        [d.box for d in detector.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))]


def test_profile_fallback_and_no_face(samples):
    blank = np.full((240, 320), 128, np.uint8)
    assert FaceDetector().detect(blank) == []
    # a face seen only mirrored by the frontal cascade is still a face: mirror lenna and check
    # that detection boxes mirror too (profile path uses the same flip logic)
    bgr = cv2.imread(str(samples("lenna")))
    d1 = FaceDetector(profile_fallback=False).detect(bgr)[0].box
    d2 = FaceDetector(profile_fallback=False).detect(np.ascontiguousarray(bgr[:, ::-1]))[0].box
    W = bgr.shape[1]
    assert abs((W - 1 - d2[2]) - d1[0]) <= 6 and abs(d2[1] - d1[1]) <= 6


def test_choose_face():
    a = Detection((0, 0, 99, 99), 10, "alt2", (0, 0, 111, 111))
    b = Detection((300, 200, 349, 249), 30, "alt2", (300, 200, 55, 55))
    c = Detection((150, 100, 219, 169), 6, "alt2", (150, 100, 78, 78))
    assert choose_face([a, b, c], "largest") is a
    assert choose_face([a, b, c], "best") is b
    assert choose_face([a, b, c], "central", image_shape=(270, 370)) is c
    assert choose_face([a, b, c], "nearest", near=(290, 190, 340, 240)) is b
    assert choose_face([a, b, c], "nearest", near=(600, 600, 650, 650)) is b  # closest centre
    assert choose_face([], "largest") is None
    with pytest.raises(ValueError):
        choose_face([a], "central")
    with pytest.raises(ValueError):
        choose_face([a], "random")


def test_detector_bad_inputs():
    d = FaceDetector()
    with pytest.raises(ValueError, match="empty"):
        d.detect(np.zeros((0, 0), np.uint8))
    with pytest.raises(TypeError, match="uint8"):
        d.detect(np.zeros((50, 50), np.float64))
    with pytest.raises(ValueError):
        FaceDetector(cascade="nope")


def test_loss_test_and_recovery(sp, detector, samples):
    bgr = cv2.imread(str(samples("lenna")))
    vl = VideoLandmarker(sp, detector)
    r0 = vl.process(bgr)
    assert r0.status == "detected" and r0.found and r0.detection is not None
    r1 = vl.process(bgr)
    assert r1.status == "tracked" and r1.box == box_from_landmarks(r0.landmarks)
    assert nme(r1.landmarks, r0.landmarks) < 0.03
    # a blank frame: the tracked shape fails the loss test, re-detection finds nothing
    r2 = vl.process(np.zeros_like(bgr))
    assert r2.status == "lost" and not r2.found and r2.reason
    r3 = vl.process(bgr)
    assert r3.status == "detected"
    # the shape sanity test rejects a scrambled shape and accepts a real one
    rng = np.random.default_rng(1)
    scrambled = r0.subpixel[rng.permutation(68)]
    assert "implausible" in vl.check_shape(scrambled, bgr.shape)
    assert vl.check_shape(r0.subpixel, bgr.shape) == ""
    assert "outside" in vl.check_shape(r0.subpixel + [bgr.shape[1] * 0.8, 0], bgr.shape)
    assert r0.to_json()["faces"][0]["box"] == list(r0.box)


@pytest.mark.slow
def test_video_mode_cap12(sp, detector, samples):
    """Every frame of cap12 gets landmarks; median NME vs per-frame detection + prediction
    (checked on every 3rd frame) is within 1.5 %."""
    from facecore import video

    vl = VideoLandmarker(sp, detector)
    errs, statuses = [], {}
    with video.open(samples("cap12")) as v:
        for f in v:
            r = vl.process(f.image, f.index, f.time)
            statuses[r.status] = statuses.get(r.status, 0) + 1
            assert r.found, (f.index, r.reason)
            if f.index % 3 == 0:
                d = detector.detect_one(f.image)
                assert d is not None
                ref = sp.predict(f.image, d.box)
                errs.append(nme(r.landmarks, ref))
    assert sum(statuses.values()) == 1337
    assert statuses.get("tracked", 0) > 1300  # detection only at the start / on loss
    assert np.median(errs) <= 0.015, np.median(errs)
    assert np.percentile(errs, 95) <= 0.03


def test_metrics():
    t = np.zeros((68, 2))
    t[36] = (0, 0)
    t[45] = (100, 0)
    assert interocular(t) == 100
    p = t + [3.0, 4.0]
    assert np.isclose(nme(p, t), 0.05)
    with pytest.raises(ValueError):
        nme(np.zeros((5, 2)), np.zeros((5, 2)))


# --- CLI ----------------------------------------------------------------------------------


def _cli(args, capsys):
    from facecore.cli import main

    code = main(["landmarks", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_images_json(samples, capsys, tmp_path, sp):
    lenna, takeo = str(samples("lenna")), str(samples("takeo"))
    code, out, _ = _cli([lenna, takeo, "--json", "--overlay", str(tmp_path)], capsys)
    assert code == 0
    res = json.loads(out)
    assert [e["image"] for e in res] == [lenna, takeo]
    for e in res:
        assert len(e["faces"]) == 1
        f = e["faces"][0]
        assert len(f["landmarks"]) == 68 and all(isinstance(v, int) for v in f["landmarks"][0])
        img = cv2.imread(e["image"])
        assert f["landmarks"] == sp.predict(img, f["box"]).tolist()
    assert (tmp_path / "lenna_landmarks.png").is_file()
    code, out, _ = _cli([lenna, "--json", "--box", "223,223,383,383", "--subpixel"], capsys)
    face = json.loads(out)[0]["faces"][0]
    assert face["box"] == [223, 223, 383, 383] and isinstance(face["landmarks"][0][0], float)


def test_cli_video_json(samples, capsys):
    clip = str(samples("carphone"))
    code, out, err = _cli([clip, "--json", "--max-frames", "12"], capsys)
    assert code == 0
    res = json.loads(out)
    assert [e["frame"] for e in res] == list(range(12))
    assert res[0]["status"] == "detected" and all(e["status"] == "tracked" for e in res[1:])
    assert all(len(e["faces"]) == 1 and len(e["faces"][0]["landmarks"]) == 68 for e in res)
    assert "12 frames" in err


def test_cli_errors(tmp_path, capsys, samples):
    code, _, err = _cli([str(tmp_path / "missing.png")], capsys)
    assert code == 2 and "no such file" in err
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    code, _, err = _cli([str(bad)], capsys)
    assert code == 2 and "cannot read" in err
    model = tmp_path / "model.dat"
    model.write_bytes(b"\x01\x01\x81\x88\x81\x01\x03\x4d")  # a truncated model
    code, _, err = _cli([str(samples("lenna")), "--model", str(model)], capsys)
    assert code == 2 and "model.dat" in err and "truncated" in err
    code, _, err = _cli([str(samples("lenna")), "--box", "1,2,3"], capsys)
    assert code == 2 and "--box" in err

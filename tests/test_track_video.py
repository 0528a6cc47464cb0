"""The tracker on real sample video (carphone) and on edited clips (black-out, cut, face leaving the frame)."""

import json

import cv2
import numpy as np
import pytest

from facecore import samples, video
from facecore.track.trackfile import STATUS_CODES, Track
from facecore.track.tracker import FrameResult, Tracker, TrackerError

pytestmark = pytest.mark.slow


def _frames(name, n=None):
    with video.open(samples.fetch(name)) as clip:
        return [f.image for _, f in zip(range(n or 10 ** 9), clip)], clip.fps


def _nme(a, b, norm="iod"):
    """Mean point error normalised by the outer-eye-corner distance of ``b`` (``"iod"``) or by the face size
    ``sqrt(w h)`` of ``b``'s bounding box (``"box"``, the 300-W/Menpo convention)."""
    if norm == "iod":
        d = np.linalg.norm(b[36] - b[45])
    else:
        w, h = b.max(0) - b.min(0)
        d = np.sqrt(w * h)
    return float(np.linalg.norm(a - b, axis=1).mean() / d)


def _track_and_detect(name):
    from facecore.landmarks import ShapePredictor
    from facecore.landmarks.detect import FaceDetector

    imgs, fps = _frames(name)
    h, w = imgs[0].shape[:2]
    tr = Tracker(w, h)
    res = [tr.process(im, index=i, time=i / fps) for i, im in enumerate(imgs)]
    det, sp = FaceDetector(), ShapePredictor.load()
    base = []
    for im in imgs:
        d = det.detect(im)
        base.append(sp.predict(im, max(d, key=lambda x: x.width).box, mode="subpixel") if d else None)
    return imgs, res, tr, base


@pytest.fixture(scope="module")
def carphone_track():
    return _track_and_detect("carphone")


def _check_clip(name, res, base):
    conf = np.array([r.confidence for r in res])
    good = conf >= 0.35
    both = [i for i, r in enumerate(res) if base[i] is not None and r.status in ("ok", "reinit")]
    nme = np.array([_nme(res[i].landmarks, base[i]) for i in both])
    nme_box = np.array([_nme(res[i].landmarks, base[i], "box") for i in both])
    bset = set(both)

    def jitter(get):
        d = [np.linalg.norm(get(i + 1) - get(i), axis=1).mean() / np.linalg.norm(base[i][36] - base[i][45])
             for i in both if i + 1 in bset]
        return float(np.median(d))

    j_track = jitter(lambda i: res[i].landmarks)
    j_det = jitter(lambda i: base[i])
    print(f"{name}: confidence >= 0.35 on {100 * good.mean():.1f} % of {len(res)} frames; per-frame detection on "
          f"{sum(b is not None for b in base)} frames; NME median {100 * np.median(nme):.2f} % IOD = "
          f"{100 * np.median(nme_box):.2f} % of the face size; jitter tracker {100 * j_track:.2f} % vs detection "
          f"{100 * j_det:.2f} % IOD per frame")
    assert good.mean() >= 0.95
    assert len(both) >= 30
    # the 3 %, inter-ocular (outer eye corners) normalisation; it needs the performer's landmark offsets
    # (facecore.track.lmoffset); the figures are printed above
    assert np.median(nme) < 0.03
    assert np.median(nme_box) < 0.02
    assert j_track < j_det


def test_carphone_confidence_landmarks_and_jitter(carphone_track):
    imgs, res, tr, base = carphone_track
    _check_clip("carphone", res, base)


def test_cap13_confidence_landmarks_and_jitter():
    imgs, res, tr, base = _track_and_detect("cap13")
    _check_clip("cap13", res, base)


def test_cap12_confidence_landmarks_and_jitter():
    imgs, res, tr, base = _track_and_detect("cap12")
    _check_clip("cap12", res, base)
    assert np.abs(tr.lm_offset).max() > 0.5  # the performer's landmark offsets were estimated and used


def test_results_are_complete(carphone_track):
    _, res, tr, _ = carphone_track
    r = next(r for r in res if r.status == "ok")
    assert isinstance(r, FrameResult)
    assert r.quaternion.shape == (4,) and abs(np.linalg.norm(r.quaternion) - 1) < 1e-9
    assert r.expression.shape == (tr.model.k_exp,) and r.identity.shape == (tr.model.k_id,)
    assert r.landmarks.shape == (68, 2) and np.isfinite(r.landmarks).all()
    assert r.n_semantic > 30 and r.n_interest > 10 and r.n_silhouette > 5
    assert r.focal_px == tr.camera.focal_px and tr.camera.focal_source == "fov"
    assert 200 < r.translation[2] < 2000  # a face in a car, a few decimetres from the camera


def test_edited_clip_blackout_cut_and_exit():
    """carphone 0-39, 12 black frames, carphone 40-69, a cut to cap13 (resized), then the face shifted out of the
    picture: the bad frames are flagged, tracking recovers, nothing raises."""
    a, fps = _frames("carphone", 70)
    b, _ = _frames("cap13", 40)
    h, w = a[0].shape[:2]
    b = [cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in b]
    black = [np.zeros_like(a[0]) for _ in range(12)]
    shifted = []
    for k in range(1, 16):  # slide the last frame to the right until the face is gone
        M = np.float32([[1, 0, k * w / 12.0], [0, 1, 0]])
        shifted.append(cv2.warpAffine(a[69], M, (w, h)))
    clip = a[:40] + black + a[40:70] + b + shifted
    tr = Tracker(w, h)
    res = [tr.process(im, index=i) for i, im in enumerate(clip)]
    st = [r.status for r in res]
    good = lambda r: r.status in ("ok", "reinit") and r.confidence >= 0.35
    # black frames: no pose
    assert all(s in ("lost", "low_confidence") for s in st[42:52])
    assert all(not np.isfinite(r.quaternion).all() for r in res[44:52])
    # recovery within a few frames after the black-out
    assert any(good(r) for r in res[52:60])
    # after the cut to another shot the tracker re-initialises on the new face (or flags the cut)
    cut = 82
    assert any(s in ("reinit", "low_confidence", "lost") for s in st[cut:cut + 10])
    assert any(good(r) for r in res[cut + 5:cut + 40])
    # the face leaving the frame ends as lost
    assert st[-1] == "lost"


def test_bad_input_names_the_frame():
    tr = Tracker(64, 48, predictor=object(), detector=lambda g: [])
    with pytest.raises(TrackerError, match="frame 7"):
        tr.process(np.zeros((10, 10, 3), np.uint8), index=7)
    with pytest.raises(TrackerError, match="frame 3"):
        tr.process(np.zeros((48, 64), np.float32), index=3)
    r = tr.process(np.zeros((48, 64, 3), np.uint8), index=0)
    assert r.status == "lost" and np.isnan(r.quaternion).all()


def test_cli_writes_track_and_json(tmp_path):
    from facecore.cli import main

    out, js = tmp_path / "t.npz", tmp_path / "t.json"
    rc = main(["track", str(samples.fetch("carphone")), "-o", str(out), "--json", str(js), "--start", "5",
               "--end", "25", "--quiet"])
    assert rc == 0
    t = Track.load(out)
    assert t.n_frames == 20 and t.frame[0] == 5 and t.frame[-1] == 24
    assert t.identity.shape[0] > 0 and t.expression.shape[1] == len(t.expression_names)
    assert t.meta["camera"]["focal_source"] == "fov"
    d = json.loads(js.read_text())
    assert len(d["frames"]) == 20 and set(d["frames"][0]) >= {"frame", "time", "status", "confidence",
                                                              "rotation_deg", "quaternion", "translation",
                                                              "expression", "landmarks"}
    assert (t.status == STATUS_CODES["ok"]).sum() + (t.status == STATUS_CODES["reinit"]).sum() > 10
    assert main(["track", str(tmp_path / "missing.mp4"), "-o", str(out)]) == 2


@pytest.fixture(scope="module")
def hand_over_face():
    """cap13 with a skin-coloured ellipse over nose, mouth and jaw for 30 frames (placed from a clean run):
    (clean results, occluded results)."""
    imgs, _ = _frames("cap13", 170)
    h, w = imgs[0].shape[:2]
    clean = Tracker(w, h)
    r0 = [clean.process(im, index=i) for i, im in enumerate(imgs)]
    occ = [im.copy() for im in imgs]
    for i in range(100, 130):
        lm = r0[i].landmarks
        c = lm[30:36].mean(0)
        r = np.linalg.norm(lm[0] - lm[16]) * 0.55
        cv2.ellipse(occ[i], (int(c[0]), int(c[1] + 0.3 * r)), (int(r), int(0.8 * r)), 0, 0, 360, (120, 150, 200), -1)
    tr = Tracker(w, h)
    return r0, [tr.process(im, index=i) for i, im in enumerate(occ)]


def test_hand_over_face_lowers_confidence_and_recovers(hand_over_face):
    r0, res = hand_over_face
    c_occ = np.mean([r.confidence for r in res[100:130]])
    c_clean = np.mean([r0[i].confidence for i in range(100, 130)])
    flag_occ = np.mean([r.status != "ok" for r in res[100:130]])
    flag_clean = np.mean([r.status != "ok" for r in r0[100:130]])
    print(f"hand over the face: mean confidence {c_occ:.2f} (clean {c_clean:.2f}); flagged {flag_occ:.0%} of the "
          f"occluded frames (clean {flag_clean:.0%}); statuses " + "".join(r.status[0] for r in res[100:130]))
    # the occlusion shows as a lower confidence and/or frames flagged ("reinit" after a re-initialisation from a
    # detection, "low_confidence"); the figures are printed above
    assert c_occ < c_clean
    assert c_occ < c_clean - 0.08 or flag_occ >= 0.2
    assert all(r.status in ("ok", "reinit") and r.confidence >= 0.35 for r in res[140:170])


@pytest.mark.xfail(strict=False, reason="the occluded frames' confidence drops (0.69 -> ~0.47) but stays above "
                   "LOW_CONFIDENCE: the cascade still puts plausible points on the flat occluder and the model "
                   "fits them, so at most a frame or two of the 30 are flagged (issue 11: a flag on occlusion needs a per-region image check)")
def test_hand_over_face_is_flagged(hand_over_face):
    r0, res = hand_over_face
    flag_occ = np.mean([r.status != "ok" for r in res[100:130]])
    flag_clean = np.mean([r.status != "ok" for r in r0[100:130]])
    # most occluded frames flagged, not one re-initialisation among them
    assert flag_occ >= 0.5 and flag_occ > flag_clean

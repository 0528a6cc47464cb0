"""Real clip (cap12): the FAP curves show the jaw openings, the wide-mouth talking stretch and a blink
at the frames where an independent reference sees them.

Reference: dlib's 68-point shape predictor (``face_recognition_models``, test-only) run on every frame,
giving the inner-lip gap (mean of 61-67, 62-66, 63-65), the mouth width (48-54) and the eye aspect ratio,
each normalised by the outer-eye-corner distance. The clip is tracked in two segments with the
facecore tracker (its first ~30 frames of a segment are initialisation):

* frames 100-380 (the default "rest" neutral, from the frames after the tracker has fixed the identity):
  wide-mouth talking ~174-245, mouth wide open ~283-300 and ~340-370;
* frames 590-670: a blink at ~640 (the eye aspect ratio's dip). The tracker holds its identity and landmark
  offsets only from ~635 on, so the segment's settled frames are the blink and the ~30 frames after it; this
  test takes the "first" neutral (the well-tracked frames before the blink).
"""

import warnings

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _tracker():
    try:
        from facecore.track.driver import track_video
    except ImportError as exc:
        pytest.skip(f"the tracker (facecore.track.driver) is missing: {exc}")
    return track_video


def _reference(video_path, start, end):
    cv2 = pytest.importorskip("cv2")
    dlib = pytest.importorskip("dlib", reason="dlib-bin (test-only reference) is not installed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        frm = pytest.importorskip("face_recognition_models", reason="face_recognition_models is not installed")
    det = dlib.get_frontal_face_detector()
    sp = dlib.shape_predictor(frm.pose_predictor_model_location())
    cap = cv2.VideoCapture(str(video_path))
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    pts = []
    for _ in range(start, end):
        ok, img = cap.read()
        if not ok:
            break
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        d = det(g, 0) or det(g, 1)
        if not d:
            pts.append(np.full((68, 2), np.nan))
            continue
        s = sp(g, max(d, key=lambda r: r.width()))
        pts.append(np.array([[p.x, p.y] for p in s.parts()], float))
    P = np.array(pts)
    iod = np.linalg.norm(P[:, 36] - P[:, 45], axis=1)
    gap = np.mean([np.linalg.norm(P[:, a] - P[:, b], axis=1) for a, b in ((62, 66), (61, 67), (63, 65))], 0) / iod
    width = np.linalg.norm(P[:, 48] - P[:, 54], axis=1) / iod

    def ear(e):
        v = np.linalg.norm(P[:, e[1]] - P[:, e[5]], axis=1) + np.linalg.norm(P[:, e[2]] - P[:, e[4]], axis=1)
        return v / (2 * np.linalg.norm(P[:, e[0]] - P[:, e[3]], axis=1))

    return gap, width, 0.5 * (ear([36, 37, 38, 39, 40, 41]) + ear([42, 43, 44, 45, 46, 47]))


def _faps(start, end, neutral="rest"):
    track_video = _tracker()
    from facecore import samples
    from facecore.fap import estimate

    try:
        path = samples.fetch("cap12")
    except Exception as exc:  # noqa: BLE001 - offline machine
        pytest.skip(f"sample cap12 not available: {exc}")
    track = track_video(path, start=start, end=end)
    clip, rep = estimate.estimate(track, options=estimate.EstimateOptions(arkit=True, neutral=neutral))
    return path, track, clip, rep


def _r(a, b, sel):
    s = sel & np.isfinite(a) & np.isfinite(b)
    return float(np.corrcoef(a[s], b[s])[0, 1])


def test_cap12_jaw_openings_and_wide_mouth_at_the_right_frames():
    start, end = 100, 380
    path, track, clip, rep = _faps(start, end)
    gap, width, _ = _reference(path, start, end)
    ok = clip.confidence >= 0.35
    assert ok.sum() > 0.8 * (end - start - 40)
    f = clip.fap
    opening = f(3) - f(4) - f(5)  # jaw down, upper lip up (-4), lower lip down (-5): MNS units
    r_open = _r(opening, gap, ok)
    print(f"cap12 {start}-{end}: r(open_jaw - FAP4 - FAP5, dlib lip gap) = {r_open:.3f}")
    assert r_open > 0.75
    frames = clip.frames
    wide_open = ok & (gap > 0.18)
    closed = ok & (gap < 0.03)
    assert wide_open.sum() > 20 and closed.sum() > 10
    # the lips' opening is large exactly where the reference mouth is wide open, small where it is closed
    print(f"cap12 {start}-{end}: opening median {np.median(opening[wide_open]):.0f} (wide open) vs "
          f"{np.median(opening[closed]):.0f} (closed); open_jaw {np.median(f(3)[wide_open]):.0f} vs "
          f"{np.median(f(3)[closed]):.0f}")
    assert np.median(opening[wide_open]) > 1000
    assert np.median(opening[closed]) < 0.2 * np.median(opening[wide_open])
    assert np.median(f(3)[wide_open]) > 2 * np.median(f(3)[closed])
    peak = int(frames[np.nanargmax(np.where(ok, f(3), np.nan))])
    assert 280 <= peak <= 372, peak
    jaw_w = clip.arkit[:, clip.arkit_names.index("jawOpen")]
    print(f"cap12 {start}-{end}: jawOpen max {jaw_w.max():.2f}, median wide open {np.median(jaw_w[wide_open]):.2f}, "
          f"closed {np.median(jaw_w[closed]):.2f}")
    # The widest opening in cap12 (frame ~300) is a moderate 'o', not a full jaw drop, so no absolute level is
    # known; the weight must peak in the wide-open stretch and stand well clear of the closed-mouth frames.
    assert 280 <= int(frames[np.argmax(jaw_w)]) <= 372 and jaw_w.max() > 0.3
    assert np.median(jaw_w[closed]) < 0.2
    assert np.median(jaw_w[wide_open]) > 3 * max(np.median(jaw_w[closed]), 0.02)
    # talking with stretched lips (~174-245): the outer lip corners move outwards (53 + 54 > 0)
    stretch = f(53) + f(54)
    r_w = _r(stretch, width, ok)
    print(f"cap12 {start}-{end}: r(FAP53 + FAP54, dlib mouth width) = {r_w:.3f}")
    assert r_w > 0.4
    talk = ok & (frames >= 180) & (frames < 240)
    calm = ok & (frames >= 130) & (frames < 165)
    assert np.median(stretch[talk]) > np.median(stretch[calm]) + 20
    # smoothing (the default) lowers the frame-to-frame jitter of every moving channel without lag
    from facecore.fap import estimate
    from facecore.fap import filter as ffilter

    raw, _ = estimate.estimate(track, options=estimate.EstimateOptions(smooth=None))
    sel = np.flatnonzero(ok)[0]
    cols = [k for k in range(68) if clip.mask[:, k].any() and np.ptp(raw.values[sel:, k]) > 1.0]
    j_raw = ffilter.jitter(raw.values[sel:, cols])
    j_smooth = ffilter.jitter(clip.values[sel:, cols])
    print(f"cap12 {start}-{end}: jitter reduction over {len(cols)} channels: min {np.min(j_raw / j_smooth):.2f}x, "
          f"median {np.median(j_raw / j_smooth):.2f}x")
    assert np.all(j_smooth < j_raw)
    x, y = raw.values[sel:, 2], clip.values[sel:, 2]
    lags = list(range(-4, 5))
    cc = [np.corrcoef(x[4:-4], np.roll(y, -lag)[4:-4])[0, 1] for lag in lags]
    assert abs(lags[int(np.argmax(cc))]) <= 1  # open_jaw: best alignment within one frame


def test_cap12_blink_at_the_right_frame():
    start, end = 590, 670
    path, track, clip, rep = _faps(start, end, neutral="first")
    _, _, ear = _reference(path, start, end)
    ok = clip.confidence >= 0.35
    lid = 0.5 * (clip.fap(19) + clip.fap(20))  # upper lids down, IRISD units (1024 = closed)
    blink_ref = int(clip.frames[np.nanargmin(np.where(ok, ear, np.nan))])
    blink_fap = int(clip.frames[np.nanargmax(np.where(ok, lid, np.nan))])
    print(f"cap12 {start}-{end}: blink at frame {blink_ref} (dlib EAR min), FAP 19/20 peak at {blink_fap}, "
          f"peak {np.nanmax(lid[ok]):.0f} vs median {np.nanmedian(lid[ok]):.0f}")
    assert 636 <= blink_ref <= 646  # the reference sees the blink where we looked at it in the video
    assert abs(blink_fap - blink_ref) <= 3
    assert np.nanmax(lid[ok]) - np.nanmedian(lid[ok]) > 300
    # ARKit: each blink weight at the blink is its eye's lid closure (upper + lower lid FAPs / 1024, lids touching
    # = 1) and no eyeWide fires with it; their mean peaks there. (The tracked lids close about halfway on this
    # 400x300 clip; the lids also sink while the performer looks down, frames ~600-630, so one eye's weight alone
    # can peak there.)
    near = np.abs(clip.frames.astype(int) - blink_ref) <= 3
    both = [clip.arkit[:, clip.arkit_names.index(k)] for k in ("eyeBlinkLeft", "eyeBlinkRight")]
    for key, w, (up, low) in zip(("eyeBlinkLeft", "eyeBlinkRight"), both, ((19, 21), (20, 22))):
        closure = np.clip((clip.fap(up) + clip.fap(low)) / 1024.0, 0, 1)
        assert w[near].max() > 0.4, key
        assert abs(w[near].max() - closure[near].max()) < 0.15, (key, w[near].max(), closure[near].max())
    for key in ("eyeWideLeft", "eyeWideRight"):
        assert clip.arkit[near, clip.arkit_names.index(key)].max() < 0.1, key
    assert abs(int(clip.frames[np.argmax(0.5 * (both[0] + both[1]))]) - blink_ref) <= 3

"""Track -> FAPs on a synthetic model/FDT with known FAP content: neutral calibration, FAPU scaling,
head-rotation FAPs relative to the neutral pose, untrusted frames."""

import dataclasses

import numpy as np
import pytest

from facecore.fap import neutral
from facecore.fap import estimate as est
from facecore.fap import synthetic, table
from facecore.fap.filter import SmoothSettings
from facecore.track import pose
from facecore.track.trackfile import STATUS_CODES, Track


@pytest.fixture(scope="module")
def tables():
    fdt = synthetic.make_fdt()
    return fdt, synthetic.make_model(fdt, n_exp=12, seed=3)


def make_track(model, expression, euler_deg, identity=(0.0, 0.0), fps=30.0, confidence=None, status=None):
    F = len(expression)
    q = np.array([pose.euler_to_quat(e) for e in euler_deg])
    return Track(video="synthetic.mp4", fps=fps, width=640, height=480, focal_px=800.0,
                 frame=np.arange(F), time=np.arange(F) / fps,
                 status=np.zeros(F, np.int8) if status is None else status,
                 confidence=np.ones(F, np.float32) if confidence is None else confidence,
                 quaternion=q, rotation_deg=np.asarray(euler_deg, float), translation=np.zeros((F, 3)),
                 expression=np.asarray(expression, np.float32), identity=np.asarray(identity, np.float32),
                 landmarks=np.zeros((F, 68, 2), np.float32), expression_names=list(model.exp_names))


def _scenario(model, F=90, seed=0):
    rng = np.random.default_rng(seed)
    K = len(model.exp_names)
    e_n = np.full(K, 0.05)  # the performer's neutral is not the model's
    t = np.arange(F) / 30.0
    e = e_n + np.clip(0.35 * np.sin(2 * np.pi * rng.uniform(0.2, 0.8, K) * t[:, None] + rng.uniform(0, 6, K)), 0, None)
    e[:12] = e_n
    euler = np.column_stack([4 + 10 * np.sin(t), -8 + 20 * np.sin(0.7 * t), 2 + 5 * np.sin(1.3 * t)])
    euler[:12] = euler[0]
    return e, e_n, euler


def test_faps_recover_known_content_and_rotation(tables):
    fdt, model = tables
    e, e_n, euler = _scenario(model)
    track = make_track(model, e, euler)
    clip, rep = est.estimate(track, model, fdt, est.EstimateOptions(neutral="first", smooth=None))
    assert rep.neutral.method == "first" and list(rep.neutral.frames) == list(range(10))
    np.testing.assert_allclose(rep.neutral.expression, e_n, atol=1e-6)
    # the neutral (e_n != 0) moves the FPs, so the performer's FAPUs differ from the mean head's
    fapu_perf = fdt.fapu(model.shape(None, e_n))
    assert clip.fapu0 == pytest.approx(fapu_perf)
    unit_scale = np.array([fdt.fapu0[table.info(n).fapu0] / fapu_perf[table.info(n).fapu0] for n in fdt.fap_ids])
    assert np.abs(unit_scale - 1).max() > 0.01
    truth = ((e - e_n) @ model.exp_faps) * unit_scale  # (F, n) in the performer's FAP units
    cols = [n - 1 for n in fdt.fap_ids]
    lo, hi = fdt.ranges[:, 0], fdt.ranges[:, 1]
    inside = np.all((truth >= lo) & (truth <= hi), axis=1)
    assert inside.sum() > 40
    err = (clip.values[inside][:, cols] - truth[inside]) / (hi - lo)
    assert np.abs(err).max() < 1e-3
    assert np.all(clip.values[:, cols] >= lo - 1e-9) and np.all(clip.values[:, cols] <= hi + 1e-9)
    # head rotation relative to the neutral pose (the neutral itself is not frontal)
    rel_true = np.array([pose.matrix_to_euler(pose.R0 @ pose.euler_to_matrix(euler[0]).T @ pose.euler_to_matrix(x))
                         for x in euler])
    np.testing.assert_allclose(clip.values[:, 47:50], np.radians(rel_true) / table.AU_RAD, atol=1e-3)
    assert np.abs(clip.values[:10, 47:50]).max() < 1e-3
    assert clip.mask[:, 47:50].all() and clip.mask[:, cols].all() and not clip.mask[:, 0:2].any()


def test_small_rotations_have_mpeg4_signs():
    q_n = pose.euler_to_quat([0, 0, 0])
    q = np.array([pose.euler_to_quat([3, 0, 0]), pose.euler_to_quat([0, 3, 0]), pose.euler_to_quat([0, 0, -3])])
    au = est.relative_rotation_au(q, q_n)
    np.testing.assert_allclose(np.diag(au), np.radians([3, 3, -3]) / 1e-5, rtol=1e-9)
    # head pitched down by 3 deg: the nose tip (head +z) moves down in the head's own neutral frame
    R = pose.R0.T @ pose.euler_to_matrix([3, 0, 0])
    assert (R @ [0, 0, 1])[1] < 0


def test_fapus_measured_on_the_performer_scale_the_faps(tables):
    fdt, model = tables
    e, e_n, euler = _scenario(model)
    e = e - e_n  # neutral = the model's zero expression, so S_id is exactly the widened mean
    wide = make_track(model, e, euler, identity=(10.0, 0.0))  # the face is 10 % wider
    opts = est.EstimateOptions(neutral="first", smooth=None)
    clip, rep = est.estimate(wide, model, fdt, opts)
    base, _ = est.estimate(make_track(model, e, euler), model, fdt, opts)
    assert clip.fapu0["MW0"] == pytest.approx(1.1 * base.fapu0["MW0"], rel=1e-6)
    assert clip.fapu0["ES0"] == pytest.approx(1.1 * base.fapu0["ES0"], rel=1e-6)
    assert clip.fapu0["MNS0"] == pytest.approx(base.fapu0["MNS0"], rel=1e-6)
    k = 6 - 1  # stretch_l_cornerlip, in MW: the same mm motion is 1/1.1 as many units of a wider mouth
    j = 3 - 1  # open_jaw, in MNS: unchanged
    sel = np.abs(base.values[:, k]) > 20
    assert sel.sum() > 10
    np.testing.assert_allclose(clip.values[sel, k], base.values[sel, k] / 1.1, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(clip.values[:, j], base.values[:, j], rtol=1e-6, atol=1e-6)


def test_user_range_and_auto_neutral(tables):
    fdt, model = tables
    rng = np.random.default_rng(1)
    K = len(model.exp_names)
    F = 200
    rest = np.full(K, 0.1)  # the performer's resting face is not the model's zero expression
    e = rest + rng.normal(0, 0.03, (F, K))  # resting, with tracking jitter
    for a in (20, 90, 150):  # expression bursts
        e[a:a + 25] += rng.uniform(0.2, 0.5, K)
    e[60:80] = 0.0  # a stretch at the MODEL's neutral (e.g. a tracker glitch): not the performer's
    e[120:140] = rest + rng.normal(0, 0.002, (20, K))  # the calm resting stretch
    track = make_track(model, e, np.zeros((F, 3)))
    rows, how = neutral.choose_neutral_frames(track, "auto", neutral.expression_gram(model.exp_basis, K))
    assert how == "auto" and rows.min() >= 120 and rows.max() < 140 and len(rows) == 15
    n = neutral.measure_neutral(track, model, fdt, (125, 130))
    assert n.method == "range" and list(n.frames) == [125, 126, 127, 128, 129]
    with pytest.raises(neutral.NeutralError, match="no usable frame in the neutral range 500:510"):
        neutral.measure_neutral(track, model, fdt, (500, 510))
    assert neutral.parse_range("3:9") == (3, 9)
    with pytest.raises(ValueError):
        neutral.parse_range("9:3")


def _settling_track(model, F=300, seed=2, meta=None):
    """A track whose first frames are fitted while the identity is refined: a reinit frame, then good frames whose
    expression carries a drifting bias (identity error the expression absorbs), then the resting face with
    jitter and expression bursts, a low-confidence stretch inside the refinement."""
    rng = np.random.default_rng(seed)
    K = len(model.exp_names)
    rest = np.full(K, 0.1)  # the performer's resting face is not the model's zero expression
    e = rest + rng.normal(0, 0.01, (F, K))  # tracking jitter
    status = np.zeros(F, np.int8)
    status[:3] = STATUS_CODES["lost"]  # no face yet
    status[3] = STATUS_CODES["reinit"]
    status[10:14] = STATUS_CODES["low_confidence"]  # not counted as good frames by the tracker
    conf = np.where(status == STATUS_CODES["ok"], 0.9, 0.2).astype(np.float32)
    conf[3] = 0.9
    e[:3] = np.nan
    e[3:60] = 0.0 + np.linspace(0.0, 0.3, 57)[:, None]  # biased while identity and offsets settle
    for a in (80, 150, 220):
        e[a:a + 30] += rng.uniform(0.2, 0.5, K)  # bursts, less than half of the settled frames
    q = np.array([pose.euler_to_quat((0.0, 0.0, 0.0))] * F)
    q[:3] = np.nan
    t = make_track(model, e, np.zeros((F, 3)), confidence=conf, status=status)
    t.quaternion = q
    t.meta = meta if meta is not None else {}
    return t, rest


def test_rest_neutral_waits_for_the_tracker_and_finds_the_resting_face(tables):
    fdt, model = tables
    cfg = {"settings": {"config": {"id_frames": 15, "offset_frames": 30, "landmark_offsets": True}}}
    track, rest = _settling_track(model, meta=cfg)
    # reinit at row 3 counts as the first identity frame; 14 more good frames (rows 4..9, 14..21), then 30 good
    # frames of landmark offsets (rows 22..51): settled from row 52
    assert neutral.settled_row(track) == 52
    n = neutral.measure_neutral(track, model, fdt)
    assert n.method == "rest" and n.frames.min() >= 52
    assert len(n.frames) == int(np.ceil(neutral.REST_FRACTION * (track.n_frames - 52)))
    assert not np.isin(n.frames, np.r_[80:110, 150:180, 220:250]).any()  # no burst frame
    np.testing.assert_allclose(n.expression, rest, atol=0.01)
    first = neutral.measure_neutral(track, model, fdt, "first")  # the refinement frames: far from the resting face
    assert np.abs(first.expression - rest).max() > 0.05
    # the counts come from the track's own settings; without them, the tracker's defaults
    track.meta = {"settings": {"config": {"id_frames": 5, "offset_frames": 30, "landmark_offsets": False}}}
    assert neutral.settled_row(track) == 8  # rows 3 (reinit), 4..7 good: the identity is held from row 8 on
    track.meta = {}
    assert neutral.settled_row(track) == 52


def test_rest_neutral_is_closest_to_the_resting_face_as_the_faps_read_it(tables):
    """Ground truth: every unit rests at 0.1. In 40 % of the frames a unit that moves much skin per FAP range (unit5)
    is perfectly still while one that moves little skin but much of its FAPs' ranges (unit3) is off its rest; in the
    other 60 % unit5 jitters and unit3 rests. In mm^2 of displacement the still frames look closest to the resting
    face (their neutral would hold unit3 off, so that it reads as an expression in most frames); as the FAPs read the
    face, the jittering frames are, and the neutral finds the rest of both units."""
    fdt, model = tables
    K = len(model.exp_names)
    mm, fap = neutral.expression_gram(model.exp_basis, K), neutral.fap_gram(model, fdt, K)
    big, small = model.exp_names.index("unit5"), model.exp_names.index("unit3")
    assert mm[big, big] / fap[big, big] > 20 * mm[small, small] / fap[small, small]  # the premise of the test
    F, rest, jitter, off = 200, 0.1, 0.02, 0.08
    e = np.full((F, K), rest)
    still = np.arange(F) % 5 < 2
    e[still, small] += off
    e[~still, big] += jitter * np.where(np.arange(int((~still).sum())) % 2 == 0, 1.0, -1.0)
    status = np.zeros(F, np.int8)
    status[0] = STATUS_CODES["reinit"]
    track = make_track(model, e, np.zeros((F, 3)), status=status)
    track.meta = {"settings": {"config": {"id_frames": 1, "offset_frames": 0, "landmark_offsets": False}}}
    n = neutral.measure_neutral(track, model, fdt)
    assert not still[n.frames].any()
    assert abs(n.expression[small] - rest) < 0.01 and abs(n.expression[big] - rest) <= jitter + 1e-6
    usable = track.usable(0.35)
    by_mm = neutral._rest_frames(track, usable, mm)  # the displacement metric picks the still frames
    assert still[by_mm].all() and abs(e[by_mm, small].mean() - (rest + off)) < 0.01


def test_neutral_lids_are_open_whatever_the_frames_show(tables):
    """Ground truth: every unit rests at 0.1, among them an eye-closing unit (named eyeBlinkLeft) and an eye-opening
    one (eyeWideRight); the closing unit blinks in a few frames. Every neutral method keeps the resting face but
    for the closing unit, which is 0 (the model's open lids): the resting lid closure is an expression."""
    fdt, model = tables
    names = list(model.exp_names)
    blink, wide = 0, 1
    names[blink], names[wide] = "eyeBlinkLeft", "eyeWideRight"
    m = dataclasses.replace(model, exp_names=tuple(names))
    F, K, rest = 120, len(names), 0.1
    e = np.full((F, K), rest)
    e[60:66, blink] = 0.9
    status = np.zeros(F, np.int8)
    status[0] = STATUS_CODES["reinit"]
    track = make_track(m, e, np.zeros((F, 3)), status=status)
    track.meta = {"settings": {"config": {"id_frames": 1, "offset_frames": 0, "landmark_offsets": False}}}
    truth = np.full(K, rest)
    truth[blink] = 0.0
    for method in ("rest", "first", "auto", (10, 40)):
        n = neutral.measure_neutral(track, m, fdt, method)
        np.testing.assert_allclose(n.expression, truth, atol=1e-9, err_msg=str(method))
        np.testing.assert_allclose(n.shape, m.shape(None, truth), atol=1e-9)
    # a resting frame's FAPs are its lid closure's: those of the same frame in a clip that rests with open lids
    clip, _ = est.estimate(track, m, fdt, est.EstimateOptions(smooth=None))
    e_open = e.copy()
    e_open[:, blink] = 0.0
    e_open[30, blink] = rest
    clip_open, _ = est.estimate(make_track(m, e_open, np.zeros((F, 3)), status=status), m, fdt,
                                est.EstimateOptions(neutral="first", smooth=None))
    assert np.abs(clip.values[30]).max() > 1.0
    np.testing.assert_allclose(clip.values[30], clip_open.values[30], atol=1e-6)


def test_rest_neutral_on_a_clip_too_short_to_settle(tables):
    fdt, model = tables
    track, rest = _settling_track(model, F=60)
    assert neutral.settled_row(track) == 52  # 8 settled frames, fewer than N_NEUTRAL: all usable frames are used
    n = neutral.measure_neutral(track, model, fdt)
    usable = np.flatnonzero(track.usable(0.35) & np.isfinite(track.expression).all(axis=1))
    assert n.method == "rest" and set(n.frames) <= set(usable) and n.frames.min() < 52
    assert len(n.frames) == max(neutral.N_NEUTRAL, int(np.ceil(neutral.REST_FRACTION * len(usable))))
    track.status[4:] = STATUS_CODES["low_confidence"]
    assert neutral.settled_row(track) == track.n_frames  # never settled


def test_lost_frames_are_interpolated_not_solved(tables):
    fdt, model = tables
    e, e_n, euler = _scenario(model)
    status = np.zeros(len(e), np.int8)
    status[40:46] = STATUS_CODES["lost"]
    conf = np.ones(len(e), np.float32)
    conf[40:46] = 0.0
    e_bad = e.copy()
    e_bad[40:46] = np.nan
    q_euler = euler.copy()
    track = make_track(model, e_bad, q_euler, confidence=conf, status=status)
    track.quaternion[40:46] = np.nan
    clip, rep = est.estimate(track, model, fdt, est.EstimateOptions(smooth=SmoothSettings(enabled=False)))
    assert rep.untrusted_frames == 6 and np.all(clip.confidence[40:46] == 0)
    assert np.isfinite(clip.values).all()
    for c in (2, 47, 48):
        a, b = clip.values[39, c], clip.values[46, c]
        np.testing.assert_allclose(clip.values[40:46, c], a + (b - a) * np.arange(1, 7) / 7, atol=1e-6)


def test_mismatched_track_and_model_are_rejected(tables):
    fdt, model = tables
    e, e_n, euler = _scenario(model)
    track = make_track(model, e, euler)
    track.expression_names = [f"other{j}" for j in range(len(e[0]))]
    with pytest.raises(est.EstimateError, match="not the model's"):
        est.estimate(track, model, fdt)

"""facecore.retarget: the channel mapping model (no Blender). Synthetic FAP streams with known values."""

import json

import numpy as np
import pytest

from facecore.fap.clip import FapClip
from facecore.retarget import mapping as M
from facecore.retarget import rotation as rot
from facecore.retarget.names import canonical, match_names

# A synthetic FDT range table: FAP number -> (lower, upper), FAP units.
RANGES = {3: (0.0, 1000.0), 5: (-800.0, 400.0), 19: (-500.0, 1024.0), 31: (-300.0, 600.0),
          32: (-300.0, 600.0), 48: (-80000.0, 80000.0)}


def make_clip(n=20, seed=0, arkit=False):
    rng = np.random.default_rng(seed)
    values = np.zeros((n, 68))
    mask = np.zeros((n, 68), bool)
    for k in (3, 5, 19, 31, 32):
        values[:, k - 1] = rng.uniform(-600, 900, n)
        mask[:, k - 1] = True
    # head: pitch, yaw, roll ramps in AU (1e-5 rad)
    values[:, 47] = np.linspace(-20000, 20000, n)
    values[:, 48] = np.linspace(10000, -30000, n)
    values[:, 49] = 5000.0
    mask[:, 47:50] = True
    kw = {}
    if arkit:
        kw = dict(arkit=rng.uniform(0, 1, (n, 3)), arkit_names=["eyeBlink_L", "jawOpen", "mouthSmile_R"])
    return FapClip(name="synthetic", fps=25.0, frames=np.arange(n), values=values, mask=mask,
                   fapu0={"MNS0": 30.0}, **kw)


def test_fap_preset_normalises_by_upper_bound_and_clamps():
    clip = make_clip()
    m = M.preset("fap", RANGES)
    assert set(m.key_names()) == {"open_jaw", "raise_b_midlip", "close_t_l_eyelid", "raise_l_i_eyebrow",
                                  "raise_r_i_eyebrow"}  # 48 (head) is not a shape key
    ev = m.evaluate(clip, RANGES)
    k = ev.shape_keys()
    np.testing.assert_allclose(k["open_jaw"], np.clip(clip.values[:, 2] / 1000.0, 0, 1))
    np.testing.assert_allclose(k["raise_b_midlip"], np.clip(clip.values[:, 4] / 400.0, -2.0, 1.0))
    np.testing.assert_allclose(k["close_t_l_eyelid"], np.clip(clip.values[:, 18] / 1024.0, -500 / 1024, 1))
    assert ev.clamps["key:raise_b_midlip"] == (-2.0, 1.0)


def test_head_rotation_from_faps_matches_euler_convention():
    clip = make_clip()
    ev = M.preset("fap", RANGES).evaluate(clip, RANGES)
    h = rot.quat_to_matrix(ev.head)
    eul = rot.head_rotation_to_euler(h)
    np.testing.assert_allclose(eul, clip.values[:, 47:50] * 1e-5, atol=1e-9)
    # positive pitch = head down: the up vector (+y) tips forward (+z)
    up = h[-1] @ [0, 1, 0]
    assert clip.values[-1, 47] > 0 and up[2] > 0


def test_head_rotation_from_track_quaternion():
    clip = make_clip(n=5)
    pitch, yaw, roll = np.radians([10, -20, 5]), np.radians([0, 30, -10]), np.radians([0, 0, 15])
    H = rot.euler_to_head_rotation(pitch, yaw, roll)
    R = rot.R0_FRONTAL @ H  # camera-frame rotation of the track
    q_cam = np.vstack([rot.matrix_to_quat(R), [np.nan] * 4, [np.nan] * 4])
    ev = M.preset("fap", RANGES).evaluate(clip, RANGES, head_quaternion=q_cam)
    np.testing.assert_allclose(rot.quat_to_matrix(ev.head[:3]), H, atol=1e-12)
    assert np.isnan(ev.head[3:]).all()


def test_masked_fap_gives_nan_and_frame_range_selects():
    clip = make_clip()
    clip.mask[4, 2] = False
    ev = M.preset("fap", RANGES).evaluate(clip, RANGES, options=M.Options(frame_range=(3, 9)))
    assert list(ev.frames) == list(range(3, 10))
    v = ev.shape_keys()["open_jaw"]
    assert np.isnan(v[1]) and np.isfinite(np.delete(v, 1)).all()


def test_gain_neutral_and_smoothing():
    clip = make_clip(n=60)
    base = M.preset("fap", {3: (0.0, 1000.0)})
    raw = clip.values[:, 2] / 1000.0
    ev = base.evaluate(clip, RANGES, options=M.Options(gain=0.5))
    np.testing.assert_allclose(ev.shape_keys()["open_jaw"], np.clip(0.5 * raw, 0, 1))
    ev = base.evaluate(clip, RANGES, options=M.Options(neutral=(0, 9)))
    np.testing.assert_allclose(ev.shape_keys()["open_jaw"], np.clip(raw - raw[:10].mean(), 0, 1))
    # neutral head: the head rotation of the neutral frames' mean becomes identity
    evh = base.evaluate(clip, RANGES, options=M.Options(neutral=(29, 30)))
    assert np.linalg.norm(evh.head[29:31].mean(0) - [1, 0, 0, 0]) < 1e-3
    sm = base.evaluate(clip, RANGES, options=M.Options(smoothing=1.0)).shape_keys()["open_jaw"]
    assert np.std(np.diff(sm)) < 0.5 * np.std(np.diff(np.clip(raw, 0, 1)))


def test_neutral_removes_a_camera_offset():
    """A camera looking up at the performer (pitch offset a) sees H = Rx(a) W; with the neutral range the
    head gets the performer's own rotation W back."""
    n = 30
    clip = make_clip(n=n)
    a = np.radians(12.0)
    yaw = np.radians(np.linspace(0, 30, n))
    W = rot.euler_to_head_rotation(np.zeros(n), yaw, np.zeros(n))  # the performer turns the head
    H = rot.euler_to_head_rotation(np.full(n, a), np.zeros(n), np.zeros(n)) @ W
    q_cam = rot.matrix_to_quat(rot.R0_FRONTAL @ H)
    ev = M.preset("fap", RANGES).evaluate(clip, RANGES, head_quaternion=q_cam, options=M.Options(neutral=(0, 0)))
    np.testing.assert_allclose(rot.quat_to_matrix(ev.head), W, atol=1e-9)



def test_head_reference_removes_a_camera_offset_and_camera_frame_keeps_it():
    """The performer's neutral head pose as a reference quaternion (what the FAP estimator measures): by default
    the head gets W = Hn^T H back, the avatar resting where the performer rests; head_frame 'camera' keeps H."""
    n = 30
    clip = make_clip(n=n)
    a = np.radians(-9.0)
    yaw = np.radians(np.linspace(-20, 30, n))
    W = rot.euler_to_head_rotation(np.zeros(n), yaw, np.zeros(n))
    Hn = rot.euler_to_head_rotation(np.full(1, a), np.zeros(1), np.full(1, np.radians(4.0)))[0]
    H = Hn @ W
    q_cam = rot.matrix_to_quat(rot.R0_FRONTAL @ H)
    q_ref = rot.matrix_to_quat(rot.R0_FRONTAL @ Hn)
    m = M.preset("fap", RANGES)
    ev = m.evaluate(clip, RANGES, head_quaternion=q_cam, head_reference=q_ref)
    np.testing.assert_allclose(rot.quat_to_matrix(ev.head), W, atol=1e-9)
    cam = m.evaluate(clip, RANGES, head_quaternion=q_cam, head_reference=q_ref,
                     options=M.Options(head_frame="camera"))
    np.testing.assert_allclose(rot.quat_to_matrix(cam.head), H, atol=1e-9)
    # a neutral range given by the user takes precedence over the reference
    user = m.evaluate(clip, RANGES, head_quaternion=q_cam, head_reference=q_ref, options=M.Options(neutral=(5, 5)))
    np.testing.assert_allclose(rot.quat_to_matrix(user.head), W[5].T @ W, atol=1e-9)
    with pytest.raises(M.MappingError, match="head frame"):
        m.evaluate(clip, RANGES, head_quaternion=q_cam, options=M.Options(head_frame="world"))


def test_arkit_preset_resolves_spellings():
    clip = make_clip(arkit=True)
    ev = M.preset("arkit").evaluate(clip)
    k = ev.shape_keys()
    np.testing.assert_allclose(k["eyeBlinkLeft"], clip.arkit[:, 0])
    np.testing.assert_allclose(k["mouthSmileRight"], clip.arkit[:, 2])
    assert np.isnan(k["cheekPuff"]).all() and "arkit.cheekPuff" in ev.missing_sources
    assert "arkit.jawOpen" not in ev.missing_sources


def test_arkit_preset_without_weights_is_a_clear_error():
    with pytest.raises(M.MappingError, match="ARKit weights"):
        M.preset("arkit").evaluate(make_clip())


def test_custom_json_combines_sources_gain_offset_clamp(tmp_path):
    doc = {"facecore_mapping": 1, "extends": "fap",
           "head": {"target": "bone", "bone": "DEF-head", "gain": 0.5},
           "channels": [
               {"sources": {"fap.raise_l_i_eyebrow": 0.5, "fap.32": 0.5}, "key": "browInnerUp", "clamp": [0, 1]},
               {"source": "fap_units.open_jaw", "bone": "jaw", "axis": "x", "gain": 1e-3, "offset": 0.1},
               {"source": "fap.open_jaw", "key": "open_jaw", "drop": True},
           ]}
    p = tmp_path / "rig.json"
    p.write_text(json.dumps(doc))
    m = M.resolve(str(p), RANGES)
    assert "key:open_jaw" not in m.targets() and "key:raise_b_midlip" in m.targets()
    clip = make_clip()
    ev = m.evaluate(clip, RANGES)
    brow = np.clip(0.5 * clip.values[:, 30] / 600 + 0.5 * clip.values[:, 31] / 600, 0, 1)
    np.testing.assert_allclose(ev.channels["key:browInnerUp"], brow)
    np.testing.assert_allclose(ev.bone_axes()[("jaw", "x")], 1e-3 * clip.values[:, 2] + 0.1)
    # head gain 0.5 halves the rotation angle
    full = M.preset("fap", RANGES).evaluate(clip, RANGES).head
    ang_full = 2 * np.arccos(np.abs(full[:, 0]))
    ang_half = 2 * np.arccos(np.abs(ev.head[:, 0]))
    np.testing.assert_allclose(ang_half, 0.5 * ang_full, atol=1e-9)
    assert ev.head_spec.bone == "DEF-head"
    # round trip
    again = M.parse(M.to_json(m), "again", RANGES)
    assert again.targets() == m.targets()


@pytest.mark.parametrize("doc, match", [
    ({"facecore_mapping": 2}, "'facecore_mapping': expected 1"),
    ({"facecore_mapping": 1, "channels": [{"source": "fap.open_jaww", "key": "a"}]},
     r"channels\[0\]\.source: 'open_jaww' is not an MPEG-4 FAP"),
    ({"facecore_mapping": 1, "channels": [{"source": "fap.open_jaw", "key": "a", "gain": "x"}]},
     r"channels\[0\]\.gain: expected a number"),
    ({"facecore_mapping": 1, "channels": [{"source": "fap.open_jaw"}]}, r"channels\[0\]: give exactly one target"),
    ({"facecore_mapping": 1, "channels": [{"source": "arkit.blink", "key": "a"}]}, "not one of the 52 ARKit"),
    ({"facecore_mapping": 1, "channels": [{"source": "fap.open_jaw", "bone": "j", "axis": "w"}]}, r"\.axis"),
    ({"facecore_mapping": 1, "channels": [{"source": "fap.open_jaw", "key": "a", "clamp": [1, 0]}]}, "low 1.0 > high"),
    ({"facecore_mapping": 1, "head": {"target": "bone", "bone": "h"},
      "channels": [{"source": "fap.open_jaw", "bone": "h", "axis": "x"}]}, "already receives the head rotation"),
    ({"facecore_mapping": 1, "extends": "rigify"}, "'extends'"),
    ({"facecore_mapping": 1, "channels": [{"source": "fap.tongue_roll", "key": "t"}]}, "has no FDT range"),
])
def test_json_validation_names_file_and_key(tmp_path, doc, match):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(M.MappingError, match=match) as ei:
        M.load_json(p, RANGES)
    assert str(p) in str(ei.value)


def test_extends_fap_without_ranges_names_the_file(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"facecore_mapping": 1, "extends": "fap"}))
    with pytest.raises(M.MappingError, match=f"{p}: 'extends': .*FDT ranges"):
        M.load_json(p, None)


def test_json_file_errors(tmp_path):
    with pytest.raises(M.MappingError, match="no such mapping file"):
        M.load_json(tmp_path / "missing.json")
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(M.MappingError, match=f"{p}: not valid JSON"):
        M.load_json(p)


def test_name_matching_variants():
    assert canonical("eyeBlink_L") == canonical("EyeBlinkLeft") == canonical("eyeblink.left")
    assert canonical("mouthRollLower") != canonical("mouthRollLowerLeft")
    found, missing = match_names(["eyeBlinkLeft", "jawOpen", "cheekPuff", "open_jaw"],
                                 ["eyeBlink_L", "JawOpen", "Open_Jaw", "Basis"])
    assert found == {"eyeBlinkLeft": "eyeBlink_L", "jawOpen": "JawOpen", "open_jaw": "Open_Jaw"}
    assert missing == ["cheekPuff"]
    found, missing = match_names(["eyeBlinkLeft", "mouthSmileRight", "jawOpen"],
                                 ["head:eyeBlinkLeft", "blendShape1.mouthSmile_R", "Basis"])
    assert found == {"eyeBlinkLeft": "head:eyeBlinkLeft", "mouthSmileRight": "blendShape1.mouthSmile_R"}
    assert missing == ["jawOpen"]


def test_quaternion_helpers_roundtrip():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    np.testing.assert_allclose(rot.matrix_to_quat(rot.quat_to_matrix(q)), q, atol=1e-12)
    a, b = q[:25], q[25:]
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_mul(a, b)),
                               rot.quat_to_matrix(a) @ rot.quat_to_matrix(b), atol=1e-12)
    flipped = q.copy()
    flipped[1::2] *= -1
    cont = rot.make_continuous(flipped)
    assert (np.sum(cont[1:] * cont[:-1], axis=1) >= 0).all()


@pytest.mark.slow
def test_track_input_gives_the_avatar_the_arkit_weights_facecore_fap_writes(samples, tmp_path):
    """A TRACK.npz given to retarget / the add-on's Apply reaches an ARKit avatar with the weights ``facecore fap
    --arkit`` writes for it (FAPs from the neutral, then the FAP -> ARKit map: what bench_fidelity measures), not
    with the tracker's raw expression coefficients of the ARKit-named units."""
    from facecore.cli import main as cli
    from facecore.retarget import inputs
    from facecore.track import driver

    track = tmp_path / "carphone.npz"
    driver.track_to_file(samples("carphone"), track, end=90)
    assert cli(["fap", str(track), "-o", str(tmp_path / "c.fap"), "--arkit", str(tmp_path / "a.json")]) == 0
    doc = json.loads((tmp_path / "a.json").read_text())
    info = inputs.load(track)
    clip = info.clip
    assert clip.arkit_names == doc["names"]
    want = np.asarray(doc["weights"], dtype=np.float64)
    np.testing.assert_allclose(np.nan_to_num(clip.arkit), want, atol=1e-5)
    # the tracker's raw coefficients differ (no neutral, the MakeHuman-only units left out)
    # the head is taken relative to the neutral the estimator measured (the same frames as the FAPs' neutral)
    from facecore.fap import estimate
    _, rep = estimate.estimate(info.track)
    np.testing.assert_allclose(info.head_reference, rep.neutral.quaternion)
    raw = inputs.clip_from_track_basic(info.track)
    j = raw.arkit_names.index("jawOpen")
    assert np.nanmax(np.abs(raw.arkit[:, j] - want[:, doc["names"].index("jawOpen")])) > 0.05


# -- key bases (facecore.retarget.keybasis) ----------------------------------------------------------------------

def test_jaw_relative_keys_give_every_mix_of_the_fdt_fields():
    """The jaw-relative basis on the real FDT: open_jaw's key carries the six lower-lip fields (the lip point moves
    with 2.1), each outer lower-lip key its inner point; keys at T^-1 f sum to sum_i f_i field_i exactly for random
    FAP vectors; the plain basis is the identity."""
    from facecore import fdt as ffdt
    from facecore.retarget import keybasis as KB

    f = ffdt.load()
    ids = [int(k) for k in f.fap_ids]
    b = KB.jaw_relative(ids)
    assert b.carry[3] == {k: -1.0 for k in KB.LOWER_LIP}
    assert {j: b.carry[j] for j in KB.LOWER_LIP_OUTER} == {52: {5: 1.0}, 57: {10: 1.0}, 58: {11: 1.0}}
    assert b.moved() == {3, *KB.LOWER_LIP}
    fields = b.key_fields(ids, f.basis)
    B = np.asarray(f.basis, np.float64)
    i3, i5, i52 = ids.index(3), ids.index(5), ids.index(52)
    np.testing.assert_allclose(fields[i3], B[i3] - sum(B[ids.index(k)] for k in KB.LOWER_LIP), atol=1e-12)
    np.testing.assert_allclose(fields[i52], B[i52] + B[i5], atol=1e-12)
    np.testing.assert_array_equal(fields[i5], B[i5])
    rng = np.random.default_rng(3)
    vals = rng.uniform(-1500, 1500, (5, len(ids)))
    u = b.key_amounts(ids, vals)
    np.testing.assert_allclose(np.tensordot(u, fields, axes=1), np.tensordot(vals, B, axes=1), atol=1e-9)
    np.testing.assert_allclose(u[:, i52], vals[:, i52] + vals[:, i3])  # the outer lip relative to the jaw
    np.testing.assert_allclose(u[:, i5], vals[:, i5] - vals[:, i52])  # the inner lip relative to the outer
    np.testing.assert_array_equal(u[:, i3], vals[:, i3])
    assert KB.PLAIN.plain and KB.PLAIN.key_rows(ids) == {}
    np.testing.assert_array_equal(KB.PLAIN.key_fields(ids, B), B)


def test_fap_preset_converts_into_the_avatars_key_basis():
    """``preset("fap", ranges, basis)``: the converted keys are T^-1 f / upper bound (clamped), the others are as
    with plain keys; the mapping file it saves (and one that extends ``fap`` on that avatar) gives the same."""
    from facecore.retarget import keybasis as KB

    ranges = {3: (0.0, 1000.0), 5: (-700.0, 600.0), 52: (-800.0, 500.0), 19: (-500.0, 1024.0)}
    clip = make_clip()
    for k in (52,):
        clip.values[:, k - 1] = np.random.default_rng(1).uniform(-900, 400, clip.n_frames)
        clip.mask[:, k - 1] = True
    b = KB.jaw_relative(sorted(ranges))
    m = M.preset("fap", ranges, b)
    k = m.evaluate(clip, ranges).shape_keys()
    f3, f5, f52 = (clip.values[:, n - 1] for n in (3, 5, 52))
    np.testing.assert_allclose(k["open_jaw"], np.clip(f3 / 1000.0, 0, 1))
    np.testing.assert_allclose(k["raise_b_midlip_o"], np.clip((f52 + f3) / 500.0, -1.6, 1.0))
    np.testing.assert_allclose(k["raise_b_midlip"], np.clip((f5 - f52) / 600.0, -700 / 600, 1.0))
    plain = M.preset("fap", ranges).evaluate(clip, ranges).shape_keys()
    np.testing.assert_array_equal(k["close_t_l_eyelid"], plain["close_t_l_eyelid"])
    np.testing.assert_array_equal(M.preset("fap", ranges, KB.PLAIN).evaluate(clip, ranges).shape_keys()
                                  ["raise_b_midlip"], plain["raise_b_midlip"])
    saved = M.parse(json.loads(json.dumps(M.to_json(m))), "saved.json", ranges)
    np.testing.assert_allclose(saved.evaluate(clip, ranges).shape_keys()["raise_b_midlip"], k["raise_b_midlip"])
    ext = M.parse({"facecore_mapping": 1, "extends": "fap"}, "ext.json", ranges, b)
    np.testing.assert_allclose(ext.evaluate(clip, ranges).shape_keys()["raise_b_midlip_o"], k["raise_b_midlip_o"])


def test_key_basis_property_round_trips_and_bad_values_are_refused():
    from facecore.retarget import keybasis as KB

    b = KB.jaw_relative()
    assert KB.KeyBasis.from_json(b.to_json()) == b
    assert KB.KeyBasis.from_json(None) is KB.PLAIN and KB.KeyBasis.from_json("") is KB.PLAIN
    for bad in ("{", '{"carry": {}}', '{"name": "x", "carry": {"3": {"5": "a"}}}', '{"name": "x", "carry": [1]}',
                '{"name": "x", "carry": {"3": {"5": NaN}}}'):
        with pytest.raises(KB.KeyBasisError, match=KB.PROP):
            KB.KeyBasis.from_json(bad)

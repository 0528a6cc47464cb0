"""Headless bpy 5.0 tests of retargeting: ``facecore avatar`` / ``facecore retarget`` in-process, then the
saved .blend is re-opened and evaluated at several frames. Synthetic inputs with known ground truth:
FAP clips with ramps, tracks with known quaternions, and the synthetic stand-in avatar
(``facecore.retarget.avatar_spec.synthetic_sources``) until the real head model is built."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facecore.cli import main as cli
from facecore.fap import fapfile
from facecore.fap.clip import FapClip
from facecore.retarget import rotation as rot

FRAMES_TO_CHECK = (1, 7, 20, 33, 40)


def fap_clip(n=40):
    values = np.zeros((n, 68))
    mask = np.zeros((n, 68), bool)
    values[:, 2] = np.round(np.linspace(0, 1000, n))  # open_jaw
    values[:, 4] = np.round(np.linspace(-450, 450, n))  # raise_b_midlip (bidirectional)
    values[:, 18] = np.round(900 * np.sin(np.linspace(0, 3, n)))  # close_t_l_eyelid
    values[:, 47] = np.round(np.linspace(-20000, 25000, n))  # head_pitch AU
    values[:, 48] = np.round(np.linspace(30000, -40000, n))  # head_yaw
    values[:, 49] = np.round(np.linspace(-10000, 8000, n))  # head_roll
    mask[:, [2, 4, 18, 47, 48, 49]] = True
    return FapClip("ramps", 25.0, np.arange(n), values, mask)


def synthetic_track(n=40, seed=1):
    from facecore.track.trackfile import Track

    rng = np.random.default_rng(seed)
    eul = np.column_stack([np.linspace(-15, 20, n), np.linspace(25, -35, n), rng.uniform(-10, 10, n)])
    H = rot.euler_to_head_rotation(*np.radians(eul).T)
    q = rot.matrix_to_quat(rot.R0_FRONTAL @ H)
    q[5] = np.nan  # a lost frame
    status = np.zeros(n, np.int8)
    status[5] = 2
    names = ["jawOpen", "eyeBlinkLeft", "mh:smile"]
    expr = np.column_stack([np.linspace(0, 1, n), np.linspace(1, 0, n), np.zeros(n)]).astype(np.float32)
    return Track(video="synthetic.mp4", fps=25.0, width=640, height=480, focal_px=800.0, frame=np.arange(n),
                 time=np.arange(n) / 25.0, status=status, confidence=np.full(n, 0.9, np.float32), quaternion=q,
                 rotation_deg=eul, translation=translation(n),
                 expression=expr, identity=np.zeros(4, np.float32),
                 landmarks=np.zeros((n, 68, 2), np.float32), expression_names=names), H


def translation(n):
    """(n, 3) camera-frame head positions, mm: sideways, vertical and depth motion."""
    t = np.arange(n)
    return np.column_stack([30 * np.sin(t / 6), 10 * np.cos(t / 5), 600 + 2.0 * t])


def avatar_offset(T, ref):
    """Camera-frame mm -> Blender avatar-frame metres (x right = avatar +X, y down = -Z, z away = +Y)."""
    d = T - ref
    return np.array([d[0], d[2], -d[1]]) * 1e-3


def world_rotation(bpy, rig, bone):
    from facecore_blender.animation import world_head_rotation

    return np.array(world_head_rotation(rig, bone))


@pytest.fixture
def avatar_file(bpy_clean, tmp_path):
    path = tmp_path / "avatar.blend"
    assert cli(["avatar", "--out", str(path), "--synthetic"]) == 0
    return path


def stored_ranges_file(path):
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(path))
    return stored_ranges(bpy)


def stored_ranges(bpy):
    ob = bpy.data.objects["facecore_head"]
    return {int(k): v for k, v in json.loads(ob["facecore_fap_ranges"]).items()}


def test_retarget_fap_clip_keys_and_head_bone(bpy_clean, avatar_file, tmp_path):
    bpy = bpy_clean
    clip = fap_clip()
    fapfile.write_fap(clip, tmp_path / "ramps.fap")
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(tmp_path / "ramps.fap"), "--avatar", str(avatar_file), "--out", str(out),
                "--report", str(tmp_path / "rep.json")]) == 0
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert rep["apply"]["head"].startswith("bone 'head'")
    # the mapping used, saved as an editable file, reproduces the same targets
    assert cli(["retarget", str(tmp_path / "ramps.fap"), "--avatar", str(avatar_file), "--out", str(out),
                "--save-mapping", str(tmp_path / "used.json")]) == 0
    from facecore.retarget import mapping as M

    used = M.load_json(tmp_path / "used.json")
    assert used.head.bone == "head" and len(used.key_names()) == len(stored_ranges_file(avatar_file))
    assert sorted(rep["apply"]["keys"]) == ["close_t_l_eyelid", "open_jaw", "raise_b_midlip"]

    bpy.ops.wm.open_mainfile(filepath=str(out))
    ranges = stored_ranges(bpy)
    head = bpy.data.objects["facecore_head"]
    rig = bpy.data.objects["facecore_rig"]
    kb = head.data.shape_keys.key_blocks
    assert kb["raise_b_midlip"].slider_min < 0  # bidirectional key may go negative
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (1, 40)
    for f in FRAMES_TO_CHECK:
        scene.frame_set(f)
        i = f - 1
        for k, name in ((3, "open_jaw"), (5, "raise_b_midlip"), (19, "close_t_l_eyelid")):
            lo, hi = ranges[k]
            want = np.clip(clip.values[i, k - 1] / hi, min(0, lo / hi), 1.0)
            assert kb[name].value == pytest.approx(want, abs=1e-5), (f, name)
        H = rot.euler_to_head_rotation(*(clip.values[i, 47:50] * 1e-5))
        np.testing.assert_allclose(world_rotation(bpy, rig, "head"), rot.head_to_blender(H), atol=1e-4)
    # an unmapped key keeps its value
    assert kb["open_jaw"].value > 0 and kb["stretch_l_cornerlip"].value == 0.0


def test_retarget_track_head_matches_track_within_1e4(bpy_clean, avatar_file, tmp_path):
    bpy = bpy_clean
    track, H = synthetic_track()
    track.save(tmp_path / "take.npz")
    out = tmp_path / "take.blend"
    assert cli(["retarget", str(tmp_path / "take.npz"), "--avatar", str(avatar_file), "--out", str(out),
                "--mapping", "arkit"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = bpy.data.objects["facecore_rig"]
    kb = bpy.data.objects["facecore_head"].data.shape_keys.key_blocks
    for f in (1, 4, 12, 30, 40):
        bpy.context.scene.frame_set(f)
        np.testing.assert_allclose(world_rotation(bpy, rig, "head"), rot.head_to_blender(H[f - 1]), atol=1e-4)
        assert kb["jawOpen"].value == pytest.approx(track.expression[f - 1, 0], abs=1e-5)
        assert kb["eyeBlinkLeft"].value == pytest.approx(track.expression[f - 1, 1], abs=1e-5)
    # the lost frame 5 (scene frame 6) has no key: the rotation is interpolated between its neighbours
    fc = [c for c in _fcurves(rig.animation_data) if c.data_path.endswith("rotation_quaternion")][0]
    assert 6.0 not in [k.co[0] for k in fc.keyframe_points] and len(fc.keyframe_points) == 39


def _fcurves(ad):
    from bpy_extras import anim_utils

    return list(anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot).fcurves)


def _rigify_like_avatar(bpy, with_rig=True, drop_half=False):
    """A mesh with FAP keys (from the synthetic spec) and, optionally, a Rigify-style rig whose head
    bone ``DEF-head`` has a roll and points forward instead of up, under a rotated ``DEF-neck``."""
    from facecore.retarget.avatar_spec import build_spec, synthetic_sources
    from facecore_blender import avatar

    model, fdt = synthetic_sources()
    spec = build_spec(model, fdt)
    res = avatar.build(spec)
    rig = res.armature
    for ob in res.parts:
        ob.parent = None
        ob.modifiers.clear()
    bpy.data.objects.remove(rig)
    if drop_half:
        head = res.mesh
        names = [k.name for k in head.data.shape_keys.key_blocks][1:]
        for nm in names[::2]:
            head.shape_key_remove(head.data.shape_keys.key_blocks[nm])
    if not with_rig:
        return res.mesh, None
    arm = bpy.data.armatures.new("RIG")
    rig = bpy.data.objects.new("RIG", arm)
    bpy.context.scene.collection.objects.link(rig)
    rig.location = (0.3, -0.2, 0.1)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    neck = arm.edit_bones.new("DEF-neck")
    neck.head, neck.tail, neck.roll = (0, 0.05, -0.15), (0, 0.02, -0.08), 0.3
    hb = arm.edit_bones.new("DEF-head")
    hb.head, hb.tail, hb.roll = (0, 0.02, -0.08), (0.02, -0.12, -0.06), 1.1
    hb.parent = neck
    bpy.ops.object.mode_set(mode="OBJECT")
    res.mesh.parent = rig
    return res.mesh, rig


def test_rigify_style_rig_gives_same_world_rotation(bpy_clean, tmp_path):
    bpy = bpy_clean
    _rigify_like_avatar(bpy)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "rigify.blend"))
    track, H = synthetic_track()
    track.save(tmp_path / "take.npz")
    mapping = tmp_path / "rigify.json"
    mapping.write_text(json.dumps({"facecore_mapping": 1, "extends": "arkit",
                                   "head": {"target": "bone", "bone": "DEF-head"}}))
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(tmp_path / "take.npz"), "--avatar", str(tmp_path / "rigify.blend"),
                "--out", str(out), "--mapping", str(mapping), "--translation", "1"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = bpy.data.objects["RIG"]
    # bone axes differ from the world axes: the local quaternion is not the world rotation ...
    bpy.context.scene.frame_set(40)
    local = np.array(rig.pose.bones["DEF-head"].rotation_quaternion.to_matrix())
    assert np.abs(local - rot.head_to_blender(H[39])).max() > 0.1
    # ... but the world-space head rotation is the tracked one
    T = translation(40)
    pb = rig.pose.bones["DEF-head"]
    for f in (1, 10, 25, 40):
        bpy.context.scene.frame_set(f)
        np.testing.assert_allclose(world_rotation(bpy, rig, "DEF-head"), rot.head_to_blender(H[f - 1]), atol=1e-4)
        # --translation 1: the bone's head moves like the performer's head, relative to the first frame
        moved = np.array(rig.matrix_world @ pb.head) - np.array(rig.matrix_world @ pb.bone.head_local)
        np.testing.assert_allclose(moved, avatar_offset(T[f - 1], T[0]), atol=1e-5)


def test_mesh_only_avatar_gets_object_level_rotation(bpy_clean, tmp_path):
    bpy = bpy_clean
    head, _ = _rigify_like_avatar(bpy, with_rig=False)
    head.rotation_euler = (0.0, 0.0, 0.4)  # an avatar already turned in the scene
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "mesh.blend"))
    track, H = synthetic_track()
    track.save(tmp_path / "take.npz")
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(tmp_path / "take.npz"), "--avatar", str(tmp_path / "mesh.blend"),
                "--out", str(out), "--mapping", "arkit", "--report", str(tmp_path / "r.json"),
                "--translation", "2", "--neutral", "0", "3"]) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["apply"]["head"] == "object 'facecore_head' (+ translation)"
    assert any("object level" in n for n in rep["notes"])
    bpy.ops.wm.open_mainfile(filepath=str(out))
    ob = bpy.data.objects["facecore_head"]
    R0 = np.array(__import__("mathutils").Euler((0.0, 0.0, 0.4)).to_matrix())
    T = translation(40)
    ref = T[:4].mean(axis=0)  # --neutral 0 3
    H0 = np.mean(rot.matrix_to_quat(H[:4]), axis=0)
    Hn = rot.quat_to_matrix(H0 / np.linalg.norm(H0))
    for f in (1, 13, 40):
        bpy.context.scene.frame_set(f)
        Rw = np.array(ob.matrix_world.to_3x3())
        # the object turns by the head rotation (relative to the neutral frames) in its own avatar frame
        np.testing.assert_allclose(R0.T @ Rw, rot.head_to_blender(Hn.T @ H[f - 1]), atol=1e-4)
        # and moves by 2 x the tracked translation, expressed in its (turned) parent frame
        np.testing.assert_allclose(np.array(ob.location), R0 @ (2 * avatar_offset(T[f - 1], ref)), atol=1e-5)


def test_missing_half_the_keys_are_listed_and_the_rest_applied(bpy_clean, tmp_path):
    bpy = bpy_clean
    head, _ = _rigify_like_avatar(bpy, with_rig=True, drop_half=True)
    have = {k.name for k in head.data.shape_keys.key_blocks}
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "half.blend"))
    n, K = 30, 68
    values = np.zeros((n, K))
    mask = np.zeros((n, K), bool)
    from facecore.fap.synthetic import FAP_IDS, _range

    for k in FAP_IDS:  # every FAP of the table, value = 0.5 * upper bound
        values[:, k - 1] = 0.5 * _range(k)[1]
        mask[:, k - 1] = True
    fapfile.write_fap(FapClip("all", 25.0, np.arange(n), values, mask), tmp_path / "all.fap")
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(tmp_path / "all.fap"), "--avatar", str(tmp_path / "half.blend"), "--out", str(out),
                "--head", "none", "--report", str(tmp_path / "r.json")]) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    from facecore.fap import table

    all_names = {table.info(k).name for k in FAP_IDS}
    missing = set(rep["apply"]["missing_keys"])
    assert missing == all_names - have and len(missing) == len(all_names) // 2
    assert set(rep["apply"]["keys"]) == all_names & have
    assert any("lacks" in w for w in rep["warnings"])
    bpy.ops.wm.open_mainfile(filepath=str(out))
    bpy.context.scene.frame_set(10)
    kb = bpy.data.objects["facecore_head"].data.shape_keys.key_blocks
    for nm in all_names & have:
        assert kb[nm].value == pytest.approx(0.5, abs=2e-3), nm  # .fap stores integers


def test_existing_animation_survives(bpy_clean, avatar_file, tmp_path):
    bpy = bpy_clean
    bpy.ops.wm.open_mainfile(filepath=str(avatar_file))
    rig = bpy.data.objects["facecore_rig"]
    head = bpy.data.objects["facecore_head"]
    # existing animation: the rig walks along x (object location), the jaw key opens once
    rig.location = (0, 0, 0)
    rig.keyframe_insert("location", index=0, frame=1)
    rig.location = (2.0, 0, 0)
    rig.keyframe_insert("location", index=0, frame=41)
    kb = head.data.shape_keys.key_blocks["open_jaw"]
    kb.value = 0.7
    kb.keyframe_insert("value", frame=1)
    old_rig_action = rig.animation_data.action.name
    old_key_action = head.data.shape_keys.animation_data.action.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "animated.blend"))

    fapfile.write_fap(fap_clip(), tmp_path / "ramps.fap")
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(tmp_path / "ramps.fap"), "--avatar", str(tmp_path / "animated.blend"),
                "--out", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = bpy.data.objects["facecore_rig"]
    key = bpy.data.objects["facecore_head"].data.shape_keys
    for ad, old in ((rig.animation_data, old_rig_action), (key.animation_data, old_key_action)):
        assert ad.action.name != old
        act = bpy.data.actions[old]
        assert act.use_fake_user
        tracks = [t for t in ad.nla_tracks if t.name.startswith("facecore: previous")]
        assert tracks and tracks[0].strips[0].action == act
    # the walk (a channel the new action does not touch) still plays through the NLA
    bpy.context.scene.frame_set(21)
    assert rig.location.x == pytest.approx(1.0, abs=1e-4)
    # and the new face animation is on top
    assert key.key_blocks["open_jaw"].value == pytest.approx(fap_clip().values[20, 2] / 1024.0, abs=1e-3)


def test_retarget_errors_name_the_file(bpy_clean, avatar_file, tmp_path, capsys):
    bad = tmp_path / "corrupt.blend"
    bad.write_bytes(b"not a blend file at all")
    fapfile.write_fap(fap_clip(5), tmp_path / "c.fap")
    assert cli(["retarget", str(tmp_path / "c.fap"), "--avatar", str(bad), "--out", str(tmp_path / "o.blend")]) == 2
    assert str(bad) in capsys.readouterr().err
    (tmp_path / "bad.fap").write_text("2.1 x 25 1\n1 1 1\n")
    assert cli(["retarget", str(tmp_path / "bad.fap"), "--avatar", str(avatar_file),
                "--out", str(tmp_path / "o.blend")]) == 2
    assert "bad.fap" in capsys.readouterr().err
    assert cli(["retarget", str(tmp_path / "c.fap"), "--avatar", str(avatar_file), "--out", str(tmp_path / "o.blend"),
                "--mapping", str(tmp_path / "nope.json")]) == 2
    assert "nope.json" in capsys.readouterr().err


def test_export_glb_and_fbx(bpy_clean, avatar_file, tmp_path):
    fapfile.write_fap(fap_clip(10), tmp_path / "c.fap")
    for ext in ("glb", "fbx"):
        out = tmp_path / f"o.{ext}"
        assert cli(["retarget", str(tmp_path / "c.fap"), "--avatar", str(avatar_file),
                    "--out", str(tmp_path / "o.blend"), "--export", str(out)]) == 0
        assert out.stat().st_size > 1000
        if ext == "glb":  # the glTF JSON chunk carries the head rotation and morph-weight animation
            import struct

            data = out.read_bytes()
            n = struct.unpack_from("<I", data, 12)[0]
            doc = json.loads(data[20:20 + n])
            paths = {c["target"]["path"] for a in doc.get("animations", []) for c in a["channels"]}
            assert {"rotation", "weights"} <= paths, paths


@pytest.mark.slow
def test_retarget_video_tracks_once_and_caches(bpy_clean, avatar_file, tmp_path):
    from facecore.cli.demo import DEFAULT_CLIP
    from facecore.track.trackfile import Track

    out = tmp_path / "v.blend"
    args = ["retarget", str(DEFAULT_CLIP), "--avatar", str(avatar_file), "--out", str(out), "--mapping", "arkit",
            "--track-end", "10", "--focal", "444.4", "--report", str(tmp_path / "r.json")]
    assert cli(args) == 0
    cache = tmp_path / "v.track.npz"
    track = Track.load(cache)
    assert track.n_frames == 10
    stamp = cache.stat().st_mtime_ns
    assert cli(args) == 0 and cache.stat().st_mtime_ns == stamp  # re-apply: not re-tracked
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["frames"] == 10 and rep["apply"]["head"].startswith("bone")
    bpy_clean.ops.wm.open_mainfile(filepath=str(out))
    rig = bpy_clean.data.objects["facecore_rig"]
    ok = np.flatnonzero(track.usable())
    from facecore.fap import estimate

    hn = rot.camera_to_head_rotation(estimate.estimate(track)[1].neutral.quaternion[None])[0]
    H = hn.T @ rot.camera_to_head_rotation(track.quaternion)  # relative to the neutral pose (the default)
    for i in ok[[0, -1]]:
        bpy_clean.context.scene.frame_set(int(i) + 1)
        np.testing.assert_allclose(world_rotation(bpy_clean, rig, "head"), rot.head_to_blender(H[i]), atol=1e-4)
    # --head-frame camera: the rotation to the camera, as tracked
    cam = tmp_path / "cam.blend"
    assert cli([a if a != str(out) else str(cam) for a in args] + ["--head-frame", "camera"]) == 0
    bpy_clean.ops.wm.open_mainfile(filepath=str(cam))
    rig = bpy_clean.data.objects["facecore_rig"]
    Hc = rot.camera_to_head_rotation(track.quaternion)
    for i in ok[[0, -1]]:
        bpy_clean.context.scene.frame_set(int(i) + 1)
        np.testing.assert_allclose(world_rotation(bpy_clean, rig, "head"), rot.head_to_blender(Hc[i]), atol=1e-4)


# -- issue 13: right on real rigs ----------------------------------------------------------------------
# Ground truth: the synthetic track's head angles (pitch, yaw, roll). The avatar's world-space head
# rotation W (posed world rotation times the rest one inverted) is read back in Blender's character frame
# (+X its left, -Y forward, +Z up) and converted to MPEG-4 angles with the same convention.

def world_angles(W) -> np.ndarray:
    """World-space head rotation of a character standing Z-up facing -Y -> [pitch, yaw, roll] degrees."""
    M = rot.HEAD_TO_BLENDER
    return np.degrees(rot.head_rotation_to_euler(M.T @ np.asarray(W) @ M))


def assert_angles_follow(got, want, atol_deg=0.05):
    got, want = np.asarray(got), np.asarray(want)
    for j, name in enumerate(("pitch", "yaw", "roll")):
        r = np.corrcoef(got[:, j], want[:, j])[0, 1]
        assert r > 0.99, (name, r)
    np.testing.assert_allclose(got, want, atol=atol_deg)


def _bone_angles(bpy, path, bone, frames):
    bpy.ops.wm.open_mainfile(filepath=str(path))
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and bone in o.pose.bones and o.data.get("rig_id")
               or o.type == "ARMATURE" and bone in o.pose.bones)
    out = []
    for f in frames:
        bpy.context.scene.frame_set(f)
        out.append(world_angles(world_rotation(bpy, rig, bone)))
    return np.array(out), rig


def _track_file(tmp_path, n=40):
    track, H = synthetic_track(n)
    track.save(tmp_path / "take.npz")
    ok = [i for i in range(n) if np.isfinite(track.quaternion[i]).all()]
    return tmp_path / "take.npz", track, ok


def test_armature_rotated_90_about_x_turns_the_head_right_in_world(bpy_clean, tmp_path):
    """An FBX-style rig: Y-up armature data under an object rotation of 90 deg about X, a neck bone with a
    roll, the head bone its child. The head's world yaw/pitch/roll are the track's."""
    bpy = bpy_clean
    arm = bpy.data.armatures.new("FBX")
    rig = bpy.data.objects.new("FBX", arm)
    bpy.context.scene.collection.objects.link(rig)
    rig.rotation_euler = (np.pi / 2, 0.0, 0.0)
    rig.scale = (0.01, 0.01, 0.01)  # FBX in cm
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    neck = arm.edit_bones.new("Neck")
    neck.head, neck.tail, neck.roll = (0, 140, 0), (0, 155, 2), 0.4
    hb = arm.edit_bones.new("Head")
    hb.head, hb.tail, hb.roll, hb.parent = (0, 155, 2), (0, 172, 3), -0.7, neck
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "fbx.blend"))
    take, track, ok = _track_file(tmp_path)
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(take), "--avatar", str(tmp_path / "fbx.blend"), "--out", str(out),
                "--mapping", "arkit", "--bone", "Head"]) == 0
    got, _ = _bone_angles(bpy, out, "Head", [i + 1 for i in ok])
    assert_angles_follow(got, track.rotation_deg[ok])


def test_rotated_mesh_object_turns_right_in_world(bpy_clean, tmp_path):
    """An OBJ-style head: Y-up mesh data, the object rotated 90 deg about X by the importer and then turned
    0.5 rad about Z in the scene (facing sideways): the object-level head rotation turns it by the track's
    angles in its own character frame. Then the same head parented to a turned empty, rotated itself
    (``--head object`` names the child): converted through the parent chain."""
    import mathutils

    from facecore.retarget import inputs
    from facecore_blender import pipeline

    bpy = bpy_clean
    head, _ = _rigify_like_avatar(bpy, with_rig=False)
    head.rotation_euler = (np.pi / 2, 0.0, 0.5)  # XYZ: Rz(0.5) @ Rx(90)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "obj.blend"))
    take, track, ok = _track_file(tmp_path)
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(take), "--avatar", str(tmp_path / "obj.blend"), "--out", str(out),
                "--mapping", "arkit", "--head", "object", "--report", str(tmp_path / "r.json")]) == 0
    assert json.loads((tmp_path / "r.json").read_text())["apply"]["head"] == "object 'facecore_head'"
    facing = np.array(mathutils.Euler((0.0, 0.0, 0.5)).to_matrix())  # the character frame in world

    def angles(ob, rest):
        got = []
        for i in ok:
            bpy.context.scene.frame_set(i + 1)
            W = np.array(ob.matrix_world.to_3x3().normalized()) @ rest.T
            got.append(world_angles(facing.T @ W @ facing))
        return got

    bpy.ops.wm.open_mainfile(filepath=str(out))
    ob = bpy.data.objects["facecore_head"]
    assert ob.rotation_mode == "XYZ"  # kept: Euler channels
    assert_angles_follow(angles(ob, facing @ rot._axis_matrix(0, np.pi / 2)), track.rotation_deg[ok])

    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "obj.blend"))
    head = bpy.data.objects["facecore_head"]
    head.rotation_mode = "QUATERNION"
    head.rotation_quaternion = mathutils.Euler((np.pi / 2, 0.0, 0.0)).to_quaternion()
    root = bpy.data.objects.new("root", None)
    bpy.context.scene.collection.objects.link(root)
    root.rotation_euler = (0.0, 0.0, 0.5)
    root.scale = (2.0, 2.0, 2.0)
    head.parent = root
    bpy.context.view_layer.update()
    info = inputs.load(take)
    m = pipeline.resolve_mapping("arkit", None)
    rep, _ = pipeline.apply_input(info, m, pipeline.Targets(meshes=[head], head_object=head, head_mode="object"))
    assert rep.head == "object 'facecore_head'"
    rest = np.array(head.matrix_world.to_3x3().normalized())
    assert_angles_follow(angles(head, rest), track.rotation_deg[ok])


@pytest.fixture(scope="module")
def rigify_file(tmp_path_factory):
    """A Rigify human rig generated by Blender's bundled rigify add-on (the metarig stays in the file)."""
    import bpy  # noqa: I001 - bpy first: it puts addon_utils on the path
    import addon_utils

    path = tmp_path_factory.mktemp("rigify") / "rigify.blend"
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    addon_utils.enable("rigify", default_set=True)
    try:
        bpy.ops.object.armature_human_metarig_add()
        from facecore_blender.console import quiet_stdout

        with quiet_stdout():
            bpy.ops.pose.rigify_generate()
        bpy.ops.object.mode_set(mode="OBJECT")
        bpy.ops.wm.save_as_mainfile(filepath=str(path))
    finally:
        addon_utils.disable("rigify", default_set=True)
    return path


@pytest.mark.slow
def test_rigify_def_bone_uses_the_control_bone(bpy_clean, rigify_file, tmp_path, capsys):
    bpy = bpy_clean
    take, track, ok = _track_file(tmp_path)
    out = tmp_path / "out.blend"
    rep = tmp_path / "r.json"
    assert cli(["retarget", str(take), "--avatar", str(rigify_file), "--out", str(out), "--mapping", "arkit",
                "--bone", "DEF-spine.006", "--report", str(rep)]) == 0
    a = json.loads(rep.read_text())["apply"]
    assert a["head"] == "bone 'head' of 'rig'"
    assert any("DEF-spine.006" in n and "COPY_TRANSFORMS" in n and "'head'" in n for n in a["head_notes"])
    got, rig = _bone_angles(bpy, out, "DEF-spine.006", [i + 1 for i in ok])  # the deforming bone moves
    assert rig.name == "rig"
    assert_angles_follow(got, track.rotation_deg[ok])
    # a bone that does not exist: refused, the message names the generated rig (not the metarig)
    capsys.readouterr()
    assert cli(["retarget", str(take), "--avatar", str(rigify_file), "--out", str(tmp_path / "no.blend"),
                "--bone", "DEF-spine.066"]) == 2
    err = capsys.readouterr().err
    assert "armature 'rig' has no bone 'DEF-spine.066'" in err and "metarig" not in err, err
    assert "DEF-spine.006" in err  # suggested
    assert not (tmp_path / "no.blend").exists()


def test_euler_head_bone_keeps_its_mode_and_the_old_action_still_plays(bpy_clean, avatar_file, tmp_path):
    bpy = bpy_clean
    bpy.ops.wm.open_mainfile(filepath=str(avatar_file))
    rig = bpy.data.objects["facecore_rig"]
    pb = rig.pose.bones["head"]
    pb.rotation_mode = "YXZ"
    for f, x in ((1, 0.0), (21, 0.5), (41, 0.0)):  # a 28.65 deg nod about the bone's X
        pb.rotation_euler = (x, 0.0, 0.0)
        pb.keyframe_insert("rotation_euler", frame=f)
    old = rig.animation_data.action.name
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "nod.blend"))
    take, track, ok = _track_file(tmp_path)
    out = tmp_path / "out.blend"
    assert cli(["retarget", str(take), "--avatar", str(tmp_path / "nod.blend"), "--out", str(out),
                "--mapping", "arkit"]) == 0
    got, rig = _bone_angles(bpy, out, "head", [i + 1 for i in ok])
    pb = rig.pose.bones["head"]
    assert pb.rotation_mode == "YXZ"
    paths = {c.data_path for c in _fcurves(rig.animation_data)}
    assert 'pose.bones["head"].rotation_euler' in paths and not any("quaternion" in p for p in paths)
    assert_angles_follow(got, track.rotation_deg[ok])
    # the previous action plays from the NLA once the new one is taken off
    assert rig.animation_data.nla_tracks[0].strips[0].action.name == old
    rig.animation_data.action = None
    bpy.context.scene.frame_set(21)
    assert np.degrees(pb.rotation_euler.x) == pytest.approx(28.65, abs=0.01)


def test_nothing_applied_exits_nonzero(bpy_clean, tmp_path, capsys):
    bpy = bpy_clean
    bpy.data.objects.new("just_an_empty", None)
    bpy.context.scene.collection.objects.link(bpy.data.objects["just_an_empty"])
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "empty.blend"))
    take, _, _ = _track_file(tmp_path)
    capsys.readouterr()
    assert cli(["retarget", str(take), "--avatar", str(tmp_path / "empty.blend"), "--out",
                str(tmp_path / "o.blend"), "--mapping", "arkit"]) == 2
    err = capsys.readouterr().err
    assert "nothing applied" in err and "empty.blend" in err
    assert not (tmp_path / "o.blend").exists()


def _keyed_mesh(bpy, names):
    me = bpy.data.meshes.new("face")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    ob = bpy.data.objects.new("face", me)
    bpy.context.scene.collection.objects.link(ob)
    ob.shape_key_add(name="Basis")
    for n in names:
        ob.shape_key_add(name=n)
    return ob


def test_one_sided_channels_fan_out_and_undriven_keys_are_listed(bpy_clean):
    from facecore.retarget.mapping import Evaluation, HeadSpec
    from facecore_blender import animation

    bpy = bpy_clean
    ob = _keyed_mesh(bpy, ["browInnerUp_L", "browInnerUp_R", "cheekPuffLeft", "cheekPuffRight", "jawOpen",
                           "eyeBlink_L", "mouthClose.L", "customSmirk"])
    n = 10
    t = np.arange(n)
    ev = Evaluation(frames=t, fps=25.0, head=None, head_spec=HeadSpec("none"),
                    channels={"key:browInnerUp": t / 10, "key:cheekPuff": 1 - t / 10, "key:jawOpen": t / 20,
                              "key:eyeBlinkLeft": np.full(n, 0.3), "key:mouthClose": np.full(n, 0.2)})
    rep = animation.apply_evaluation(ev, meshes=[ob])
    assert rep.keys["browInnerUp"] == [("face", "browInnerUp_L"), ("face", "browInnerUp_R")]
    assert rep.keys["cheekPuff"] == [("face", "cheekPuffLeft"), ("face", "cheekPuffRight")]
    assert rep.missing_keys == ["mouthClose"]  # only one side on the avatar: not fanned out
    assert rep.undriven_keys == ["mouthClose.L", "customSmirk"]
    assert any("driven by nothing: mouthClose.L, customSmirk" in w for w in rep.warnings())
    kb = ob.data.shape_keys.key_blocks
    bpy.context.scene.frame_set(5)  # clip frame 4
    assert kb["browInnerUp_L"].value == pytest.approx(0.4, abs=1e-6) == kb["browInnerUp_R"].value
    assert kb["cheekPuffRight"].value == pytest.approx(0.6, abs=1e-6)


def test_apply_twice_names_the_kept_action_once(bpy_clean, avatar_file, tmp_path):
    from facecore.retarget import inputs
    from facecore_blender import pipeline

    bpy = bpy_clean
    bpy.ops.wm.open_mainfile(filepath=str(avatar_file))
    take, _, _ = _track_file(tmp_path)
    info = inputs.load(take)
    m = pipeline.resolve_mapping("arkit", None)
    t = pipeline.find_targets(m)
    first, _ = pipeline.apply_input(info, m, t)
    second, _ = pipeline.apply_input(info, m, t)
    assert len(second.previous_actions) > 1  # every animated datablock kept the first action
    assert second.summary().count(f"'{first.action}'") == 1, second.summary()


def test_24fps_scene_keys_on_whole_frames_and_range_set(bpy_clean, avatar_file, tmp_path):
    """The add-on's Apply on a 24 fps scene with a 30 fps track: the clip is resampled to the scene rate
    (whole frames, scene fps kept) and the scene range covers the clip; the head's world angles at scene
    frame s are the track's at clip time (s - 1) / 24."""
    import facecore_blender
    from facecore.retarget import resample

    bpy = bpy_clean
    facecore_blender.register()
    try:
        bpy.ops.wm.open_mainfile(filepath=str(avatar_file))
        track, _ = synthetic_track(60)
        track.fps = 30.0
        track.save(tmp_path / "t30.npz")
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 24, 1.0
        st = scene.facecore
        st.track_path, st.mapping = str(tmp_path / "t30.npz"), "arkit"
        st.armature, st.bone, st.mesh = bpy.data.objects["facecore_rig"], "head", bpy.data.objects["facecore_head"]
        assert bpy.ops.facecore.apply() == {"FINISHED"}
        assert (scene.render.fps, scene.render.fps_base) == (24, 1.0)
        last = 1 + int(np.floor(59 * 24 / 30))
        assert (scene.frame_start, scene.frame_end) == (1, last)
        rig = st.armature
        for c in _fcurves(rig.animation_data) + _fcurves(st.mesh.data.shape_keys.animation_data):
            co = np.array([k.co[0] for k in c.keyframe_points])
            assert np.all(co == np.round(co)) and co.max() <= last
        got, want = [], []
        for s in range(1, last + 1):
            p = (s - 1) * 30 / 24
            if not all(np.isfinite(track.quaternion[int(np.floor(p)):int(np.ceil(p)) + 1]).all(axis=1)):
                continue  # next to the lost frame
            scene.frame_set(s)
            got.append(world_angles(world_rotation(bpy, rig, "head")))
            want.append([np.interp(p, np.arange(60), track.rotation_deg[:, j]) for j in range(3)])
        assert len(got) > 40
        assert_angles_follow(got, want, atol_deg=0.1)
        assert resample  # the module under test is facecore.retarget.resample
    finally:
        facecore_blender.unregister()


def test_driven_head_bone_without_a_control_is_refused(bpy_clean, avatar_file, tmp_path, capsys):
    """A driver on the head bone's rotation overrides any key: no control bone turns it, so the retarget is
    refused (exit 2, nothing written) with a message naming the bone, the armature and the driver."""
    bpy = bpy_clean
    bpy.ops.wm.open_mainfile(filepath=str(avatar_file))
    rig = bpy.data.objects["facecore_rig"]
    fc = rig.driver_add('pose.bones["head"].rotation_quaternion', 1)
    fc.driver.type, fc.driver.expression = "SCRIPTED", "0.0"  # a simple expression: runs without Python
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "driven.blend"))
    take, _, _ = _track_file(tmp_path)
    capsys.readouterr()
    assert cli(["retarget", str(take), "--avatar", str(tmp_path / "driven.blend"), "--out", str(tmp_path / "o.blend"),
                "--mapping", "arkit"]) == 2
    err = capsys.readouterr().err
    assert "bone 'head' of armature 'facecore_rig' does not move when posed" in err, err
    assert "driver on rotation_quaternion[1]" in err and "--bone" in err
    assert not (tmp_path / "o.blend").exists()

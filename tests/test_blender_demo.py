"""``facecore demo``: the README's main command, end to end on the embedded performer clip.

* ``--use-truth`` (fast): the clip's ground-truth motion stands in for tracking (labelled as such);
  FAPs -> demo avatar -> demo.blend -> side-by-side pictures. The saved head bone must reproduce the
  ground-truth head rotation within 1e-4 and the FAP keys the FAP clip (value / upper range bound).
* real tracking of the first 24 frames (slow): the head bone follows the *track* within 1e-4.

The head rotation is relative to the performer's neutral head pose (the retarget default): the expected
rotation is ``Hn^T H`` with ``Hn`` the neutral the FAP estimator measures on the demo's track.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from facecore.retarget import rotation as rot

pytestmark = pytest.mark.slow


def _demo(out, *extra):
    return subprocess.run([sys.executable, "-m", "facecore", "demo", "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=900)


def _from_neutral(out, H):
    """``Hn^T H``: the head rotations ``H`` relative to the neutral pose the FAP estimator finds on the demo's track."""
    from facecore.fap import estimate
    from facecore.track.trackfile import Track

    _, rep = estimate.estimate(Track.load(out / "track.npz"))
    hn = rot.camera_to_head_rotation(rep.neutral.quaternion[None])[0]
    return hn.T @ H


def _check_blend(bpy, out, want_head_rot, frames):
    from facecore_blender.animation import world_head_rotation

    bpy.ops.wm.open_mainfile(filepath=str(out / "demo.blend"))
    rig = bpy.data.objects["facecore_rig"]
    for f in frames:
        bpy.context.scene.frame_set(f + 1)
        np.testing.assert_allclose(np.array(world_head_rotation(rig, "head")), rot.head_to_blender(want_head_rot[f]),
                                   atol=1e-4)


def test_demo_with_ground_truth_stand_in(bpy_clean, tmp_path):
    import cv2

    from facecore.cli.demo import DEFAULT_CLIP
    from facecore.fap import fapfile

    out = tmp_path / "demo"
    r = _demo(out, "--use-truth", "--pictures", "2", "--frames", "48")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "STAND-IN" in r.stdout
    led = json.loads((out / "demo.json").read_text())
    assert led["stand_ins"] and "accuracy_vs_ground_truth" not in led
    img = cv2.imread(str(out / "side_by_side.png"))
    assert img.shape == (2 * 240, 2 * 320, 3)
    truth = json.loads(DEFAULT_CLIP.with_suffix(".json").read_text())
    H = rot.euler_to_head_rotation(*np.radians(np.asarray(truth["rotation_deg"])[:48]).T)
    _check_blend(bpy_clean, out, _from_neutral(out, H), (0, 10, 24, 47))
    # FAP keys = the FAP clip in the avatar's key basis (T^-1 f) / the avatar's stored upper bounds
    clip = fapfile.read(out / "clip.fap")
    head = bpy_clean.data.objects["facecore_head"]
    ranges = {int(k): v for k, v in json.loads(head["facecore_fap_ranges"]).items()}
    kb = head.data.shape_keys.key_blocks
    from facecore.fap import table
    from facecore.retarget import keybasis

    basis = keybasis.KeyBasis.from_json(head.get(keybasis.PROP))
    assert basis.name == "jaw_relative"
    ids = sorted(ranges)
    checked = 0
    for f in (20, 30):
        bpy_clean.context.scene.frame_set(f + 1)
        u = dict(zip(ids, basis.key_amounts(ids, np.nan_to_num(clip.values[f, np.array(ids) - 1]))))
        for k, (lo, hi) in ranges.items():
            name = table.info(k).name
            if name in kb and clip.mask[f, k - 1]:
                want = np.clip(u[k] / hi, min(0.0, lo / hi), 1.0)
                # the .fap file holds whole FAP units: 0.5 unit of rounding of each of the (up to two) FAPs of a key
                assert kb[name].value == pytest.approx(want, abs=2e-3 + 1.0 / hi), (f, name)
                checked += 1
    assert checked > 40
    assert kb["open_jaw"].value > 0.05  # frame 30: the performer's jaw is open (jawOpen ~0.63)


def test_demo_real_tracking(bpy_clean, tmp_path):
    from facecore.track.trackfile import Track

    out = tmp_path / "demo"
    r = _demo(out, "--frames", "24", "--pictures", "1")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    led = json.loads((out / "demo.json").read_text())
    assert not led["stand_ins"], led
    acc = led["accuracy_vs_ground_truth"]
    assert acc["frames"] == 24 and acc["frames_tracked"] >= 20
    t = Track.load(out / "track.npz")
    ok = np.flatnonzero(t.usable())
    H = rot.camera_to_head_rotation(t.quaternion)
    _check_blend(bpy_clean, out, _from_neutral(out, H), ok[[0, len(ok) // 2, -1]])

"""Render the demo "performer" clip from the CC0 head model, with known ground truth.

``python -m facecore_blender.democlip OUTDIR`` writes ``OUTDIR/performer.mp4`` (320x240, 24 fps,
mp4v) and ``OUTDIR/performer.json`` (per-frame ground truth). The performer is the head model with a
fixed random identity (so it is not the demo avatar's mean face), lips/brows/iris materials, rendered
with Workbench (fast headless) by a frontal camera. Its motion: head yaw +-20 deg, pitch +-8 deg, roll
+-5 deg (MPEG-4 signs, degrees, relative to frontal), a jaw opening, a blink and a smile (ARKit weights).

Ground truth in ``performer.json``: ``fps``, ``size``, ``focal_px`` (pinhole focal length of the
render camera), ``rotation_deg`` (F, 3) ``[pitch, yaw, roll]``, ``arkit`` {name: (F,)} and the identity
seed. The committed clip in ``facecore/data/demo/`` was made with this module.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import bpy
import numpy as np

N_FRAMES = 120
FPS = 24
SIZE = (320, 240)
ID_SEED = 7


def motion(n: int = N_FRAMES, fps: float = FPS):
    """``(rotation_deg (n, 3), arkit {name: (n,)})`` of the performer."""
    t = np.arange(n) / fps
    rot = np.column_stack([8.0 * np.sin(2 * np.pi * t / 2.7), 20.0 * np.sin(2 * np.pi * t / 4.0),
                           5.0 * np.sin(2 * np.pi * t / 3.3)])

    def bump(a, b, peak):
        f = np.arange(n, dtype=float)
        return np.clip(peak * np.sin(np.pi * np.clip((f - a) / (b - a), 0, 1)), 0, 1)

    arkit = {"jawOpen": bump(18, 46, 0.7), "eyeBlinkLeft": bump(58, 66, 1.0), "eyeBlinkRight": bump(58, 66, 1.0),
             "mouthSmileLeft": bump(68, 94, 0.8), "mouthSmileRight": bump(68, 94, 0.8)}
    return rot, arkit


class _Performer:
    """The head model with a fixed identity offset (duck-types what ``build_spec`` reads)."""

    def __init__(self, model, seed: int):
        self._m = model
        rng = np.random.default_rng(seed)
        a = model.sample_identity(rng, scale=1.0, n_components=min(10, model.n_id))
        self.mean = model.shape(a_id=a)
        self.seed = seed

    def __getattr__(self, name):
        return getattr(self._m, name)

    def fp_positions(self, shape=None, names=None):
        return self._m.fp_positions(self.mean if shape is None else shape, names)


def render(out_dir, n: int = N_FRAMES) -> dict:
    from facecore import model as hm
    from facecore import video
    from facecore.retarget import avatar_spec as S
    from facecore.retarget import rotation as rotm
    from facecore.retarget.mapping import Evaluation, HeadSpec

    from . import animation, avatar, render as rnd

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    spec = S.build_spec(_Performer(hm.load(), ID_SEED), None, source=f"performer (hm08, identity seed {ID_SEED})")
    res = avatar.build(spec, scene)
    rot_deg, arkit = motion(n)
    H = rotm.euler_to_head_rotation(*np.radians(rot_deg).T)
    ev = Evaluation(frames=np.arange(n), fps=float(FPS), channels={f"key:{k}": v for k, v in arkit.items()},
                    head=rotm.make_continuous(rotm.matrix_to_quat(H)), head_spec=HeadSpec("bone", res.bone))
    animation.apply_evaluation(ev, meshes=res.parts, armature=res.armature, scene=scene, action_name="performer")
    rnd.setup(scene, *SIZE)
    cam = rnd.frame_camera(scene, res.parts, margin=1.3)
    scene.frame_start, scene.frame_end = 1, n
    frames_dir = out_dir / "_frames"
    paths = rnd.render_frames(scene, range(1, n + 1), frames_dir, prefix="performer")
    import cv2

    mp4 = out_dir / "performer.mp4"
    with video.writer(mp4, fps=FPS, size=SIZE, fourcc="mp4v") as w:
        for p in paths:
            w.write(cv2.imread(str(p)))
    for p in paths:
        p.unlink()
    frames_dir.rmdir()
    focal_px = cam.data.lens / cam.data.sensor_width * SIZE[0]
    truth = {"video": mp4.name, "fps": FPS, "size": list(SIZE), "frames": n, "focal_px": focal_px,
             "camera_distance_m": float(-cam.location[1]), "identity_seed": ID_SEED,
             "rotation_deg": np.round(rot_deg, 6).tolist(),
             "arkit": {k: np.round(v, 6).tolist() for k, v in arkit.items()},
             "note": "rendered by facecore_blender.democlip from the CC0 MakeHuman hm08 head (Workbench)"}
    (out_dir / "performer.json").write_text(json.dumps(truth) + "\n")
    return truth


if __name__ == "__main__":
    print(render(sys.argv[1] if len(sys.argv) > 1 else "."))

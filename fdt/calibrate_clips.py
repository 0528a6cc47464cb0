"""Rendered clips of the head model with known head pose and expression (ground truth for calibration and for
the tracker's acceptance, issue 5).

A clip is the head model with identity ``seed`` (``identity_seed`` of the demo performer's recipe:
``sample_identity(default_rng(seed), 1.0, 10 components)``; the demo clip uses seed 7), animated with head
rotations ``rot_deg`` (F, 3) ``[pitch, yaw, roll]`` (MPEG-4 signs, degrees, relative to frontal) and ARKit
expression weights (0..1 per frame), rendered 320x240 with Blender Workbench (headless ``bpy``) by the demo
clip's frontal camera (``facecore_blender.render.frame_camera``, margin 1.3).

Frames are cached by a content hash (recipe + head model) under ``facecore.paths.cache_dir("renders")``; a
cached clip loads in well under a second, a fresh one costs ~0.2 s per frame.

    clip = render_clip(201, rot_deg, {"jawOpen": w})   # -> Clip(images BGR uint8, focal_px, rot_deg, arkit)
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SIZE = (320, 240)
ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Clip:
    images: list  # (H, W, 3) uint8 BGR per frame
    focal_px: float
    rot_deg: np.ndarray  # (F, 3) [pitch, yaw, roll] degrees
    arkit: dict  # name -> (F,) weights 0..1
    seed: int


def _render(seed: int, rot_deg: np.ndarray, arkit: dict, out_dir: Path, *, purpose: str = "rendered clip",
            prefix: str = "frame", action: str = "clip") -> dict:
    """Render the head of identity ``seed`` with per-frame ``rot_deg`` ``[pitch, yaw, roll]`` degrees and ARKit
    weights ``arkit`` (name -> (F,)) into ``out_dir/<prefix>NNNN.png`` (Workbench, ``SIZE``). Returns the file
    names and the render camera's focal length in pixels. Runs in a process with bpy."""
    import bpy

    from facecore import model as hm
    from facecore.retarget import avatar_spec as S
    from facecore.retarget import rotation as rotm
    from facecore.retarget.mapping import Evaluation, HeadSpec
    from facecore_blender import animation, avatar, render as rnd
    from facecore_blender.democlip import _Performer

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    spec = S.build_spec(_Performer(hm.load(), seed), None, source=f"{purpose} (hm08, identity seed {seed})")
    res = avatar.build(spec, scene)
    n = len(rot_deg)
    H = rotm.euler_to_head_rotation(*np.radians(rot_deg).T)
    ev = Evaluation(frames=np.arange(n), fps=24.0, channels={f"key:{k}": np.asarray(v, float) for k, v in arkit.items()},
                    head=rotm.make_continuous(rotm.matrix_to_quat(H)), head_spec=HeadSpec("bone", res.bone))
    animation.apply_evaluation(ev, meshes=res.parts, armature=res.armature, scene=scene, action_name=action)
    rnd.setup(scene, *SIZE)
    scene.frame_set(1)
    cam = rnd.frame_camera(scene, res.parts, margin=1.3)
    scene.frame_start, scene.frame_end = 1, n
    paths = rnd.render_frames(scene, range(1, n + 1), out_dir, prefix=prefix)
    return {"paths": [p.name for p in paths], "focal_px": cam.data.lens / cam.data.sensor_width * SIZE[0]}


def clip_key(seed: int, rot_deg, arkit: dict) -> str:
    h = hashlib.sha256()
    h.update(json.dumps([1, seed, np.round(np.asarray(rot_deg, float), 6).tolist(),
                         {k: np.round(np.asarray(v, float), 6).tolist() for k, v in sorted(arkit.items())},
                         SIZE]).encode())
    h.update((ROOT / "facecore" / "data" / "head_model.npz").read_bytes())
    return h.hexdigest()[:20]


def render_clip(seed: int, rot_deg, arkit: dict | None = None) -> Clip:
    """Render (or load from the cache) a clip; see the module docstring."""
    import cv2

    from facecore.paths import cache_dir

    rot_deg = np.asarray(rot_deg, float)
    arkit = {k: np.asarray(v, float) for k, v in (arkit or {}).items()}
    d = cache_dir("renders", f"clip_{seed}_{clip_key(seed, rot_deg, arkit)}")
    meta = d / "meta.json"
    if not meta.exists():
        info = _render(seed, rot_deg, arkit, d)
        meta.write_text(json.dumps(info))
    info = json.loads(meta.read_text())
    images = [cv2.imread(str(d / p)) for p in info["paths"]]
    if any(im is None for im in images):
        raise FileNotFoundError(f"{d}: a cached frame is missing or unreadable; delete the directory to re-render")
    return Clip(images, float(info["focal_px"]), rot_deg, arkit, seed)


def motion(n: int, seed: int, fps: float = 24.0, amp=(10.0, 25.0, 6.0)):
    """A smooth head-pose and expression trajectory: ``(rot_deg (n, 3), arkit {name: (n,)})``.

    Sums of two sinusoids per axis with random periods/phases (amplitudes ``amp`` degrees pitch/yaw/roll), a
    jaw opening, a blink and a smile at random times, neutral frames in between."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    rot = np.zeros((n, 3))
    for k in range(3):
        for w in (0.7, 0.3):
            per = rng.uniform(2.0, 5.0)
            rot[:, k] += w * amp[k] * np.sin(2 * np.pi * t / per + rng.uniform(0, 2 * np.pi))

    def bump(a, b, peak):
        f = np.arange(n, dtype=float)
        return np.clip(peak * np.sin(np.pi * np.clip((f - a) / (b - a), 0, 1)), 0, 1)

    slots = np.sort(rng.choice(np.arange(4), 3, replace=False)) * (n // 4) + rng.integers(2, max(3, n // 12), 3)
    jl, bl, sl = int(n // 5), int(n // 14) + 4, int(n // 5)
    arkit = {"jawOpen": bump(slots[0], slots[0] + jl, rng.uniform(0.5, 0.8)),
             "eyeBlinkLeft": bump(slots[1], slots[1] + bl, 1.0),
             "eyeBlinkRight": bump(slots[1], slots[1] + bl, 1.0),
             "mouthSmileLeft": bump(slots[2], slots[2] + sl, rng.uniform(0.5, 0.8)),
             "mouthSmileRight": bump(slots[2], slots[2] + sl, rng.uniform(0.5, 0.8))}
    return rot, arkit


def track_clip(clip: Clip, config=None):
    """Run ``facecore.track.Tracker`` over the clip's frames: ``(rotation_deg (F, 3), expression (F, K), names)``."""
    from facecore.track.tracker import Tracker, TrackerConfig

    cfg = config or TrackerConfig()
    if cfg.focal_px is None:
        cfg.focal_px = clip.focal_px
    tr = Tracker(SIZE[0], SIZE[1], config=cfg)
    rot, exp = [], []
    for i, im in enumerate(clip.images):
        r = tr.process(im, index=i, time=i / 24.0)
        rot.append(r.rotation_deg)
        exp.append(r.expression)
    return np.array(rot, float), np.array(exp, float), list(tr.model.exp_names)


def pnp_baseline(clip: Clip):
    """Per-frame landmarks (Haar detection + 68-point predictor from the box) + PnP on the inner landmarks of the
    mean head: ``rotation_deg (F, 3)`` (NaN where no face was detected)."""
    from facecore import model as hm
    from facecore.landmarks import FaceDetector, ShapePredictor
    from facecore.track.camera import Camera
    from facecore.track.deformable import DeformableModel
    from facecore.track.pose import matrix_to_euler, solve_pnp

    dm = DeformableModel.from_head_model(hm.load(resolution="tracking"))
    X = dm.mean[dm.lm_tri[17:]]
    X = np.einsum("nc,ncd->nd", dm.lm_bary[17:], dm.mean[dm.lm_tri[17:]])
    cam = Camera.for_image(SIZE[0], SIZE[1], focal_px=clip.focal_px)
    sp, det = ShapePredictor.load(), FaceDetector()
    out = np.full((len(clip.images), 3), np.nan)
    for i, im in enumerate(clip.images):
        g = im.mean(2).astype(np.uint8)
        d = det.detect_one(g)
        if d is None:
            continue
        lm = np.asarray(sp.predict(g, d.box, mode="subpixel"), float)
        R, _, _, _ = solve_pnp(X, lm[17:], cam)
        out[i] = matrix_to_euler(R)
    return out


def rotation_errors(est_deg, true_deg) -> np.ndarray:
    """(F,) geodesic angle (degrees) between estimated and true head rotations; NaN where not estimated."""
    from facecore.track.pose import euler_to_matrix

    out = np.full(len(true_deg), np.nan)
    for i, (e, t) in enumerate(zip(est_deg, true_deg)):
        if np.isfinite(e).all():
            Ra, Rb = euler_to_matrix(e), euler_to_matrix(t)
            out[i] = np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))
    return out


def expression_correlations(exp, names, arkit: dict) -> dict:
    """Pearson correlation of each animated ARKit weight with the tracked coefficient of the same name."""
    out = {}
    for k, v in arkit.items():
        if k in names and np.std(v) > 0:
            e = exp[:, names.index(k)]
            ok = np.isfinite(e)
            out[k] = float(np.corrcoef(e[ok], v[ok])[0, 1]) if np.std(e[ok]) > 0 else 0.0
    return out


def main(argv=None) -> int:
    """``python -m fdt.calibrate_clips SEED [N_FRAMES]``: render (cache) the ``motion(N, SEED)`` clip."""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print(main.__doc__, file=sys.stderr)
        return 2
    seed, n = int(args[0]), int(args[1]) if len(args) > 1 else 96
    rot, arkit = motion(n, seed)
    clip = render_clip(seed, rot, arkit)
    print(f"seed {seed}: {len(clip.images)} frames, focal {clip.focal_px:.2f} px")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

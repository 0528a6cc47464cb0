"""Rendered clips with known eyeball rotation (gaze), for the gaze stage (``facecore.track.gaze``).

The scene, performer, camera, look and truth (head pose, 68 landmarks) are those of
``groundtruth.rendered_clips._render`` with the Cycles look of ``groundtruth.render_cycles``, unchanged. The eyes
there are a procedural sclera / iris / pupil shader driven by the per-vertex attribute ``facecore_eye_dir`` (each
eyeball vertex's direction from the eyeball centre, head frame; the iris is the disc around +z). Here, before each
frame is rendered, that attribute is rotated by the frame's gaze ``G``: ``d' = G^T d``, so the iris disc is centred
on the eyeball direction ``G e_z``, i.e. the iris and pupil turned on the eyeball by the known angles. (The
eyeball's geometry keeps its cornea bulge at the front; only where the iris is drawn on it moves.)

``G = Ry(yaw) Rx(pitch)`` in the head frame (MPEG-4: +x the face's own left, +y up, +z forward), so the gaze
direction ``g = G e_z`` has ``yaw = atan2(g_x, g_z)`` (> 0 towards the face's left) and
``pitch = atan2(-g_y, hypot(g_x, g_z))`` (> 0 down): the signs of FAPs 23-26 and of ``facecore.track.gaze``.
Both eyes get the same gaze (a conjugate eye movement, no vergence).

Clips are cached under ``facecore.paths.cache_dir("renders")`` by the key of the scene
(``rendered_clips.clip_key``) plus the gaze schedule and this module's code (``cachekey.code_digest``).

    .venv/bin/python -m groundtruth.gaze_clips SEED [N]    # render (cache) gaze_motion(N, SEED)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from groundtruth.cachekey import code_digest

ATTRIBUTE = "facecore_eye_dir"


def gaze_motion(n: int, seed: int, fps: float = 24.0):
    """``(rot_deg (n, 3), gaze_deg (n, 2) [yaw, pitch], arkit {name: (n,)})``: a slow head motion (pitch +-6,
    yaw +-12, roll +-3 deg), a gaze sweeping yaw +-22 deg and pitch +-12 deg on other periods, and one blink of
    both eyes (lids closed at its middle frame)."""
    from groundtruth.rendered_clips import motion

    rot, _ = motion(n, seed, fps, amp=(6.0, 12.0, 3.0))
    rng = np.random.default_rng(seed + 1000)
    t = np.arange(n) / fps
    gaze = np.stack([22.0 * np.sin(2 * np.pi * t / rng.uniform(1.6, 2.2) + rng.uniform(0, 2 * np.pi)),
                     12.0 * np.sin(2 * np.pi * t / rng.uniform(1.1, 1.5) + rng.uniform(0, 2 * np.pi))], axis=1)
    f = np.arange(n, dtype=float)
    a = int(0.75 * n)
    blink = np.clip(np.sin(np.pi * np.clip((f - a) / 6.0, 0, 1)), 0, 1)
    return rot, gaze, {"eyeBlinkLeft": blink, "eyeBlinkRight": blink}


def gaze_matrix(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """``G = Ry(yaw) Rx(pitch)`` (3, 3), head frame (module docstring)."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return Ry @ Rx


def _with_gaze(run, gaze_deg: np.ndarray):
    """Run ``run()`` (a ``rendered_clips._render`` call) with each frame's eye attribute turned by its gaze: the
    Cycles set-up is followed by reading each eyeball's base directions, and frames are rendered one at a time,
    the attribute rotated first."""
    from facecore_blender import render as rnd
    from groundtruth import render_cycles

    eyes = []
    setup, render_frames = render_cycles.setup, rnd.render_frames

    def setup_and_read(scene, res, model, camera, **kw):
        out = setup(scene, res, model, camera, **kw)
        for ob in res.parts[1:]:
            a = ob.data.attributes.get(ATTRIBUTE)
            if a is not None:
                d = np.empty(3 * len(a.data), np.float32)
                a.data.foreach_get("vector", d)
                eyes.append((ob, d.reshape(-1, 3).astype(np.float64)))
        return out

    def frames_with_gaze(scene, frames, out_dir, prefix="avatar"):
        if len(eyes) != 2:
            raise RuntimeError(f"gaze clip: found {len(eyes)} eyeballs with '{ATTRIBUTE}', expected 2")
        paths = []
        for fr in frames:
            G = gaze_matrix(*gaze_deg[int(fr) - 1])
            for ob, d0 in eyes:
                ob.data.attributes[ATTRIBUTE].data.foreach_set("vector", (d0 @ G).astype(np.float32).ravel())
                ob.data.update()
            paths += render_frames(scene, [fr], out_dir, prefix=prefix)
        return paths

    render_cycles.setup, rnd.render_frames = setup_and_read, frames_with_gaze
    try:
        return run()
    finally:
        render_cycles.setup, rnd.render_frames = setup, render_frames


def gaze_clip_dir(seed: int, rot_deg, gaze_deg, arkit: dict) -> Path:
    """The cache folder of a gaze clip (created)."""
    from facecore.paths import cache_dir
    from groundtruth import rendered_clips as C

    h = hashlib.sha256(C.clip_key(seed, rot_deg, arkit, "cycles", "heldout").encode())
    h.update(json.dumps(np.round(np.asarray(gaze_deg, float), 6).tolist()).encode())
    for fn in (_with_gaze, gaze_matrix):
        h.update(code_digest(fn))
    return cache_dir("renders", f"gaze_{seed}_{h.hexdigest()[:20]}")


def render_gaze_clip(seed: int, rot_deg, gaze_deg, arkit: dict | None = None):
    """Render (or load from the cache) a Cycles clip of the held-out performer ``seed`` with head rotation
    ``rot_deg`` (F, 3) and gaze ``gaze_deg`` (F, 2) ``[yaw, pitch]`` degrees; returns a
    ``groundtruth.rendered_clips.Clip`` (its ``info["gaze_deg"]`` holds the gaze). Needs bpy when not cached."""
    from groundtruth import rendered_clips as C

    rot_deg = np.asarray(rot_deg, float)
    gaze_deg = np.asarray(gaze_deg, float)
    arkit = {k: np.asarray(v, float) for k, v in (arkit or {}).items()}
    if gaze_deg.shape != (len(rot_deg), 2):
        raise ValueError(f"gaze_deg must be ({len(rot_deg)}, 2), got {gaze_deg.shape}")
    d = gaze_clip_dir(seed, rot_deg, gaze_deg, arkit)

    def render():
        verts = C.identity_vertices(seed, "heldout")
        info = _with_gaze(lambda: C._render(seed, rot_deg, arkit, d, purpose="gaze clip", renderer="cycles",
                                            vertices=verts, identity="heldout", truth=True), gaze_deg)
        info["gaze_deg"] = gaze_deg.tolist()
        return info

    info, images = C.cached_render(d, render)
    small = {k: v for k, v in info.items() if k not in ("lm2d", "T", "R", "paths")}
    return C.Clip(images, float(info["focal_px"]), rot_deg, arkit, seed, np.asarray(info["lm2d"], float),
                  np.asarray(info["T"], float), np.asarray(info["R"], float), "cycles", "heldout", small)


def main(argv=None) -> int:
    """``python -m groundtruth.gaze_clips SEED [N]``: render (cache) the ``gaze_motion(N, SEED)`` clip."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m groundtruth.gaze_clips", description=main.__doc__)
    ap.add_argument("seed", type=int)
    ap.add_argument("n", type=int, nargs="?", default=48)
    args = ap.parse_args(argv)
    rot, gaze, arkit = gaze_motion(args.n, args.seed)
    try:
        clip = render_gaze_clip(args.seed, rot, gaze, arkit)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"seed {args.seed}: {len(clip.images)} gaze frames, {clip.info.get('seconds_per_frame', 0):.2f} s/frame "
          f"when rendered ({clip.info.get('key', '')})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

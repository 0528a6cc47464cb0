"""Small headless renders of the avatar (Workbench by default, EEVEE optional) for previews/demos."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from .console import quiet_stderr, quiet_stdout


def setup(scene, width: int = 320, height: int = 240, engine: str = "BLENDER_WORKBENCH"):
    """Configure ``scene`` for a small still render: PNG RGB, Standard view transform, the engine."""
    r = scene.render
    r.engine = engine
    r.resolution_x, r.resolution_y, r.resolution_percentage = int(width), int(height), 100
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    if engine == "BLENDER_WORKBENCH":
        sh = scene.display.shading
        sh.light = "STUDIO"
        sh.color_type = "MATERIAL"
    if scene.world is None:
        scene.world = bpy.data.worlds.new("facecore_world")
    scene.world.color = (0.18, 0.18, 0.2)


def render_frames(scene, frames, out_dir, prefix: str = "avatar") -> list[Path]:
    """Render scene frames ``frames`` to ``out_dir/prefix_NNNN.png`` (needs ``scene.camera``)."""
    if scene.camera is None:
        raise RuntimeError("the scene has no camera to render from")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in frames:
        scene.frame_set(int(f))
        p = out_dir / f"{prefix}_{int(f):04d}.png"
        scene.render.filepath = str(p)
        with quiet_stdout(), quiet_stderr():
            bpy.ops.render.render(write_still=True, scene=scene.name)
        paths.append(p)
    return paths


def frame_camera(scene, objects, margin: float = 1.25):
    """Point ``scene.camera`` (created if missing) at ``objects`` from the front (-Y), framing them."""
    import mathutils

    pts = [ob.matrix_world @ mathutils.Vector(c) for ob in objects for c in ob.bound_box]
    lo = np.min(np.array(pts), axis=0)
    hi = np.max(np.array(pts), axis=0)
    centre = (lo + hi) / 2
    cam = scene.camera
    if cam is None:
        cam = bpy.data.objects.new("facecore_camera", bpy.data.cameras.new("facecore_camera"))
        scene.collection.objects.link(cam)
        scene.camera = cam
    cam.data.lens = 50.0
    aspect = scene.render.resolution_x / max(1, scene.render.resolution_y)
    extent = max((hi[0] - lo[0]) / aspect, hi[2] - lo[2]) * margin
    dist = extent * cam.data.lens / cam.data.sensor_width * max(1.0, aspect)
    cam.location = (centre[0], lo[1] - dist, centre[2])
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    return cam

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


def key_tiles(head_obj):
    """``[(label, {key name: value})]`` for a contact sheet of the FAP keys of ``head_obj`` (the demo avatar's
    head, with its ``facecore_fap_ranges``): neutral first, then every FAP key at 1.0 (its upper range bound) and,
    for a bidirectional key, at ``slider_min`` (its lower bound). Labels give FAP number, name and FAP units."""
    import json

    from facecore.fdt import fap_name

    from .pipeline import RANGES_PROP

    ranges = {int(k): v for k, v in json.loads(head_obj.get(RANGES_PROP, "{}")).items()}
    kb = head_obj.data.shape_keys.key_blocks if head_obj.data.shape_keys else {}
    tiles = [("neutral (all keys 0)", {})]
    for k in sorted(ranges):
        name = fap_name(k)
        if name not in kb:
            continue
        lo, hi = ranges[k]
        tiles.append((f"{k} {name} {hi:+.0f}", {name: 1.0}))
        if lo < 0:
            tiles.append((f"{k} {name} {lo:+.0f}", {name: kb[name].slider_min}))
    return tiles


def set_keys(objects, values: dict) -> None:
    """Set the named shape keys on every mesh of ``objects`` that has them; all other keys to 0."""
    for ob in objects:
        keys = ob.data.shape_keys if ob.type == "MESH" else None
        if keys is None:
            continue
        for kb in keys.key_blocks[1:]:
            kb.value = float(values.get(kb.name, 0.0))


def contact_sheet(scene, objects, head_obj, out_path, tile=(240, 240), cols=8, yaw_deg: float = 25.0) -> Path:
    """Render every FAP key of the demo avatar at its range ends (``key_tiles``) with Workbench, a camera close on
    the face turned ``yaw_deg`` to the avatar's left, and write one labelled PNG grid to ``out_path``."""
    import tempfile

    import cv2
    import mathutils

    setup(scene, tile[0], tile[1])
    scene.display.shading.show_cavity = True
    co = np.array([head_obj.matrix_world @ v.co for v in head_obj.data.vertices])
    front = co[:, 1] < np.percentile(co[:, 1], 40)  # the face half (Blender -Y is forward)
    lo, hi = co[front].min(0), co[front].max(0)
    centre = mathutils.Vector((0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2] + 0.38 * (hi[2] - lo[2])))
    cam = bpy.data.objects.get("facecore_sheet_camera")
    if cam is None:
        cam = bpy.data.objects.new("facecore_sheet_camera", bpy.data.cameras.new("facecore_sheet_camera"))
        scene.collection.objects.link(cam)
    cam.data.lens = 85.0
    dist = 0.9 * (hi[2] - lo[2]) * cam.data.lens / cam.data.sensor_width  # chin to brows fill the tile
    a = np.radians(yaw_deg)
    cam.location = centre + mathutils.Vector((dist * np.sin(a), -dist * np.cos(a), 0.0))
    cam.rotation_mode = "QUATERNION"
    cam.rotation_quaternion = (centre - cam.location).to_track_quat("-Z", "Y")
    prev_cam, scene.camera = scene.camera, cam
    images = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i, (label, values) in enumerate(key_tiles(head_obj)):
                set_keys(objects, values)
                scene.render.filepath = str(Path(tmp) / f"t{i:03d}.png")
                with quiet_stdout(), quiet_stderr():
                    bpy.ops.render.render(write_still=True, scene=scene.name)
                img = cv2.imread(scene.render.filepath)
                cv2.putText(img, label[:34], (4, 14), cv2.FONT_HERSHEY_PLAIN, 0.9, (255, 255, 255), 1, cv2.LINE_AA)
                images.append(img)
    finally:
        set_keys(objects, {})
        scene.camera = prev_cam
    return save_sheet(images, cols, out_path)


def save_sheet(images: list, cols: int, out_path) -> Path:
    """Tile equally sized BGR images ``cols`` per row (the last row padded black) and write them as one PNG."""
    import cv2

    images = list(images)
    while len(images) % cols:
        images.append(np.zeros_like(images[0]))
    grid = np.vstack([np.hstack(images[r:r + cols]) for r in range(0, len(images), cols)])
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_path), grid):
        raise OSError(f"{out_path}: could not write the contact sheet")
    return out_path

"""Landmark preview: the tracked 68 landmarks drawn over the clip in the Movie Clip Editor.

A ``POST_PIXEL`` draw handler on ``SpaceClipEditor``. The clip editor's View2D is in clip pixels with
the origin at the bottom-left (Blender ``space_clip.cc``), so an image-frame landmark ``(x, y)``
(pixels, origin at the top-left pixel's centre, y down) is drawn at view ``(x + 0.5, h - y - 0.5)``.
Nothing is registered when Blender runs without a UI (``bpy.app.background``).
"""

from __future__ import annotations

import numpy as np

import bpy

_handle = None
_cache: dict = {}


def landmarks_at(track_path: str, frame_index: int):
    """(68, 2) landmarks (image frame, px) of clip frame ``frame_index`` from a TRACK.npz, or None."""
    from facecore.track.trackfile import Track

    ent = _cache.get(track_path)
    if ent is None:
        try:
            t = Track.load(track_path)
        except Exception:  # noqa: BLE001 - a preview must never raise into Blender's draw loop
            return None
        ent = _cache[track_path] = (dict(zip(t.frame.tolist(), range(t.n_frames))), t.landmarks, t.height)
    idx = ent[0].get(int(frame_index))
    if idx is None:
        return None
    lm = ent[1][idx]
    return None if not np.isfinite(lm).all() else lm


def to_view(lm: np.ndarray, height: int) -> np.ndarray:
    """Image-frame pixels -> clip editor view coordinates (pixels, origin bottom-left)."""
    return np.column_stack([lm[:, 0] + 0.5, height - lm[:, 1] - 0.5])


def _draw():
    ctx = bpy.context
    st = getattr(ctx.scene, "facecore", None)
    space = ctx.space_data
    if st is None or not st.show_landmarks or space is None or space.clip is None:
        return
    from . import apply as _apply

    try:
        path = _apply.input_path(st)
    except ValueError:
        return
    if not path.endswith(".npz"):
        return
    clip = space.clip
    frame = ctx.scene.frame_current - clip.frame_start + clip.frame_offset
    lm = landmarks_at(path, frame)
    if lm is None:
        return
    region = ctx.region
    view = to_view(lm, clip.size[1])
    pts = [region.view2d.view_to_region(float(x), float(y), clip=False) for x, y in view]
    import gpu
    from gpu_extras.batch import batch_for_shader

    shader = gpu.shader.from_builtin("POINT_UNIFORM_COLOR")
    gpu.state.point_size_set(4.0)
    batch = batch_for_shader(shader, "POINTS", {"pos": pts})
    shader.uniform_float("color", (0.1, 1.0, 0.3, 1.0))
    batch.draw(shader)


def register_extra():
    global _handle
    if bpy.app.background or _handle is not None:
        return
    _handle = bpy.types.SpaceClipEditor.draw_handler_add(_draw, (), "WINDOW", "POST_PIXEL")


def unregister_extra():
    global _handle
    if _handle is not None:
        bpy.types.SpaceClipEditor.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    _cache.clear()



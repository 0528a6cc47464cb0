"""The Apply operator's work: read ``scene.facecore`` settings, load the cached track / clip, evaluate
the mapping and write a new Action (``pipeline.apply_input``)."""

from __future__ import annotations

from pathlib import Path

import bpy

from facecore.retarget import inputs
from facecore.retarget import mapping as M

from . import pipeline, trackjob


def video_path(st) -> str:
    """The video of the settings: the Movie Clip's file, else the video path ('' if none)."""
    if st.clip is not None and st.clip.filepath:
        return bpy.path.abspath(st.clip.filepath)
    return bpy.path.abspath(st.video_path) if st.video_path else ""


def input_path(st) -> str:
    """The track/clip Apply uses: ``track_path`` if set, else the cached track of the video."""
    if st.track_path:
        return bpy.path.abspath(st.track_path)
    v = video_path(st)
    if v and Path(v).is_file():
        cached = trackjob.cache_path(v, bpy.data.filepath)
        if cached.is_file():
            return str(cached)
        raise ValueError(f"{v}: not tracked yet (run Track first)")
    raise ValueError("no input: pick a video and run Track, or set a track/.fap file")


def options(st) -> M.Options:
    return M.Options(gain=st.gain, smoothing=st.smoothing, translation=st.translation,
                     neutral=(st.neutral_start, st.neutral_end) if st.use_neutral else None,
                     frame_range=(st.frame_start, st.frame_end) if st.use_frame_range else None,
                     head_frame=st.head_frame)


def mapping_spec(st) -> str:
    if st.mapping == "json":
        if not st.mapping_path:
            raise ValueError("custom mapping selected but no JSON file given")
        return bpy.path.abspath(st.mapping_path)
    return st.mapping


def scene_start(st, info) -> int:
    """Scene frame of the first applied clip frame: with a Movie Clip as the input (and no explicit track
    file), where that clip frame sits in the scene (``frame_start - frame_offset`` + first frame), so the
    keys line up with the clip in the Movie Clip Editor; otherwise ``scene_start``."""
    if st.clip is not None and not st.track_path:
        first = int(info.clip.frames[0]) if info.clip.n_frames else 0
        if st.use_frame_range:
            first = max(first, st.frame_start)
        return st.clip.frame_start - st.clip.frame_offset + first
    return st.scene_start


def rig_meshes(scene, armature) -> list:
    """Meshes of ``scene`` that ``armature`` parents or deforms (Armature modifier)."""
    out = []
    for o in scene.objects:
        if o.type != "MESH":
            continue
        parented = o.parent == armature
        deformed = any(m.type == "ARMATURE" and m.object == armature for m in o.modifiers)
        if parented or deformed:
            out.append(o)
    return out


def apply_from_settings(context, st):
    """Apply with the panel's settings. Returns the ``ApplyReport``; raises ValueError with a message."""
    path = input_path(st)
    opts = options(st)
    info = inputs.load(path, neutral=opts.neutral)
    meshes = []
    if st.mesh is not None:
        meshes.append(st.mesh)
    if st.use_selected_meshes:
        meshes += [o for o in context.selected_objects if o.type == "MESH" and o not in meshes]
    if st.use_rig_meshes and st.armature is not None:
        meshes += [o for o in rig_meshes(context.scene, st.armature) if o not in meshes]
    meshes = [m for m in meshes if m.data.shape_keys is not None]
    ranges = pipeline.ranges_for(meshes or None)
    m = pipeline.resolve_mapping(mapping_spec(st), ranges, pipeline.basis_for(meshes or None))
    head_mode = st.head_target
    targets = pipeline.find_targets(m, head_mode=head_mode, bone=st.bone or None, armature=st.armature,
                                    meshes=meshes or None, head_object=st.head_object)
    report, _ev = pipeline.apply_input(info, m, targets, options=opts, ranges=ranges,
                                       scene_start=scene_start(st, info), retime=st.retime, set_scene_range=True)
    if report.n_fcurves == 0:
        raise ValueError("nothing applied (" + ("; ".join(report.warnings()) or "no target") + ")")
    st.status = report.summary()[len("facecore: "):]
    report.notes = info.notes + targets.notes
    return report

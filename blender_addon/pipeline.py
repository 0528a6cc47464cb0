"""Retargeting glue shared by the add-on's Apply operator and the headless commands.

``find_targets`` picks the armature / head bone / meshes in the current file, ``apply_input`` evaluates
a mapping on an input (``facecore.retarget.inputs.InputInfo``) and writes the new Action, and
``retarget_file`` / ``build_avatar_file`` are what ``facecore retarget`` and ``facecore avatar`` run.

The FAP ranges a demo avatar's keys were built with are stored on its head mesh (custom property
``facecore_fap_ranges``, JSON ``{fap number: [lower, upper]}``) and used when retargeting onto it,
so key value 1.0 always means "the key at the upper bound" of the table that built it. Its key basis
(``facecore.retarget.keybasis``: custom property ``facecore_key_basis`` on the same mesh; absent = plain MPEG-4
fields, as on a third-party avatar) tells the ``fap`` mapping how to convert FAP values into its key values.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from facecore.retarget import keybasis
from facecore.retarget import mapping as M

from . import animation
from .console import quiet_stdout

RANGES_PROP = "facecore_fap_ranges"  # the head mesh's custom property of stored FAP ranges (module docstring)
HEAD_BONE_CANDIDATES = ("head", "Head", "DEF-head", "ORG-head", "mixamorig:Head", "Head_M", "c_head.x",
                        "CC_Base_Head", "J_Bip_C_Head", "spine.006", "DEF-spine.006", "neck", "Neck")


class AvatarError(RuntimeError):
    """An avatar file that cannot be used; the message names the file."""


@dataclass
class Targets:
    armature: object | None = None
    bone: str | None = None
    meshes: list = field(default_factory=list)
    head_object: object | None = None
    head_mode: str = "bone"  # "bone", "object", "none"
    notes: list = field(default_factory=list)


def _stored(meshes):
    """``(object, ranges)``: the first mesh with readable stored FAP ranges (see the module docstring), or
    ``(None, None)``."""
    for ob in meshes if meshes is not None else bpy.data.objects:
        raw = ob.get(RANGES_PROP) if hasattr(ob, "get") else None
        if raw:
            try:
                return ob, {int(k): (float(v[0]), float(v[1])) for k, v in json.loads(raw).items()}
            except (ValueError, TypeError, KeyError, IndexError):
                continue
    return None, None


def stored_ranges(meshes=None) -> dict | None:
    """FAP ranges stored on a demo avatar's mesh (see the module docstring), or None."""
    return _stored(meshes)[1]


def basis_for(meshes=None) -> keybasis.KeyBasis:
    """The key basis of the mesh whose ranges :func:`ranges_for` uses (``keybasis.PROP``); plain when it has none
    or no mesh has stored ranges. Raises ``AvatarError`` for a property that cannot be read."""
    ob, _ = _stored(meshes)
    if ob is None:
        return keybasis.PLAIN
    try:
        return keybasis.KeyBasis.from_json(ob.get(keybasis.PROP))
    except keybasis.KeyBasisError as exc:
        raise AvatarError(f"object '{ob.name}': {exc}") from None


def ranges_for(meshes=None) -> dict | None:
    """The avatar's stored FAP ranges, else the FDT's, else None."""
    r = stored_ranges(meshes)
    if r is not None:
        return r
    try:
        return M.fdt_ranges()
    except Exception:  # noqa: BLE001 - the FDT stage may be absent; callers report it
        return None


def _find_bone(armatures, wanted: str, allow_candidates: bool):
    for arm in armatures:
        if wanted in arm.pose.bones:
            return arm, wanted
    if allow_candidates:
        low = {c.lower() for c in HEAD_BONE_CANDIDATES}
        for cand in HEAD_BONE_CANDIDATES:
            for arm in armatures:
                if cand in arm.pose.bones:
                    return arm, cand
        for arm in armatures:
            for pb in arm.pose.bones:
                if pb.name.lower() in low:
                    return arm, pb.name
    return None, None


def find_targets(mapping, head_mode: str | None = None, bone: str | None = None, armature=None, meshes=None,
                 head_object=None) -> Targets:
    """Choose the targets in the current file. Unspecified parts are found automatically: every mesh
    with shape keys; the armature holding the mapping's head bone (preset mappings also try common
    head bone names); with no rig, the head rotation goes to the object level (noted)."""
    t = Targets()
    mode = head_mode or mapping.head.target
    wanted_bone = bone or mapping.head.bone
    objs = list(bpy.context.scene.objects) if bpy.context.scene else list(bpy.data.objects)
    t.meshes = list(meshes) if meshes else [o for o in objs if o.type == "MESH" and o.data.shape_keys is not None]
    arms = [armature] if armature is not None else _armatures(objs)
    named = bone is not None or bool(mapping.source_file)  # the user named the bone: never substituted
    if mode == "bone":
        arm, b = _find_bone(arms, wanted_bone, allow_candidates=not named)
        if arm is not None:
            t.armature, t.bone = arm, b
            if b != wanted_bone:
                t.notes.append(f"head bone '{wanted_bone}' not found; using '{b}' of '{arm.name}'")
        elif named:
            raise AvatarError(_no_bone_message(wanted_bone, arms))
        elif arms:
            t.armature = arms[0]
            t.bone = wanted_bone
        else:
            mode = "object"
            t.notes.append("no armature: the head rotation is applied at object level")
    elif armature is not None:
        t.armature = armature
    if mode == "object":
        t.head_object = head_object or _object_head_target(t.meshes, objs)
    t.head_mode = mode
    return t


def _armatures(objs) -> list:
    """The armatures to search, best first: generated Rigify rigs (custom property ``rig_id``), then rigs
    that deform or parent a mesh, then the rest. A metarig (no ``rig_id``, deforms nothing) is left out
    when a generated rig is present: its bones are not the ones that move the character."""
    arms = [o for o in objs if o.type == "ARMATURE"]
    deforming = {m.object for o in objs if o.type == "MESH" for m in o.modifiers if m.type == "ARMATURE"} | \
        {o.parent for o in objs if o.type == "MESH" and o.parent is not None}
    generated = [a for a in arms if a.data.get("rig_id")]
    rest = [a for a in arms if a not in generated and (a in deforming or not generated)]
    return generated + sorted(rest, key=lambda a: a not in deforming)


def _no_bone_message(bone: str, arms) -> str:
    import difflib

    if not arms:
        return f"no armature holds bone '{bone}' (the file has no armature)"
    names = [pb.name for a in arms for pb in a.pose.bones]
    close = difflib.get_close_matches(bone, names, n=4, cutoff=0.5)
    where = ", ".join(f"'{a.name}'" for a in arms)
    return (f"armature {where} has no bone '{bone}'" if len(arms) == 1 else
            f"no bone '{bone}' in armatures {where}") + (f" (similar: {', '.join(close)})" if close else "")


def _object_head_target(meshes, objs):
    """The object to rotate for an object-level head: the top parent of the first keyed mesh."""
    base = meshes[0] if meshes else next((o for o in objs if o.type == "MESH"), None)
    while base is not None and base.parent is not None:
        base = base.parent
    return base


def apply_input(info, mapping, targets: Targets, options: M.Options | None = None, ranges=None,
                scene_start: int = 1, set_scene_range: bool = False,
                retime: bool = False):
    """Evaluate ``mapping`` on ``info`` and write the Action. Returns ``(ApplyReport, Evaluation)``.

    ``retime``: resample the clip to the scene's frame rate (keys on whole scene frames, the scene's fps
    kept) instead of one scene frame per clip frame. ``set_scene_range``: set the scene's frame range to
    the written animation (and, without ``retime``, its fps to the clip's)."""
    if ranges is None:
        ranges = ranges_for(targets.meshes)
    m = mapping
    if targets.head_mode != m.head.target or (targets.bone and targets.bone != m.head.bone):
        m = m.with_head(target=targets.head_mode, bone=targets.bone or m.head.bone)
    t = getattr(info.track, "translation", None) if info.track is not None else None
    ev = m.evaluate(info.clip, ranges, head_quaternion=info.head_quaternion, options=options, head_translation=t,
                    head_reference=info.head_reference)
    scene = bpy.context.scene
    report = animation.apply_evaluation(ev, meshes=targets.meshes, armature=targets.armature,
                                        head_object=targets.head_object, scene=scene, scene_start=scene_start,
                                        retime=retime, action_name=f"facecore_{info.clip.name}")
    if set_scene_range:
        scene.frame_start = int(round(report.frame_start))
        scene.frame_end = int(round(report.frame_end))
        if not retime:  # keys are one per clip frame: the scene plays at the clip's rate
            scene.render.fps, scene.render.fps_base = scene_fps(info.clip.fps)
    return report, ev


def scene_fps(fps: float) -> tuple[int, float]:
    """Blender's ``(render.fps, render.fps_base)`` for a clip rate (fps / fps_base = the clip's rate): integer
    rates exactly, NTSC rates as N/1.001, any other rate as round(fps)/base. Raises ``ValueError`` for a rate
    outside ``facecore.video.FPS_MIN..FPS_MAX``."""
    from facecore.video import FPS_MAX, FPS_MIN, plausible_fps

    if not plausible_fps(fps):
        raise ValueError(f"frame rate {fps!r} is outside {FPS_MIN:g}..{FPS_MAX:g} frames per second")
    fps = float(fps)
    if abs(fps - round(fps)) < 1e-6:
        return int(round(fps)), 1.0
    if abs(fps * 1.001 - round(fps * 1.001)) < 1e-3:
        return int(round(fps * 1.001)), 1.001
    n = max(1, int(round(fps)))
    return n, n / fps


def open_avatar(path) -> None:
    """Open the avatar .blend with its embedded scripts disabled (``use_scripts=False``: Python drivers and
    auto-run text blocks of a file from someone else never run, whatever the user's preferences) and
    without its UI layout."""
    p = Path(path)
    if not p.is_file():
        raise AvatarError(f"{p}: no such avatar file")
    try:
        with quiet_stdout():
            bpy.ops.wm.open_mainfile(filepath=str(p.resolve()), load_ui=False, use_scripts=False)
    except RuntimeError as exc:
        raise AvatarError(f"{p}: not a readable .blend file ({str(exc).strip()})") from exc


def save_blend(path) -> Path:
    """Save the current file to ``path`` through a temporary .blend beside it, renamed into place when Blender
    has written it (an existing ``path`` survives a failed save). Relative paths stay relative to the folder."""
    from facecore.paths import atomic_output

    p = Path(path).resolve()
    with atomic_output(p) as tmp, quiet_stdout():
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), check_existing=False, compress=True, copy=True)
    return p


def export(path) -> Path:
    """Export the current file to glTF (.glb/.gltf) or FBX (.fbx), with animation."""
    p = Path(path).resolve()
    p.parent.mkdir(parents=True, exist_ok=True)
    s = p.suffix.lower()
    if s not in (".glb", ".gltf", ".fbx"):
        raise ValueError(f"{p}: unknown export format '{s}' (use .glb, .gltf or .fbx)")
    from facecore.paths import atomic_output

    if s == ".gltf":  # side files (.bin, textures) are named after it: exported under its own name into a
        # temporary folder beside it, then each moved into place through atomic_output, the .gltf last
        import os
        import shutil
        import tempfile

        staging = Path(tempfile.mkdtemp(prefix=f".{p.stem}.", suffix=".part", dir=p.parent))
        try:
            with quiet_stdout():
                bpy.ops.export_scene.gltf(filepath=str(staging / p.name), export_format="GLTF_SEPARATE",
                                          export_animations=True, export_morph=True, export_skins=True)
            made = sorted(staging.rglob("*"), key=lambda f: (f == staging / p.name, str(f)))
            if not (staging / p.name).is_file():
                raise OSError(f"{p}: the glTF exporter wrote nothing")
            for f in (f for f in made if f.is_file()):
                with atomic_output(p.parent / f.relative_to(staging)) as tmp:
                    os.replace(f, tmp)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return p
    with atomic_output(p) as tmp, quiet_stdout():
        if s == ".glb":
            bpy.ops.export_scene.gltf(filepath=str(tmp), export_format="GLB", export_animations=True,
                                      export_morph=True, export_skins=True)
        else:
            bpy.ops.export_scene.fbx(filepath=str(tmp), bake_anim=True, add_leaf_bones=False)
    return p


def retarget_file(input_path, avatar, out, mapping: str = "fap", export_path=None, options: M.Options | None = None,
                  head_mode: str | None = None, bone: str | None = None, track_video=None, scene_start: int = 1,
                  save_mapping=None) -> dict:
    """Open ``avatar``, apply ``input_path`` (clip / TRACK.npz / video via ``track_video``), save ``out``.
    Returns a JSON-able report. Raises ``AvatarError``, ``facecore.retarget.inputs.InputError`` or
    ``MappingError`` with messages naming the file."""
    from facecore.retarget import inputs

    t0 = time.perf_counter()
    info = inputs.load(input_path, track_video=track_video, neutral=options.neutral if options else None)
    open_avatar(avatar)
    keyed = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.data.shape_keys is not None]
    ranges = ranges_for(keyed)
    m = resolve_mapping(mapping, ranges, basis_for(keyed))
    targets = find_targets(m, head_mode=head_mode, bone=bone)
    if save_mapping:
        used = m.with_head(target=targets.head_mode, bone=targets.bone or m.head.bone)
        from facecore.paths import atomic_write

        atomic_write(save_mapping, json.dumps(M.to_json(used), indent=1) + "\n")
    try:
        report, _ev = apply_input(info, m, targets, options=options, ranges=ranges, scene_start=scene_start,
                                  set_scene_range=True)
    except animation.TargetError as exc:
        raise AvatarError(f"{avatar}: {exc}") from None
    if report.n_fcurves == 0:
        raise AvatarError(f"{avatar}: nothing applied (" + ("; ".join(report.warnings()) or "no target")
                          + f"); {out} not written")
    outp = save_blend(out)
    outputs = {"blend": str(outp)}
    if export_path:
        outputs["export"] = str(export(export_path))
    return {"input": str(input_path), "avatar": str(avatar), "mapping": m.name, **info.stats(),
            "outputs": outputs, "apply": report.to_json_dict(), "warnings": report.warnings(),
            "notes": info.notes + targets.notes, "seconds": round(time.perf_counter() - t0, 3)}


def resolve_mapping(spec: str, ranges, basis=None):
    """``fap`` / ``arkit`` / JSON path -> Mapping (``basis``: the avatar's key basis, :func:`basis_for`); a clear
    error when ``fap`` has no ranges."""
    if spec == "fap" and ranges is None:
        raise M.MappingError("the 'fap' mapping needs FAP ranges: this avatar was not built by facecore and the "
                             "FDT tables (facecore.fdt) are not available")
    return M.resolve(spec, ranges, basis)


def build_avatar_file(out, synthetic: bool | None = None) -> dict:
    """``facecore avatar``: an empty file with the demo avatar, saved to ``out``."""
    from . import avatar

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    res = avatar.build_demo_avatar(bpy.context.scene, synthetic=synthetic)
    add_camera_and_light(bpy.context.scene, res)
    p = save_blend(out)
    return {"out": str(p), "source": res.source, "shape_keys": res.n_shape_keys,
            "objects": [o.name for o in res.parts] + [res.armature.name], "bone": res.bone}


def add_camera_and_light(scene, res):
    """A frontal camera framing the head and a sun light (for renders of the demo avatar)."""
    import mathutils

    mesh = res.mesh
    co = [mesh.matrix_world @ v.co for v in mesh.data.vertices]
    lo = mathutils.Vector((min(c.x for c in co), min(c.y for c in co), min(c.z for c in co)))
    hi = mathutils.Vector((max(c.x for c in co), max(c.y for c in co), max(c.z for c in co)))
    centre = (lo + hi) / 2
    size = max(hi.x - lo.x, hi.z - lo.z)
    cam_data = bpy.data.cameras.new("facecore_camera")
    cam_data.lens = 50.0
    cam = bpy.data.objects.new("facecore_camera", cam_data)
    scene.collection.objects.link(cam)
    dist = 1.4 * size * cam_data.lens / cam_data.sensor_width
    cam.location = (centre.x, centre.y - dist - (hi.y - lo.y), centre.z)
    cam.rotation_euler = (1.5707963, 0.0, 0.0)  # looking along +Y at the face
    scene.camera = cam
    sun = bpy.data.objects.new("facecore_sun", bpy.data.lights.new("facecore_sun", "SUN"))
    sun.rotation_euler = (1.1, 0.0, -0.4)
    scene.collection.objects.link(sun)

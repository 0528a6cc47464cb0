"""Write a retargeting ``Evaluation`` (``facecore.retarget.mapping``) into Blender animation data.

Blender 5.0 slotted actions: one NEW Action per apply, with one slot per animated ID (``KEY`` slots for
the meshes' shape-key datablocks, an ``OBJECT`` slot for the armature / head object), one layer, one
keyframe strip and a channelbag per slot. Keys are written in bulk (``keyframe_points.add`` +
``foreach_set``), never with ``keyframe_insert``. Interpolation is LINEAR; frames where a channel is
NaN (lost track, masked FAP) get no key, so the curve interpolates across them.

Existing animation is never destroyed: an ID that already has an action keeps it, pushed down into a
new NLA track named ``facecore: previous`` (so channels the new action does not touch keep playing)
and marked with a fake user (so it survives saving even if that track is deleted). The operators run
with ``bl_options = {"UNDO"}``, so Ctrl-Z restores the previous state in the UI. The head bone (or
object) is switched to quaternion rotation mode, and a bone driven by Euler axis channels to XYZ; an
old action's curves for the other rotation mode stay in the kept action but no longer play.

Frames and spaces:

* Scene frame = ``scene_start + (clip frame - first clip frame) * time_scale`` (``time_scale`` = scene
  fps / clip fps when retiming, else 1).
* Head rotation: the ``Evaluation.head`` quaternions are head-frame rotations relative to frontal
  (``facecore.retarget.rotation``). They are expressed in the avatar's object space (+X = character's
  left, -Y = forward, +Z = up) as ``H_a = M H M^T`` and then, for a bone, converted into the bone's local
  space through its rest matrix: ``q_local = R_rest^T H_a R_rest`` (R_rest = ``bone.matrix_local``'s
  rotation, armature space). The posed bone's armature-space rotation is then ``H_a @ R_rest`` whatever
  the bone's roll or axis, i.e. the head turns the same way on a Blender-native and a Rigify-style rig
  (parent bones are assumed in rest pose). For an object target: ``q = q0 * H_a`` (q0 = the object's
  rotation when applied), so the object rotates about its origin in its own (avatar) frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix

from facecore.retarget import rotation as rot
from facecore.retarget.names import match_names

PREVIOUS_TRACK = "facecore: previous"
SLIDER_LIMIT = 10.0  # Blender's hard limit for slider_min / slider_max


@dataclass
class ApplyReport:
    """What an apply did and what the avatar lacks (instead of failing)."""

    action: str = ""
    frame_start: float = 0.0
    frame_end: float = 0.0
    n_frames: int = 0
    keys: dict = field(default_factory=dict)  # mapped name -> [(mesh object, key block name), ...]
    missing_keys: list = field(default_factory=list)  # mapped names found on no target mesh
    missing_bones: list = field(default_factory=list)
    head: str = "none"  # "bone 'head' of 'Rig'", "object 'Head'", "none", "missing: ..."
    previous_actions: list = field(default_factory=list)  # (ID name, action name) kept
    no_meshes: bool = False
    missing_sources: list = field(default_factory=list)
    no_data: list = field(default_factory=list)  # mapped keys whose channel has no value in any frame
    n_fcurves: int = 0

    def warnings(self, limit: int = 12) -> list[str]:
        """Human-readable warnings; lists longer than ``limit`` are shortened (the JSON has them all)."""

        def names(items):
            items = list(items)
            more = len(items) - limit
            return ", ".join(items[:limit]) + (f", ... ({more} more)" if more > 0 else "")

        out = []
        if self.missing_keys:
            out.append(f"avatar lacks {len(self.missing_keys)} mapped shape key(s): " + names(self.missing_keys))
        if self.missing_bones:
            out.append("avatar lacks bone(s): " + names(self.missing_bones))
        if self.head.startswith("missing"):
            out.append(f"head rotation not applied ({self.head})")
        if self.missing_sources:
            out.append(f"clip lacks {len(self.missing_sources)} source(s): " + names(self.missing_sources))
        if self.no_meshes:
            out.append("no target mesh with shape keys")
        return out

    def summary(self) -> str:
        return (f"facecore: action '{self.action}', {self.n_frames} frames ({self.frame_start:g}-{self.frame_end:g}), "
                f"{len(self.keys)} shape key channel(s), head: {self.head}"
                + (f", kept previous action(s) {', '.join(a for _, a in self.previous_actions)}"
                   if self.previous_actions else ""))

    def to_json_dict(self) -> dict:
        return {"action": self.action, "frame_start": self.frame_start, "frame_end": self.frame_end,
                "n_frames": self.n_frames, "keys": {k: [list(t) for t in v] for k, v in self.keys.items()},
                "missing_keys": self.missing_keys, "missing_bones": self.missing_bones, "head": self.head,
                "previous_actions": [list(p) for p in self.previous_actions],
                "missing_sources": self.missing_sources, "no_data": self.no_data, "n_fcurves": self.n_fcurves}


def fill_fcurve(fc, frames: np.ndarray, values: np.ndarray) -> int:
    """Bulk-write keys ``(frames[i], values[i])`` (finite values only) with LINEAR interpolation."""
    ok = np.isfinite(values)
    n = int(ok.sum())
    if n == 0:
        return 0
    kp = fc.keyframe_points
    kp.add(n)
    co = np.empty((n, 2), np.float32)
    co[:, 0] = frames[ok]
    co[:, 1] = values[ok]
    kp.foreach_set("co", co.ravel())
    kp.foreach_set("interpolation", np.ones(n, np.int32))  # enum index 1 == 'LINEAR'
    fc.update()
    return n


def new_face_action(name: str):
    """A new, empty Action with one layer and one keyframe strip. Returns ``(action, strip)``."""
    act = bpy.data.actions.new(name)
    strip = act.layers.new("facecore").strips.new(type="KEYFRAME")
    return act, strip


def assign(id_block, action, strip, report: ApplyReport | None = None, slot_name: str | None = None):
    """Give ``id_block`` a new slot of ``action`` and make it the active action, keeping any previous
    action (pushed into an NLA track and given a fake user). Returns the channelbag of the slot."""
    id_type = "KEY" if isinstance(id_block, bpy.types.Key) else "OBJECT"
    slot = action.slots.new(id_type=id_type, name=slot_name or id_block.name)
    ad = id_block.animation_data or id_block.animation_data_create()
    old = ad.action
    if old is not None and old != action:
        old_slot = ad.action_slot
        old.use_fake_user = True
        track = ad.nla_tracks.new()
        track.name = PREVIOUS_TRACK
        start = old.frame_range[0] if old.frame_range else 1.0
        nla = track.strips.new(old.name, int(start), old)
        if old_slot is not None and hasattr(nla, "action_slot"):
            try:
                nla.action_slot = old_slot
            except (TypeError, AttributeError, RuntimeError):
                pass
        if report is not None:
            report.previous_actions.append((id_block.name, old.name))
        ad.action = None
    ad.action = action
    ad.action_slot = slot
    return strip.channelbags.new(slot)


def bone_local_quaternions(head_q: np.ndarray, rest_rot: np.ndarray) -> np.ndarray:
    """Head-frame quaternions (F, 4) -> a bone's local rotation quaternions (F, 4).

    ``rest_rot`` is the 3x3 rotation of ``bone.matrix_local`` (armature space). NaN rows stay NaN.
    """
    ok = np.isfinite(head_q).all(axis=1)
    out = np.full_like(head_q, np.nan, dtype=np.float64)
    if ok.any():
        ha = rot.head_to_blender(rot.quat_to_matrix(head_q[ok]))
        r = np.asarray(rest_rot, dtype=np.float64)
        out[ok] = rot.matrix_to_quat(r.T @ ha @ r)
    return rot.make_continuous(out)


def object_quaternions(head_q: np.ndarray, q0) -> np.ndarray:
    """Head-frame quaternions (F, 4) -> object rotations ``q0 * H_a`` (F, 4)."""
    ok = np.isfinite(head_q).all(axis=1)
    out = np.full_like(head_q, np.nan, dtype=np.float64)
    if ok.any():
        ha = rot.matrix_to_quat(rot.head_to_blender(rot.quat_to_matrix(head_q[ok])))
        out[ok] = rot.quat_mul(np.asarray(q0, dtype=np.float64)[None, :], ha)
    return rot.make_continuous(out)


def _widen_slider(kb, values: np.ndarray, clamp):
    lo = clamp[0] if clamp and clamp[0] is not None else np.nanmin(values)
    hi = clamp[1] if clamp and clamp[1] is not None else np.nanmax(values)
    if np.isfinite(lo) and lo < kb.slider_min:
        kb.slider_min = float(max(-SLIDER_LIMIT, lo))
    if np.isfinite(hi) and hi > kb.slider_max:
        kb.slider_max = float(min(SLIDER_LIMIT, hi))


def apply_evaluation(ev, *, meshes=(), armature=None, head_object=None, scene=None, scene_start: int = 1,
                     retime: bool = False, action_name: str | None = None) -> ApplyReport:
    """Write ``ev`` into a new Action on ``meshes`` (their shape keys), ``armature`` (head bone and bone
    axis channels) and/or ``head_object`` (object-level head rotation, used when
    ``ev.head_spec.target == "object"``; defaults to the first mesh). Returns an ``ApplyReport``."""
    scene = scene or bpy.context.scene
    report = ApplyReport()
    n = len(ev.frames)
    if n == 0:
        raise ValueError("nothing to apply: the evaluation has no frames")
    scale = 1.0
    if retime:
        scene_fps = scene.render.fps / scene.render.fps_base
        scale = scene_fps / ev.fps
    frames = (scene_start + (ev.frames - ev.frames[0]) * scale).astype(np.float64)
    report.frame_start, report.frame_end, report.n_frames = float(frames[0]), float(frames[-1]), n
    report.missing_sources = list(getattr(ev, "missing_sources", []))

    act, strip = new_face_action(action_name or "facecore")
    report.action = act.name

    # -- shape keys --------------------------------------------------------------------------------
    shape = ev.shape_keys()
    report.no_data = sorted(k for k, v in shape.items() if not np.isfinite(v).any())
    shape = {k: v for k, v in shape.items() if np.isfinite(v).any()}
    meshes = [m for m in meshes if m is not None]
    keyed_meshes = [m for m in meshes if m.type == "MESH" and m.data.shape_keys is not None]
    report.no_meshes = bool(shape) and not keyed_meshes
    found_any = set()
    for ob in keyed_meshes:
        key = ob.data.shape_keys
        ref = key.reference_key.name if key.reference_key else None
        names = [kb.name for kb in key.key_blocks if kb.name != ref]
        found, _missing = match_names(list(shape), names)
        if not found:
            continue
        cb = assign(key, act, strip, report, slot_name=f"{ob.name} keys")
        for want, actual in found.items():
            vals = np.asarray(shape[want], dtype=np.float64)
            kb = key.key_blocks[actual]
            _widen_slider(kb, vals, ev.clamps.get(f"key:{want}"))
            fc = cb.fcurves.new(f'key_blocks["{_esc(actual)}"].value', index=0, group_name="facecore FAPs")
            fill_fcurve(fc, frames, vals)
            report.n_fcurves += 1
            report.keys.setdefault(want, []).append((ob.name, actual))
            found_any.add(want)
    report.missing_keys = [w for w in shape if w not in found_any]

    # -- armature: head bone and bone axis channels ------------------------------------------------
    spec = ev.head_spec
    bone_axes = ev.bone_axes()
    arm_cb = None

    def arm_channelbag():
        nonlocal arm_cb
        if arm_cb is None:
            arm_cb = assign(armature, act, strip, report)
        return arm_cb

    if ev.head is not None and spec.target == "bone":
        if armature is None or armature.type != "ARMATURE":
            report.head = f"missing: no armature for bone '{spec.bone}'"
        elif spec.bone not in armature.pose.bones:
            report.head = f"missing: armature '{armature.name}' has no bone '{spec.bone}'"
            report.missing_bones.append(spec.bone)
        else:
            pb = armature.pose.bones[spec.bone]
            rest = np.array(pb.bone.matrix_local.to_3x3(), dtype=np.float64)
            q = bone_local_quaternions(ev.head, rest)
            pb.rotation_mode = "QUATERNION"
            cb = arm_channelbag()
            path = f'pose.bones["{_esc(spec.bone)}"].rotation_quaternion'
            for j in range(4):
                fill_fcurve(cb.fcurves.new(path, index=j, group_name=spec.bone), frames, q[:, j])
                report.n_fcurves += 1
            report.head = f"bone '{spec.bone}' of '{armature.name}'"
            if ev.head_offset is not None:  # pose location is in the bone's rest frame: R_rest^T d
                loc = np.asarray(ev.head_offset, dtype=np.float64) @ rest
                lpath = f'pose.bones["{_esc(spec.bone)}"].location'
                for j in range(3):
                    fill_fcurve(cb.fcurves.new(lpath, index=j, group_name=spec.bone), frames, loc[:, j])
                    report.n_fcurves += 1
                report.head += " (+ translation)"
    elif ev.head is not None and spec.target == "object":
        target = head_object or (keyed_meshes[0] if keyed_meshes else (meshes[0] if meshes else None))
        if target is None:
            report.head = "missing: no object for the object-level head rotation"
        else:
            if target.rotation_mode != "QUATERNION":
                q0 = target.matrix_basis.to_quaternion()
                target.rotation_mode = "QUATERNION"
                target.rotation_quaternion = q0
            q0 = np.array(target.rotation_quaternion, dtype=np.float64)
            q = object_quaternions(ev.head, q0)
            cb = arm_cb if target == armature and arm_cb is not None else assign(target, act, strip, report)
            if target == armature:
                arm_cb = cb
            for j in range(4):
                fill_fcurve(cb.fcurves.new("rotation_quaternion", index=j, group_name="facecore head"), frames, q[:, j])
                report.n_fcurves += 1
            report.head = f"object '{target.name}'"
            if ev.head_offset is not None:  # location in the parent's space: loc0 + R0 d
                r0 = np.array(target.matrix_basis.to_3x3().normalized(), dtype=np.float64)
                loc = np.array(target.location, dtype=np.float64)[None, :] + np.asarray(ev.head_offset) @ r0.T
                for j in range(3):
                    fill_fcurve(cb.fcurves.new("location", index=j, group_name="facecore head"), frames, loc[:, j])
                    report.n_fcurves += 1
                report.head += " (+ translation)"
    elif ev.head is None and spec.target != "none":
        report.head = "none (the clip has no head rotation)"

    if bone_axes:
        for (bone, axis), vals in bone_axes.items():
            if armature is None or armature.type != "ARMATURE" or bone not in armature.pose.bones:
                if bone not in report.missing_bones:
                    report.missing_bones.append(bone)
                continue
            pb = armature.pose.bones[bone]
            if pb.rotation_mode in ("QUATERNION", "AXIS_ANGLE"):
                pb.rotation_mode = "XYZ"
            path = f'pose.bones["{_esc(bone)}"].rotation_euler'
            fill_fcurve(arm_channelbag().fcurves.new(path, index="xyz".index(axis), group_name=bone), frames,
                        np.asarray(vals, dtype=np.float64))
            report.n_fcurves += 1

    if report.n_fcurves == 0:
        bpy.data.actions.remove(act)
        report.action = ""
    return report


def _esc(name: str) -> str:
    return name.replace("\\", "\\\\").replace('"', '\\"')


def world_head_rotation(armature, bone: str) -> Matrix:
    """World-space rotation of pose bone ``bone`` relative to its rest pose (for checks)."""
    pb = armature.pose.bones[bone]
    posed = (armature.matrix_world @ pb.matrix).to_3x3().normalized()
    rest = (armature.matrix_world @ pb.bone.matrix_local).to_3x3().normalized()
    return posed @ rest.inverted()


__all__ = ["ApplyReport", "apply_evaluation", "fill_fcurve", "new_face_action", "assign",
           "bone_local_quaternions", "object_quaternions", "world_head_rotation"]

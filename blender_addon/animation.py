"""Write a retargeting ``Evaluation`` (``facecore.retarget.mapping``) into Blender animation data.

Blender 5.0 slotted actions: one NEW Action per apply, with one slot per animated ID (``KEY`` slots for
the meshes' shape-key datablocks, an ``OBJECT`` slot for the armature / head object), one layer, one
keyframe strip and a channelbag per slot. Keys are written in bulk (``keyframe_points.add`` +
``foreach_set``), never with ``keyframe_insert``. Interpolation is LINEAR; frames where a channel is
NaN (lost track, masked FAP) get no key, so the curve interpolates across them.

Existing animation is never destroyed: an ID that already has an action keeps it, pushed down into a
new NLA track named ``facecore: previous`` (so channels the new action does not touch keep playing)
and marked with a fake user (so it survives saving even if that track is deleted). The operators run
with ``bl_options = {"UNDO"}``, so Ctrl-Z restores the previous state in the UI. Rotation modes are
kept: a quaternion bone/object gets ``rotation_quaternion`` curves, an Euler one ``rotation_euler`` in
its own order, an axis-angle one ``rotation_axis_angle``, so a previous action in the NLA still plays.

Frames: keys always land on whole scene frames. With ``retime`` the clip is resampled to the scene's
frame rate (``facecore.retarget.resample``: scene frame ``scene_start + k`` shows clip time
``k / scene_fps``); without it one scene frame per clip frame. The scene's fps is never changed here.

Spaces (``facecore.retarget.rotation``):

* The avatar frame in world space, ``F = character_frame(object world rotation)``: the armature's (or
  the head object's) world rotation with an importer's Y-up conversion (a multiple of 90 deg) undone.
  The head must turn by ``W = F (M H M^T) F^T`` in world space.
* Bone: ``C`` = the bone's world rotation for an identity pose basis, through the armature's world
  matrix and the parent chain as currently posed (``Object.convert_space`` LOCAL -> WORLD). The basis
  rotation is ``C^T W C``, so the posed bone's world rotation is ``W C`` whatever its roll, axis or
  parents. Translation (``--translation``): ``loc = C_lin^-1 F d`` (``C_lin`` with scale).
* Object: ``P`` = the parent chain's world matrix (``parent.matrix_world @ matrix_parent_inverse``),
  ``B0`` the object's basis rotation at apply time; the basis rotation is ``P^T W P B0`` (so the world
  rotation is ``W`` times the one it had), location ``loc0 + P_lin^-1 F d``.
* A bone whose pose is overridden (constraints such as Rigify's COPY_TRANSFORMS on DEF bones, drivers)
  is detected by posing it and checking that it moved (``bone_follows``); its control bone (followed
  constraint targets, then Rigify's ``head`` and common names) is used when posing that one turns the
  requested bone by the same world rotation (``control_bone``); otherwise the apply is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Euler, Matrix, Quaternion

from facecore.retarget import resample
from facecore.retarget import rotation as rot
from facecore.retarget.names import match_with_sides

PREVIOUS_TRACK = "facecore: previous"
SLIDER_LIMIT = 10.0  # Blender's hard limit for slider_min / slider_max
CONTROL_NAMES = ("head", "Head", "c_head.x", "mixamorig:Head", "CC_Base_Head", "J_Bip_C_Head", "Head_M")
PROBE_EULER = (0.21, -0.33, 0.27)  # a test rotation (radians) with all three axes, for bone_follows
PROBE_TOL = 1e-3  # radians: a bone that follows turns by the test rotation to float precision


class TargetError(ValueError):
    """The head target cannot be animated (e.g. a constraint-driven bone without a usable control)."""


@dataclass
class ApplyReport:
    """What an apply did and what the avatar lacks (instead of failing)."""

    action: str = ""
    frame_start: float = 0.0
    frame_end: float = 0.0
    n_frames: int = 0
    keys: dict = field(default_factory=dict)  # mapped name -> [(mesh object, key block name), ...]
    missing_keys: list = field(default_factory=list)  # mapped names found on no target mesh
    undriven_keys: list = field(default_factory=list)  # the target meshes' keys nothing drives
    missing_bones: list = field(default_factory=list)
    head: str = "none"  # "bone 'head' of 'Rig'", "object 'Head'", "none", "missing: ..."
    head_notes: list = field(default_factory=list)  # e.g. the control bone used instead of a DEF bone
    previous_actions: list = field(default_factory=list)  # (ID name, action name) kept
    no_meshes: bool = False
    missing_sources: list = field(default_factory=list)
    no_data: list = field(default_factory=list)  # mapped keys whose channel has no value in any frame
    n_fcurves: int = 0
    clip_fps: float = 0.0
    scene_fps: float = 0.0
    resampled: bool = False

    def warnings(self, limit: int = 12) -> list[str]:
        """Human-readable warnings; lists longer than ``limit`` are shortened (the JSON has them all)."""

        def names(items):
            items = list(items)
            more = len(items) - limit
            return ", ".join(items[:limit]) + (f", ... ({more} more)" if more > 0 else "")

        out = list(self.head_notes)
        if self.missing_keys:
            out.append(f"avatar lacks {len(self.missing_keys)} mapped shape key(s): " + names(self.missing_keys))
        if self.undriven_keys:
            out.append(f"{len(self.undriven_keys)} shape key(s) of the avatar driven by nothing: "
                       + names(self.undriven_keys))
        if self.missing_bones:
            out.append("avatar lacks bone(s): " + names(self.missing_bones))
        if self.head.startswith("missing"):
            out.append(f"head rotation not applied ({self.head})")
        if self.missing_sources:
            out.append(f"clip lacks {len(self.missing_sources)} source(s): " + names(self.missing_sources))
        if self.no_meshes:
            out.append("no target mesh with shape keys")
        return out

    def kept_actions(self) -> list[str]:
        """Names of the kept previous actions, each once, in order."""
        return list(dict.fromkeys(a for _, a in self.previous_actions))

    def summary(self) -> str:
        kept = self.kept_actions()
        n_ids = len(self.previous_actions)
        timing = (f", resampled {self.clip_fps:g} -> {self.scene_fps:g} fps" if self.resampled else "")
        return (f"facecore: action '{self.action}', {self.n_frames} frames ({self.frame_start:g}-{self.frame_end:g})"
                f"{timing}, {len(self.keys)} shape key channel(s), head: {self.head}"
                + (f", kept previous action(s) {', '.join(repr(a) for a in kept)} in NLA track '{PREVIOUS_TRACK}'"
                   f" ({n_ids} datablock(s))" if kept else ""))

    def to_json_dict(self) -> dict:
        return {"action": self.action, "frame_start": self.frame_start, "frame_end": self.frame_end,
                "n_frames": self.n_frames, "keys": {k: [list(t) for t in v] for k, v in self.keys.items()},
                "missing_keys": self.missing_keys, "undriven_keys": self.undriven_keys,
                "missing_bones": self.missing_bones, "head": self.head, "head_notes": self.head_notes,
                "previous_actions": [list(p) for p in self.previous_actions],
                "missing_sources": self.missing_sources, "no_data": self.no_data, "n_fcurves": self.n_fcurves,
                "clip_fps": self.clip_fps, "scene_fps": self.scene_fps, "resampled": self.resampled}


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


# -- rotations in Blender's spaces ---------------------------------------------------------------

def _rot3(m) -> np.ndarray:
    """The rotation of a mathutils 3x3/4x4 matrix (scale removed), as a NumPy array."""
    return np.array(m.to_3x3().normalized(), dtype=np.float64)


def bone_rest_frame(armature, bone: str) -> np.ndarray:
    """4x4 world matrix of pose bone ``bone`` for an identity pose basis, with its parents as posed now."""
    pb = armature.pose.bones[bone]
    return np.array(armature.convert_space(pose_bone=pb, matrix=Matrix.Identity(4), from_space="LOCAL",
                                           to_space="WORLD"), dtype=np.float64)


def world_rotations(head_q: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(F, 4) head-frame quaternions -> (F, 3, 3) world rotations ``W`` (NaN rows stay NaN)."""
    ok = np.isfinite(head_q).all(axis=1)
    out = np.full((len(head_q), 3, 3), np.nan)
    if ok.any():
        out[ok] = rot.world_head_rotation(rot.quat_to_matrix(head_q[ok]), frame)
    return out


def local_rotations(w: np.ndarray, c: np.ndarray) -> np.ndarray:
    """World rotations (F, 3, 3) -> basis rotations ``C^T W C`` of a bone whose identity basis is ``C``."""
    return c.T @ w @ c


def rotation_channels(mats: np.ndarray, mode: str) -> tuple[str, np.ndarray]:
    """(F, 3, 3) rotations (NaN rows = no key) -> ``(property, (F, n) values)`` for ``rotation_mode``:
    ``rotation_quaternion`` (w, x, y, z; sign-continuous), ``rotation_axis_angle`` (angle, x, y, z) or
    ``rotation_euler`` in the mode's order (unwrapped over frames)."""
    ok = np.isfinite(mats).all(axis=(1, 2))
    if mode == "QUATERNION" or mode == "AXIS_ANGLE":
        q = np.full((len(mats), 4), np.nan)
        if ok.any():
            q[ok] = rot.matrix_to_quat(mats[ok])
        q = rot.make_continuous(q)
        if mode == "QUATERNION":
            return "rotation_quaternion", q
        aa = np.full_like(q, np.nan)
        if ok.any():
            aa[ok] = rot.quat_to_axis_angle(q[ok])
        return "rotation_axis_angle", aa
    e = np.full((len(mats), 3), np.nan)
    if ok.any():
        e[ok] = rot.matrix_to_euler(mats[ok], mode)
    return "rotation_euler", rot.unwrap_angles(e)


def _set_rotation(target, m3: np.ndarray):
    """Set a pose bone's / object's rotation in its own mode from a 3x3 matrix."""
    m = Matrix(m3.tolist())
    mode = target.rotation_mode
    if mode == "QUATERNION":
        target.rotation_quaternion = m.to_quaternion()
    elif mode == "AXIS_ANGLE":
        axis, angle = m.to_quaternion().to_axis_angle()
        target.rotation_axis_angle = (angle, *axis)
    else:
        target.rotation_euler = m.to_euler(mode)


def _basis_rotation(target) -> np.ndarray:
    mode = target.rotation_mode
    if mode == "QUATERNION":
        return np.array(Quaternion(target.rotation_quaternion).to_matrix(), dtype=np.float64)
    if mode == "AXIS_ANGLE":
        a = target.rotation_axis_angle
        return np.array(Quaternion((a[1], a[2], a[3]), a[0]).to_matrix(), dtype=np.float64)
    return np.array(Euler(target.rotation_euler, mode).to_matrix(), dtype=np.float64)


def _angle(r: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


class _Probe:
    """Pose bones of ``armature`` temporarily (its animation switched off) and restore everything."""

    def __init__(self, armature):
        self.arm = armature
        self.saved = {}

    def __enter__(self):
        ad = self.arm.animation_data
        self.anim = (ad.action, ad.action_slot, ad.use_nla) if ad is not None else None
        if ad is not None:
            ad.use_nla = False
            ad.action = None
        return self

    def pose(self, bone: str, m3: np.ndarray):
        pb = self.arm.pose.bones[bone]
        if bone not in self.saved:
            self.saved[bone] = (tuple(pb.rotation_quaternion), tuple(pb.rotation_euler),
                                tuple(pb.rotation_axis_angle))
        _set_rotation(pb, m3)

    def world(self, bone: str) -> np.ndarray:
        bpy.context.view_layer.update()
        return _rot3(self.arm.matrix_world @ self.arm.pose.bones[bone].matrix)

    def __exit__(self, *exc):
        for bone, (q, e, aa) in self.saved.items():
            pb = self.arm.pose.bones[bone]
            pb.rotation_quaternion, pb.rotation_euler, pb.rotation_axis_angle = q, e, aa
        if self.anim is not None:
            ad = self.arm.animation_data
            ad.action = self.anim[0]
            if self.anim[0] is not None and self.anim[1] is not None:
                ad.action_slot = self.anim[1]
            ad.use_nla = self.anim[2]
        bpy.context.view_layer.update()
        return False


def _probe_turn(probe: _Probe, driver: str, watched: str) -> float:
    """Pose ``driver`` so that it turns by the test rotation in world space; the angle (radians) by
    which ``watched`` then misses that same world rotation."""
    t = np.array(Euler(PROBE_EULER, "XYZ").to_matrix(), dtype=np.float64)
    c = _rot3(Matrix(bone_rest_frame(probe.arm, driver).tolist()))
    before = probe.world(watched)
    base = _basis_rotation(probe.arm.pose.bones[driver])
    probe.pose(driver, c.T @ t @ c @ base)  # world C B -> T C B
    after = probe.world(watched)
    return _angle(after.T @ t @ before)


def overrides(armature, bone: str) -> list[str]:
    """What overrides pose bone ``bone``'s own transform: active constraints and drivers (descriptions)."""
    pb = armature.pose.bones[bone]
    out = []
    for c in pb.constraints:
        if c.mute or c.influence <= 0.0 or not getattr(c, "is_valid", True):
            continue
        tgt = getattr(c, "subtarget", "") or ""
        out.append(f"{c.type} constraint" + (f" from '{tgt}'" if tgt else ""))
    ad = armature.animation_data
    prefix = f'pose.bones["{bone}"].'
    for d in (ad.drivers if ad is not None else ()):
        if d.data_path.startswith(prefix) and "rotation" in d.data_path:
            out.append(f"a driver on {d.data_path[len(prefix):]}[{d.array_index}]")
    return out


def bone_follows(armature, bone: str) -> bool:
    """True if posing ``bone`` turns it as asked (nothing overrides its rotation)."""
    with _Probe(armature) as probe:
        return _probe_turn(probe, bone, bone) < PROBE_TOL


def control_bone(armature, bone: str) -> str | None:
    """A bone that, when posed, turns ``bone`` by the same world rotation: the targets of its
    constraints (followed through further overridden bones), Rigify's ``head`` and common head control
    names, the name without a ``DEF-``/``ORG-``/``MCH-`` prefix. None if no candidate does."""
    pbs = armature.pose.bones
    cands, seen, todo = [], {bone}, [bone]
    while todo:
        b = todo.pop(0)
        for c in pbs[b].constraints:
            tgt = getattr(c, "subtarget", "") or ""
            if getattr(c, "target", None) == armature and tgt in pbs and tgt not in seen:
                seen.add(tgt)
                cands.append(tgt)
                todo.append(tgt)
    stripped = bone.split("-", 1)[1] if bone.split("-", 1)[0] in ("DEF", "ORG", "MCH") and "-" in bone else ""
    for name in (*CONTROL_NAMES, stripped):
        if name and name in pbs and name not in seen:
            seen.add(name)
            cands.append(name)
    for cand in cands:
        with _Probe(armature) as probe:
            if _probe_turn(probe, cand, bone) < PROBE_TOL:
                return cand
    return None


def _widen_slider(kb, values: np.ndarray, clamp):
    lo = clamp[0] if clamp and clamp[0] is not None else np.nanmin(values)
    hi = clamp[1] if clamp and clamp[1] is not None else np.nanmax(values)
    if np.isfinite(lo) and lo < kb.slider_min:
        kb.slider_min = float(max(-SLIDER_LIMIT, lo))
    if np.isfinite(hi) and hi > kb.slider_max:
        kb.slider_max = float(min(SLIDER_LIMIT, hi))


def _driven_keys(key) -> set[str]:
    """Names of the key blocks of Key datablock ``key`` that have a Blender driver on their value."""
    ad = key.animation_data
    out = set()
    for d in (ad.drivers if ad is not None else ()):
        if d.data_path.startswith('key_blocks["') and d.data_path.endswith('"].value'):
            out.add(d.data_path[len('key_blocks["'):-len('"].value')])
    return out


def _timing(ev, scene, scene_start: int, retime: bool, report: ApplyReport):
    """Scene frames (F,) and the evaluation's values on them: ``(frames, channels, head, head_offset)``."""
    scene_fps = scene.render.fps / scene.render.fps_base
    report.clip_fps, report.scene_fps = float(ev.fps), float(scene_fps)
    if not retime or abs(scene_fps - ev.fps) < 1e-6 * max(1.0, ev.fps):
        frames = (scene_start + (ev.frames - ev.frames[0])).astype(np.float64)
        return frames, ev.channels, ev.head, ev.head_offset
    sf, pos = resample.scene_grid(ev.frames, ev.fps, scene_fps, scene_start)
    report.resampled = True
    chans = {t: resample.at(v, ev.frames, pos) for t, v in ev.channels.items()}
    head = resample.quaternions_at(ev.head, ev.frames, pos) if ev.head is not None else None
    off = resample.at(ev.head_offset, ev.frames, pos) if ev.head_offset is not None else None
    return sf.astype(np.float64), chans, head, off


def apply_evaluation(ev, *, meshes=(), armature=None, head_object=None, scene=None, scene_start: int = 1,
                     retime: bool = False, action_name: str | None = None) -> ApplyReport:
    """Write ``ev`` into a new Action on ``meshes`` (their shape keys), ``armature`` (head bone and bone
    axis channels) and/or ``head_object`` (object-level head rotation, used when
    ``ev.head_spec.target == "object"``; defaults to the first mesh). Returns an ``ApplyReport``.
    Raises ``TargetError`` when the head bone is overridden and no control bone turns it."""
    scene = scene or bpy.context.scene
    report = ApplyReport()
    if len(ev.frames) == 0:
        raise ValueError("nothing to apply: the evaluation has no frames")
    frames, channels, head_q, head_offset = _timing(ev, scene, scene_start, retime, report)
    n = len(frames)
    report.frame_start, report.frame_end, report.n_frames = float(frames[0]), float(frames[-1]), n
    report.missing_sources = list(getattr(ev, "missing_sources", []))
    spec = ev.head_spec

    # -- the head bone: refuse before anything is written ------------------------------------------
    head_bone = None
    if head_q is not None and spec.target == "bone" and armature is not None and armature.type == "ARMATURE" \
            and spec.bone in armature.pose.bones:
        head_bone = spec.bone
        if not bone_follows(armature, head_bone):
            why = ", ".join(overrides(armature, head_bone)) or "its constraints or drivers"
            ctrl = control_bone(armature, head_bone)
            if ctrl is None:
                raise TargetError(f"bone '{head_bone}' of armature '{armature.name}' does not move when posed "
                                  f"({why}) and no control bone turns it; name the control bone that moves "
                                  "it (--bone, or the mapping's head.bone)")
            report.head_notes.append(f"bone '{head_bone}' is overridden ({why}); the head rotation goes to "
                                     f"its control bone '{ctrl}'")
            head_bone = ctrl

    act, strip = new_face_action(action_name or "facecore")
    report.action = act.name

    # -- shape keys --------------------------------------------------------------------------------
    shape = {t[4:]: v for t, v in channels.items() if t.startswith("key:")}
    report.no_data = sorted(k for k, v in shape.items() if not np.isfinite(v).any())
    shape = {k: v for k, v in shape.items() if np.isfinite(v).any()}
    meshes = [m for m in meshes if m is not None]
    keyed_meshes = [m for m in meshes if m.type == "MESH" and m.data.shape_keys is not None]
    report.no_meshes = bool(shape) and not keyed_meshes
    found_any = set()
    undriven = {}
    for ob in keyed_meshes:
        key = ob.data.shape_keys
        ref = key.reference_key.name if key.reference_key else None
        names = [kb.name for kb in key.key_blocks if kb.name != ref]
        found, _missing = match_with_sides(list(shape), names)
        used = {a for acts in found.values() for a in acts} | _driven_keys(key)
        for nm in names:
            if nm not in used:
                undriven.setdefault(nm, None)
        if not found:
            continue
        cb = assign(key, act, strip, report, slot_name=f"{ob.name} keys")
        for want, actuals in found.items():
            vals = np.asarray(shape[want], dtype=np.float64)
            for actual in actuals:
                kb = key.key_blocks[actual]
                _widen_slider(kb, vals, ev.clamps.get(f"key:{want}"))
                fc = cb.fcurves.new(f'key_blocks["{_esc(actual)}"].value', index=0, group_name="facecore FAPs")
                fill_fcurve(fc, frames, vals)
                report.n_fcurves += 1
                report.keys.setdefault(want, []).append((ob.name, actual))
            found_any.add(want)
    report.missing_keys = [w for w in shape if w not in found_any]
    report.undriven_keys = [k for k in undriven if not any(k == a for v in report.keys.values() for _, a in v)]

    # -- armature: head bone and bone axis channels ------------------------------------------------
    bone_axes = {}
    for t, v in channels.items():
        if t.startswith("bone:"):
            b, axis = t[5:].rsplit(":", 1)
            bone_axes.setdefault(b, {})[axis] = v
    arm_cb = None

    def arm_channelbag():
        nonlocal arm_cb
        if arm_cb is None:
            arm_cb = assign(armature, act, strip, report)
        return arm_cb

    def write_rotation(cb, path_prefix, mats, mode, group):
        prop, vals = rotation_channels(mats, mode)
        for j in range(vals.shape[1]):
            fill_fcurve(cb.fcurves.new(path_prefix + prop, index=j, group_name=group), frames, vals[:, j])
            report.n_fcurves += 1

    if head_q is not None and spec.target == "bone":
        if armature is None or armature.type != "ARMATURE":
            report.head = f"missing: no armature for bone '{spec.bone}'"
        elif head_bone is None:
            report.head = f"missing: armature '{armature.name}' has no bone '{spec.bone}'"
            report.missing_bones.append(spec.bone)
        else:
            pb = armature.pose.bones[head_bone]
            frame = rot.character_frame(_rot3(armature.matrix_world))
            c_full = bone_rest_frame(armature, head_bone)[:3, :3]
            c = _rot3(Matrix(c_full.tolist()))
            mats = local_rotations(world_rotations(head_q, frame), c)
            cb = arm_channelbag()
            write_rotation(cb, f'pose.bones["{_esc(head_bone)}"].', mats, pb.rotation_mode, head_bone)
            report.head = f"bone '{head_bone}' of '{armature.name}'"
            if head_offset is not None:
                loc = (np.asarray(head_offset, dtype=np.float64) @ frame.T) @ np.linalg.inv(c_full).T
                lpath = f'pose.bones["{_esc(head_bone)}"].location'
                for j in range(3):
                    fill_fcurve(cb.fcurves.new(lpath, index=j, group_name=head_bone), frames, loc[:, j])
                    report.n_fcurves += 1
                report.head += " (+ translation)"
    elif head_q is not None and spec.target == "object":
        target = head_object or (keyed_meshes[0] if keyed_meshes else (meshes[0] if meshes else None))
        if target is None:
            report.head = "missing: no object for the object-level head rotation"
        else:
            if target.parent is not None:
                p_full = np.array(target.parent.matrix_world @ target.matrix_parent_inverse, dtype=np.float64)
            else:
                p_full = np.eye(4)
            p_lin = p_full[:3, :3]
            p = _rot3(Matrix(p_full.tolist()))
            b0 = _basis_rotation(target)
            frame = rot.character_frame(p @ b0)
            w = world_rotations(head_q, frame)
            mats = p.T @ w @ p @ b0
            cb = arm_cb if target == armature and arm_cb is not None else assign(target, act, strip, report)
            if target == armature:
                arm_cb = cb
            write_rotation(cb, "", mats, target.rotation_mode, "facecore head")
            report.head = f"object '{target.name}'"
            if head_offset is not None:
                d = np.asarray(head_offset, dtype=np.float64) @ frame.T
                loc = np.array(target.location, dtype=np.float64)[None, :] + d @ np.linalg.inv(p_lin).T
                for j in range(3):
                    fill_fcurve(cb.fcurves.new("location", index=j, group_name="facecore head"), frames, loc[:, j])
                    report.n_fcurves += 1
                report.head += " (+ translation)"
    elif head_q is None and spec.target != "none":
        report.head = "none (the clip has no head rotation)"

    for bone, axes in bone_axes.items():
        if armature is None or armature.type != "ARMATURE" or bone not in armature.pose.bones:
            if bone not in report.missing_bones:
                report.missing_bones.append(bone)
            continue
        pb = armature.pose.bones[bone]
        cb = arm_channelbag()
        if pb.rotation_mode == "XYZ" or (len(axes) == 1 and pb.rotation_mode not in ("QUATERNION", "AXIS_ANGLE")):
            path = f'pose.bones["{_esc(bone)}"].rotation_euler'
            for axis, vals in axes.items():  # a single axis turns the same in every Euler order
                fill_fcurve(cb.fcurves.new(path, index="xyz".index(axis), group_name=bone), frames,
                            np.asarray(vals, dtype=np.float64))
                report.n_fcurves += 1
        else:  # the channels are XYZ Euler angles: converted into the bone's own rotation mode
            e = np.column_stack([np.asarray(axes.get(a, np.zeros(n)), dtype=np.float64) for a in "xyz"])
            mats = np.full((n, 3, 3), np.nan)
            ok = np.isfinite(e).all(axis=1)
            mats[ok] = rot.euler_to_matrix(e[ok], "XYZ")
            write_rotation(cb, f'pose.bones["{_esc(bone)}"].', mats, pb.rotation_mode, bone)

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


__all__ = ["ApplyReport", "TargetError", "apply_evaluation", "fill_fcurve", "new_face_action", "assign",
           "bone_rest_frame", "world_rotations", "local_rotations", "rotation_channels", "overrides",
           "bone_follows", "control_bone", "world_head_rotation"]

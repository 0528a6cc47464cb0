"""Create the demo avatar in Blender from an ``AvatarSpec`` (``facecore.retarget.avatar_spec``).

Objects (in a collection ``facecore_avatar``): an armature ``facecore_rig`` with one bone ``head``
(root at the MPEG-4 head pivot, pointing up), the head mesh ``facecore_head`` with the FAP-named and
ARKit-named shape keys, and helper meshes (eyes, teeth, tongue). Every mesh is parented to the rig
and deformed by it (Armature modifier, vertex group ``head`` at weight 1), so rotating the head bone
turns the whole head. Works headless (``bpy`` module) and in the UI.
"""

from __future__ import annotations

from dataclasses import dataclass

import json

import bpy
import numpy as np

from facecore.retarget import keybasis
from facecore.retarget.avatar_spec import MATERIALS, AvatarSpec

from .pipeline import RANGES_PROP

COLLECTION = "facecore_avatar"
BONE = "head"


@dataclass
class AvatarResult:
    armature: object  # bpy.types.Object
    bone: str
    mesh: object  # the head mesh object
    parts: list  # all mesh objects
    n_shape_keys: int
    source: str


def _material(name: str):
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
        rgba = MATERIALS.get(name, (0.8, 0.8, 0.8, 1.0))
        mat.diffuse_color = rgba  # Workbench "Material" colour
        mat.roughness = 0.6
        if getattr(mat, "node_tree", None) is None and hasattr(mat, "use_nodes"):
            try:
                mat.use_nodes = True
            except (AttributeError, TypeError):
                pass
        tree = getattr(mat, "node_tree", None)
        if tree is not None:
            bsdf = tree.nodes.get("Principled BSDF")
            if bsdf is not None:
                bsdf.inputs["Base Color"].default_value = rgba
                bsdf.inputs["Roughness"].default_value = 0.6
    return mat


def _mesh_object(part, collection, rig):
    me = bpy.data.meshes.new(part.name)
    v = np.asarray(part.vertices, dtype=np.float32)
    t = np.asarray(part.triangles, dtype=np.int32)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(3 * len(t))
    me.loops.foreach_set("vertex_index", t.ravel())
    me.polygons.add(len(t))
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(t), 3, dtype=np.int32))
    me.update(calc_edges=True)
    me.validate(verbose=False)
    me.materials.append(_material(part.material))
    for extra in part.extra_materials:
        me.materials.append(_material(extra))
    if part.face_material is not None:
        me.polygons.foreach_set("material_index", np.asarray(part.face_material, dtype=np.int32))
    me.shade_smooth() if hasattr(me, "shade_smooth") else None
    ob = bpy.data.objects.new(part.name, me)
    collection.objects.link(ob)
    if part.shape_keys:
        ob.shape_key_add(name="Basis", from_mix=False)
        for name, co in part.shape_keys.items():
            kb = ob.shape_key_add(name=name, from_mix=False)
            kb.data.foreach_set("co", np.asarray(co, dtype=np.float32).ravel())
            kb.slider_min = float(part.slider_min.get(name, 0.0))
            kb.slider_max = 1.0
            kb.value = 0.0
    vg = ob.vertex_groups.new(name=BONE)
    vg.add(list(range(len(v))), 1.0, "REPLACE")
    ob.parent = rig
    mod = ob.modifiers.new("facecore_rig", "ARMATURE")
    mod.object = rig
    return ob


def build(spec: AvatarSpec, scene=None) -> AvatarResult:
    """Create the avatar of ``spec`` in ``scene`` (default: the context scene)."""
    scene = scene or bpy.context.scene
    coll = bpy.data.collections.new(COLLECTION)
    scene.collection.children.link(coll)
    arm = bpy.data.armatures.new("facecore_rig")
    rig = bpy.data.objects.new("facecore_rig", arm)
    coll.objects.link(rig)
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = bpy.context.mode
    if prev_mode != "OBJECT" and prev_active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = rig
    with bpy.context.temp_override(active_object=rig, object=rig):
        bpy.ops.object.mode_set(mode="EDIT")
        eb = arm.edit_bones.new(BONE)
        eb.head = tuple(float(x) for x in spec.bone_head)
        eb.tail = tuple(float(x) for x in spec.bone_tail)
        eb.roll = 0.0
        bpy.ops.object.mode_set(mode="OBJECT")
    rig.pose.bones[BONE].rotation_mode = "QUATERNION"
    parts = [_mesh_object(p, coll, rig) for p in spec.parts]
    parts[0][RANGES_PROP] = json.dumps({str(k): list(v) for k, v in spec.fap_ranges.items()})
    parts[0][keybasis.PROP] = spec.key_basis.to_json()
    parts[0]["facecore_avatar_source"] = spec.source
    if prev_active is not None and prev_active.name in view_layer.objects:
        view_layer.objects.active = prev_active
    n_keys = sum(len(p.shape_keys) for p in spec.parts)
    return AvatarResult(armature=rig, bone=BONE, mesh=parts[0], parts=parts, n_shape_keys=n_keys, source=spec.source)


def build_demo_avatar(scene=None, synthetic: bool | None = None) -> AvatarResult:
    """The demo avatar from the real head model + FDT; ``synthetic=True`` uses the synthetic stand-in,
    ``None`` falls back to it (with ``source == "synthetic ..."``) when the real model is unavailable."""
    from facecore.retarget import avatar_spec as S

    if synthetic:
        model, fdt = S.synthetic_sources()
        spec = S.build_spec(model, fdt, source="synthetic (facecore.fap.synthetic grid)")
    else:
        try:
            model, fdt, notes = S.real_sources()
            spec = S.build_spec(model, fdt)
            if notes:
                spec.source += "; " + "; ".join(notes)
        except RuntimeError as exc:
            if synthetic is False:
                raise
            model, fdt = S.synthetic_sources()
            spec = S.build_spec(model, fdt, source=f"synthetic (real model unavailable: {exc})")
    return build(spec, scene)

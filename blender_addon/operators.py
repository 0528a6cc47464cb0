"""Operators of the facecore add-on (idnames ``facecore.*``).

Blender glue only: the operators read ``scene.facecore`` (see ``properties.py``), call the
``facecore`` library for tracking / FAP streams and ``.animation`` / ``.avatar`` for writing into
Blender data. Every operator that changes data has ``bl_options = {"REGISTER", "UNDO"}``.
"""

import bpy


def _settings(context):
    return context.scene.facecore


class FACECORE_OT_create_demo_avatar(bpy.types.Operator):
    """Create the demo head (mesh, eyes, teeth, FAP- and ARKit-named shape keys, head bone)"""

    bl_idname = "facecore.create_demo_avatar"
    bl_label = "Create Demo Avatar"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import avatar

        try:
            result = avatar.build_demo_avatar(context.scene)
        except Exception as exc:  # noqa: BLE001 - reported to the user
            self.report({"ERROR"}, f"facecore: demo avatar failed: {exc}")
            return {"CANCELLED"}
        st = _settings(context)
        st.armature = result.armature
        st.bone = result.bone
        st.mesh = result.mesh
        st.head_target = "bone"
        self.report({"INFO"}, f"facecore: demo avatar with {result.n_shape_keys} shape keys")
        return {"FINISHED"}


class FACECORE_OT_apply(bpy.types.Operator):
    """Write the tracked head rotation and FAP shape keys into a new Action (existing animation is kept)"""

    bl_idname = "facecore.apply"
    bl_label = "Apply"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import apply as _apply

        try:
            report = _apply.apply_from_settings(context, _settings(context))
        except Exception as exc:  # noqa: BLE001 - reported to the user
            self.report({"ERROR"}, f"facecore: {exc}")
            return {"CANCELLED"}
        for line in report.warnings():
            self.report({"WARNING"}, line)
        self.report({"INFO"}, report.summary())
        return {"FINISHED"}


CLASSES = [FACECORE_OT_create_demo_avatar, FACECORE_OT_apply]

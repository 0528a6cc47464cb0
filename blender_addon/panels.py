"""Sidebar panels of the facecore add-on: 3D Viewport and Movie Clip Editor, tab "facecore"."""

import bpy


def draw_settings(layout, context):
    """Draw the facecore settings and buttons into ``layout`` (shared by both panels)."""
    st = context.scene.facecore
    col = layout.column(align=True)
    col.label(text="Input")
    col.prop(st, "clip")
    col.prop(st, "video_path")
    col.prop(st, "track_path")

    col = layout.column(align=True)
    col.label(text="Target")
    col.prop(st, "head_target")
    if st.head_target == "bone":
        col.prop(st, "armature")
        if st.armature is not None:
            col.prop_search(st, "bone", st.armature.pose, "bones")
        else:
            col.prop(st, "bone")
    elif st.head_target == "object":
        col.prop(st, "head_object")
    col.prop(st, "mesh")
    col.prop(st, "use_selected_meshes")
    if st.armature is not None:
        col.prop(st, "use_rig_meshes")

    col = layout.column(align=True)
    col.label(text="Mapping")
    col.prop(st, "mapping")
    if st.mapping == "json":
        col.prop(st, "mapping_path")
    col.prop(st, "smoothing")
    col.prop(st, "gain")
    if st.head_target != "none":
        col.prop(st, "head_frame")
        col.prop(st, "translation")

    col = layout.column(align=True)
    col.prop(st, "use_neutral")
    if st.use_neutral:
        row = col.row(align=True)
        row.prop(st, "neutral_start")
        row.prop(st, "neutral_end")
    col.prop(st, "use_frame_range")
    if st.use_frame_range:
        row = col.row(align=True)
        row.prop(st, "frame_start")
        row.prop(st, "frame_end")
    col.prop(st, "scene_start")
    col.prop(st, "retime")

    col = layout.column(align=True)
    if st.track_running:
        col.prop(st, "track_progress", text="Tracking", slider=True)
        col.operator("facecore.track_cancel", icon="CANCEL")
    else:
        col.operator("facecore.track", icon="TRACKING")
    col.operator("facecore.apply", icon="ACTION")
    col.operator("facecore.create_demo_avatar", icon="USER")
    col.operator("facecore.add_facial_keys", icon="SHAPEKEY_DATA")
    col.prop(st, "show_landmarks")
    if st.status:
        layout.label(text=st.status)


class FACECORE_PT_view3d(bpy.types.Panel):
    bl_idname = "FACECORE_PT_view3d"
    bl_label = "facecore"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "facecore"

    def draw(self, context):
        draw_settings(self.layout, context)


class FACECORE_PT_clip(bpy.types.Panel):
    bl_idname = "FACECORE_PT_clip"
    bl_label = "facecore"
    bl_space_type = "CLIP_EDITOR"
    bl_region_type = "UI"
    bl_category = "facecore"

    def draw(self, context):
        draw_settings(self.layout, context)


CLASSES = [FACECORE_PT_view3d, FACECORE_PT_clip]

"""Operators of the facecore add-on (idnames ``facecore.*``).

Blender glue only: the operators read ``scene.facecore`` (``properties.py``) and call the ``facecore``
library and the sibling modules. Operators that change Blender data have ``bl_options`` UNDO, so one
Ctrl-Z undoes an Apply or a demo avatar.

* ``facecore.track``: runs ``facecore track`` in a background process (``trackjob``). Invoked from the
  UI it is modal (a timer polls the process, the panel shows progress, Esc or ``facecore.track_cancel``
  cancels); run as ``EXEC_DEFAULT`` (scripts, headless) it blocks. The result is cached next to the
  .blend and reused unless ``force``.
* ``facecore.apply``: writes a new Action from the cached track / a clip file.
* ``facecore.create_demo_avatar``: builds the demo head and points the settings at it.
"""

import bpy
from bpy.props import BoolProperty

from . import trackjob

_jobs: dict = {}  # scene name -> TrackJob currently running


def _settings(context):
    return context.scene.facecore



def _track_is_current(path) -> bool:
    """A cached track made by this facecore version and head model (else it is re-tracked)."""
    from facecore.track.trackfile import Track, TrackFileError

    try:
        return Track.load(path).is_current()
    except TrackFileError:
        return False

class FACECORE_OT_create_demo_avatar(bpy.types.Operator):
    """Create the demo head (mesh, eyes, teeth, FAP- and ARKit-named shape keys, head bone)"""

    bl_idname = "facecore.create_demo_avatar"
    bl_label = "Create Demo Avatar"
    bl_options = {"REGISTER", "UNDO"}

    synthetic: BoolProperty(name="Synthetic", default=False,
                            description="Use the synthetic stand-in face instead of the head model")

    def execute(self, context):
        from . import avatar

        try:
            result = avatar.build_demo_avatar(context.scene, synthetic=True if self.synthetic else None)
        except Exception as exc:  # noqa: BLE001 - reported to the user
            self.report({"ERROR"}, f"facecore: demo avatar failed: {exc}")
            return {"CANCELLED"}
        st = _settings(context)
        st.armature = result.armature
        st.bone = result.bone
        st.mesh = result.mesh
        st.head_target = "bone"
        self.report({"INFO"}, f"facecore: demo avatar with {result.n_shape_keys} shape keys ({result.source})")
        return {"FINISHED"}


class FACECORE_OT_apply(bpy.types.Operator):
    """Write the tracked head rotation and shape keys into a new Action (existing animation is kept)"""

    bl_idname = "facecore.apply"
    bl_label = "Apply"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import apply as _apply

        try:
            report = _apply.apply_from_settings(context, _settings(context))
        except (ValueError, OSError, RuntimeError) as exc:
            self.report({"ERROR"}, f"facecore: {exc}")
            return {"CANCELLED"}
        for line in report.warnings() + list(getattr(report, "notes", [])):
            self.report({"WARNING"}, line)
        self.report({"INFO"}, report.summary())
        return {"FINISHED"}


def _check_video(path: str) -> int:
    """Open ``path`` with facecore's OpenCV reader (not Blender's image cache); returns its frame count."""
    from facecore import video

    with video.open(path) as v:
        return int(v.frame_count)


class FACECORE_OT_track(bpy.types.Operator):
    """Track the face in the video in a background process (the UI stays responsive; Esc cancels)"""

    bl_idname = "facecore.track"
    bl_label = "Track"
    bl_options = {"REGISTER"}

    force: BoolProperty(name="Re-track", default=False, description="Ignore the cached track")

    _timer = None
    _job = None

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.scene.name not in _jobs

    def _start(self, context):
        from . import apply as _apply

        st = _settings(context)
        path = _apply.video_path(st)
        if not path:
            raise ValueError("pick a Movie Clip or a video file first")
        try:
            _check_video(path)
        except (OSError, RuntimeError, ValueError) as exc:
            raise ValueError(str(exc)) from exc
        out = trackjob.cache_path(path, bpy.data.filepath)
        if out.is_file() and not self.force and _track_is_current(out):
            st.track_path = str(out)
            st.status = f"using cached track {out.name}"
            return None
        from .properties import preferences

        prefs = preferences(context)
        env = {}
        if prefs is not None and prefs.landmark_model:
            env["FACECORE_SHAPE_PREDICTOR"] = bpy.path.abspath(prefs.landmark_model)
        job = trackjob.TrackJob(path, out, env=env)
        _jobs[context.scene.name] = job
        st.track_running, st.track_progress, st.status = True, 0.0, f"tracking {path}"
        return job

    def _finish(self, context, job):
        st = _settings(context)
        _jobs.pop(context.scene.name, None)
        st.track_running = False
        if job.state == "done":
            st.track_path = str(job.out)
            st.track_progress = 1.0
            st.status = f"tracked: {job.out.name}"
            self.report({"INFO"}, f"facecore: track cached at {job.out}")
            return {"FINISHED"}
        if job.state == "cancelled":
            st.status = "tracking cancelled"
            self.report({"WARNING"}, "facecore: tracking cancelled")
            return {"CANCELLED"}
        st.status = job.error
        self.report({"ERROR"}, f"facecore: {job.error}")
        return {"CANCELLED"}

    def _start_or_report(self, context):
        """``(job, None)`` for a started job, else ``(None, result)``: FINISHED for a cached track, CANCELLED
        (with the error reported) for a bad input."""
        try:
            job = self._start(context)
        except (ValueError, OSError) as exc:
            self.report({"ERROR"}, f"facecore: {exc}")
            return None, {"CANCELLED"}
        return (job, None) if job is not None else (None, {"FINISHED"})

    def execute(self, context):
        job, result = self._start_or_report(context)
        if job is None:
            return result
        job.wait()
        return self._finish(context, job)

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        job, result = self._start_or_report(context)
        if job is None:
            return result
        self._job = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC":
            job.cancel()
        if event.type in ("TIMER", "ESC"):
            state = job.poll()
            _settings(context).track_progress = job.progress
            for area in context.screen.areas if context.screen else ():
                area.tag_redraw()
            if state != "running":
                context.window_manager.event_timer_remove(self._timer)
                return self._finish(context, job)
        return {"PASS_THROUGH"}


class FACECORE_OT_track_cancel(bpy.types.Operator):
    """Cancel the running background track"""

    bl_idname = "facecore.track_cancel"
    bl_label = "Cancel Tracking"

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.scene.name in _jobs

    def execute(self, context):
        job = _jobs.get(context.scene.name)
        if job is not None:
            job.cancel()  # the modal operator notices and finishes
        return {"FINISHED"}


CLASSES = [FACECORE_OT_create_demo_avatar, FACECORE_OT_apply, FACECORE_OT_track, FACECORE_OT_track_cancel]


def register_extra():
    from . import preview

    preview.register_extra()


def unregister_extra():
    from . import preview

    preview.unregister_extra()
    for job in list(_jobs.values()):
        job.cancel()
    _jobs.clear()

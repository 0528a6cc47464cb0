"""Facial keys for the user's own head mesh (issue 13 item 1): Blender glue around ``facecore.transfer``.

Reads the selected mesh (world space, triangulated), finds its 68 landmarks on orthographic Workbench renders
(``facecore.transfer.landmarks``: each of ``CANDIDATE_VIEWS`` until facecore's detector finds a face, then any
axis and the views between them turned in the image plane; then a render zoomed on that face for the predictor) unless a JSON of 68 world-space points is given, runs the
transfer and writes the FAP- and ARKit-named shape keys on the mesh (object space) with ``facecore_fap_ranges``
on the object, as the demo avatar has them; other mesh objects of the scene that sit where facecore's eyes,
teeth, tongue or lashes sit after the registration get the keys that move those (``facecore.transfer.helpers``).
``facecore avatar --from`` and the operator
``facecore.add_facial_keys`` ("Add facial keys to the selected head") both call :func:`add_facial_keys`.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import bpy
import numpy as np

from facecore.retarget import keybasis

from .console import quiet_stderr, quiet_stdout

RENDER_PX = 512


def mesh_arrays(ob):
    """World-space vertices (n,3) and triangles (m,3) of the mesh object ``ob`` (its rest mesh, no modifiers)."""
    me = ob.data
    me.calc_loop_triangles()
    n = len(me.vertices)
    co = np.empty(n * 3, np.float64)
    me.vertices.foreach_get("co", co)
    tri = np.empty(len(me.loop_triangles) * 3, np.int64)
    me.loop_triangles.foreach_get("vertices", tri)
    M = np.array(ob.matrix_world, dtype=np.float64)
    V = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    return V, tri.reshape(-1, 3)


def _render(scene, objects, view, path) -> np.ndarray:
    """Render only ``objects`` with an orthographic camera of ``view`` (Workbench) -> uint8 BGR image."""
    import cv2
    import mathutils

    from . import render

    render.setup(scene, view.width, view.height)
    scene.display.shading.show_cavity = True
    cam = bpy.data.objects.get("facecore_transfer_camera")
    if cam is None:
        cam = bpy.data.objects.new("facecore_transfer_camera", bpy.data.cameras.new("facecore_transfer_camera"))
        scene.collection.objects.link(cam)
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = float(view.scale)
    cam.data.sensor_fit = "AUTO"
    cam.data.clip_start = 1e-4 * view.scale
    cam.data.clip_end = 1e3 * view.scale
    f, u = mathutils.Vector(view.forward), mathutils.Vector(view.up)
    rot = mathutils.Matrix((f.cross(u), u, -f)).transposed()  # camera looks along -local Z, local Y up
    cam.matrix_world = mathutils.Matrix.Translation(mathutils.Vector(view.centre) - f * 50.0 * view.scale) @ \
        rot.to_4x4()
    hidden = {}
    for o in scene.objects:
        if o.type in {"MESH", "CURVE", "SURFACE", "META", "FONT"} and o not in objects:
            hidden[o.name] = o.hide_render
            o.hide_render = True
    prev, scene.camera = scene.camera, cam
    try:
        scene.render.filepath = str(path)
        with quiet_stdout(), quiet_stderr():
            bpy.ops.render.render(write_still=True, scene=scene.name)
    finally:
        scene.camera = prev
        for name, h in hidden.items():
            scene.objects[name].hide_render = h
    img = cv2.imread(str(path))
    if img is None:
        raise RuntimeError(f"{path}: the landmark render was not written")
    return img


def find_landmarks(scene, ob, V, T, work_dir=None):
    """68 world-space landmarks of the head ``ob`` (vertices V, triangles T, world) and the view that found them.
    Raises ``LandmarkError`` when no view shows a face to facecore's detector."""
    from facecore.transfer import landmarks as L

    def points_on(view, img, name):
        """68 back-projected points from a view on which a face was detected (zoomed render first); None unless
        there are enough of them and they fit a face."""
        found = L.detect(img)
        if found is None:
            return None, view
        close = L.zoom(view, found[1], margin=1.8)
        found2 = L.detect(_render(scene, [ob], close, d / f"{name}_face.png"))
        pts, v = (found2[0], close) if found2 is not None else (found[0], view)
        X = L.back_project(pts, v, V, T)
        return (X if np.isfinite(X).all(1).sum() >= 40 and L.fits_face(X, _model()) else None), v

    def search(view, img, name, turns):
        """The first turn of ``turns`` under which the render ``img`` of ``view`` shows a face whose points are
        found (:func:`points_on` on the turned view's own render): ``(points, view)``, or ``(None, view)``."""
        for deg, tv, _ in L.detect_turned(img, view, turns):
            X, v = points_on(tv, img if deg == 0 else _render(scene, [ob], tv, d / f"{name}_turned{deg}.png"),
                             f"{name}t{deg}")
            if X is not None:
                return X, v
        return None, view

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(work_dir or tmp)
        axes = L.CANDIDATE_VIEWS + L.EXTRA_VIEWS
        views = [L.view_for(V, fwd, up, RENDER_PX, RENDER_PX) for fwd, up in axes + L.OBLIQUE_VIEWS]
        images = {}
        for i, view in enumerate(views[:len(L.CANDIDATE_VIEWS)]):  # the usual axes, upright: one render each
            images[i] = _render(scene, [ob], view, d / f"view{i}.png")
            X, v = points_on(view, images[i], f"view{i}")
            if X is not None:
                break
        else:  # any axis, then between the axes, the render turned in the image plane
            X = None
            for i, view in enumerate(views):
                img = images.get(i)
                if img is None:
                    img = images[i] = _render(scene, [ob], view, d / f"view{i}.png")
                X, v = search(view, img, f"view{i}", L.IMAGE_TURNS_DEG[1:] if i < len(L.CANDIDATE_VIEWS) else
                              L.IMAGE_TURNS_DEG)
                if X is not None:
                    break
        if X is None:
            n_dirs = len({tuple(np.round(v.forward, 6)) for v in views})
            raise L.LandmarkError(f"{ob.name}: facecore's face detector found no face on renders of the mesh "
                                  f"from {n_dirs} directions (the 6 axes and the {len(L.OBLIQUE_VIEWS)} between "
                                  f"them), each turned in {L.TURN_STEP_DEG} deg steps (give the landmarks as a "
                                  "JSON of 68 points)")
        for k in range(3):  # a face seen obliquely: again straight along the forward axis its points give
            straight = L.facing_view(V, X, v, _model(), RENDER_PX, RENDER_PX)
            if straight is None:
                break
            # the up the points give may be off too: the render is searched turned in the image plane
            X2, v2 = search(straight, _render(scene, [ob], straight, d / f"facing{k}.png"), f"facing{k}",
                            L.IMAGE_TURNS_DEG)
            if X2 is None:
                break
            X, v = X2, v2
        return X, v


def write_keys(ob, keyset, ranges: bool = True) -> int:
    """The key set's shape keys on ``ob`` (object space; existing keys of the same names are replaced) and, with
    ``ranges``, its FAP ranges as ``facecore_fap_ranges`` and its key basis as ``facecore_key_basis``. Returns the
    number of keys written."""
    if ob.data.shape_keys is None:
        ob.shape_key_add(name="Basis", from_mix=False)
    kbs = ob.data.shape_keys.key_blocks
    basis = ob.data.shape_keys.reference_key
    n = len(ob.data.vertices)
    base = np.empty(n * 3, np.float64)
    basis.data.foreach_get("co", base)
    base = base.reshape(-1, 3)
    Minv = np.linalg.inv(np.array(ob.matrix_world, dtype=np.float64)[:3, :3])
    for name, off in zip(keyset.names, keyset.offsets):
        kb = kbs.get(name)
        if kb is None:
            kb = ob.shape_key_add(name=name, from_mix=False)
        kb.data.foreach_set("co", (base + off @ Minv.T).astype(np.float32).ravel())
        kb.slider_min = float(keyset.slider_min.get(name, 0.0))
        kb.slider_max = 1.0
        kb.value = 0.0
    if ranges:
        from .pipeline import RANGES_PROP  # here: pipeline imports the retarget chain (SciPy), not needed to register

        ob[RANGES_PROP] = json.dumps({str(k): list(v) for k, v in keyset.fap_ranges.items()})
        if keyset.basis is not None:
            ob[keybasis.PROP] = keyset.basis.to_json()
    ob.data.update()
    return len(keyset.names)


def contact_sheet(scene, ob, view, keyset, out_path, cols: int = 8, tile: int = 240) -> Path:
    """Workbench renders of ``ob`` from the landmark ``view`` (zoomed on the face): neutral, every FAP key at 1.0
    and at ``slider_min`` (bidirectional), then every ARKit key at 1.0; one labelled PNG."""
    import cv2

    from facecore.transfer.landmarks import OrthoView

    from .render import save_sheet, set_keys

    v = OrthoView(view.centre, view.forward, view.up, view.scale * 0.7, tile, tile)
    tiles = [("neutral", {})]
    for name, kind in zip(keyset.names, keyset.kinds):
        tiles.append((name + (" +" if kind == "fap" else ""), {name: 1.0}))
        if keyset.slider_min.get(name, 0.0) < 0:
            tiles.append((name + " -", {name: keyset.slider_min[name]}))
    images = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i, (label, values) in enumerate(tiles):
                set_keys([ob], values)
                img = _render(scene, [ob], v, Path(tmp) / f"t{i:03d}.png")
                cv2.putText(img, label[:30], (4, 14), cv2.FONT_HERSHEY_PLAIN, 0.9, (255, 255, 255), 1, cv2.LINE_AA)
                images.append(img)
    finally:
        set_keys([ob], {})
    return save_sheet(images, cols, out_path)


def _model():
    from facecore import model

    return model.load()


def _fdt():
    from facecore import fdt

    return fdt.load()


def add_facial_keys(ob, scene=None, landmarks_path=None, report_path=None, sheet_path=None) -> dict:
    """The whole transfer onto the mesh object ``ob``; returns the coverage report (``facecore.transfer``'s, plus
    how the landmarks were found), also written to ``report_path`` as JSON when given."""
    from facecore import transfer
    from facecore.transfer import landmarks as L

    scene = scene or bpy.context.scene
    if ob is None or ob.type != "MESH":
        raise L.LandmarkError(f"{getattr(ob, 'name', ob)}: not a mesh object")
    V, T = mesh_arrays(ob)
    if landmarks_path:
        lm = L.load_points(landmarks_path)
        view = L.view_for(V, *L.CANDIDATE_VIEWS[0], RENDER_PX, RENDER_PX)
        how = f"landmarks from {landmarks_path}"
        detected = False
    else:
        lm, view = find_landmarks(scene, ob, V, T)
        detected = True
        how = "landmarks found on an orthographic render (forward %s, up %s)" % (
            [round(float(x), 3) for x in view.forward], [round(float(x), 3) for x in view.up])
    try:
        res = transfer.transfer(V, T, lm, detected=detected)
    except ValueError as exc:
        raise L.LandmarkError(f"{ob.name}: {exc}") from exc
    n = write_keys(ob, res.keys)
    from facecore.transfer import helpers

    others = {o.name: mesh_arrays(o)[0] for o in scene.objects
              if o.type == "MESH" and o is not ob and len(o.data.vertices) and not o.name.startswith("facecore_transfer")}
    matched = helpers.match(_model(), res.reg, others)
    helper_rep = {}
    for oname, hname in sorted(matched.items()):
        hk = helpers.keys(_model(), _fdt(), res.reg, hname, others[oname], res.fapu, res.keys)
        helper_rep[oname] = {"helper": hname, "keys": write_keys(bpy.data.objects[oname], hk, ranges=False)}
    rep = res.report()
    rep["helpers"] = helper_rep
    rep.update({"object": ob.name, "landmarks": how, "keys_written": n,
                "landmarks_world": [None if not np.isfinite(p).all() else [float(x) for x in p] for p in lm]})
    if sheet_path:
        if landmarks_path:  # no detector view: frame the registered face along its own forward axis
            fwd, up = res.reg.facing
            face = V[res.corr.weight > 0.5]
            view = L.view_for(face if len(face) else V, -fwd, up, RENDER_PX, RENDER_PX)
        rep["sheet"] = str(contact_sheet(scene, ob, view, res.keys, sheet_path))
    if report_path:
        Path(report_path).parent.mkdir(parents=True, exist_ok=True)
        Path(report_path).write_text(json.dumps(rep, indent=1))
        rep["report"] = str(report_path)
    return rep


class FACECORE_OT_add_facial_keys(bpy.types.Operator):
    """Add FAP- and ARKit-named shape keys to the selected head mesh (expression transfer from facecore's head)"""

    bl_idname = "facecore.add_facial_keys"
    bl_label = "Add facial keys to the selected head"
    bl_options = {"REGISTER", "UNDO"}

    landmarks: bpy.props.StringProperty(name="Landmarks JSON", subtype="FILE_PATH", default="",
                                        description="68 world-space points (optional; default: found on a render)")

    @classmethod
    def poll(cls, context):
        ob = context.active_object
        return ob is not None and ob.type == "MESH"

    def execute(self, context):
        from facecore.transfer.landmarks import LandmarkError

        ob = context.active_object
        try:
            rep = add_facial_keys(ob, context.scene, landmarks_path=bpy.path.abspath(self.landmarks) or None)
        except (LandmarkError, OSError, RuntimeError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{ob.name}: {rep['keys_written']} facial keys (landmark residual "
                              f"{rep['landmark_residual_mm']['rms_trusted']:.1f} mm RMS, unit {rep['unit']})")
        return {"FINISHED"}


CLASSES = [FACECORE_OT_add_facial_keys]


def import_head(path, object_name=None):
    """Open (.blend) or import (.obj/.fbx/.glb/.gltf) ``path`` into an empty file; return the head mesh object:
    ``object_name`` or else the mesh with the most vertices. Errors (``LandmarkError``) name the file."""
    from facecore.transfer.landmarks import LandmarkError

    p = Path(path)
    if not p.is_file():
        raise LandmarkError(f"{p}: no such file")
    ext = p.suffix.lower()
    try:
        with quiet_stdout(), quiet_stderr():
            if ext == ".blend":
                bpy.ops.wm.open_mainfile(filepath=str(p), load_ui=False, use_scripts=False)
            else:
                bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
                if ext == ".obj":
                    bpy.ops.wm.obj_import(filepath=str(p))
                elif ext == ".fbx":
                    bpy.ops.import_scene.fbx(filepath=str(p))
                elif ext in (".glb", ".gltf"):
                    bpy.ops.import_scene.gltf(filepath=str(p))
                else:
                    raise LandmarkError(f"{p}: unsupported head file (use .blend, .obj, .fbx, .glb or .gltf)")
    except RuntimeError as exc:
        raise LandmarkError(f"{p}: cannot be read ({str(exc).strip().splitlines()[-1] if str(exc).strip() else exc})") from exc
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    if object_name:
        ob = bpy.data.objects.get(object_name)
        if ob is None or ob.type != "MESH":
            raise LandmarkError(f"{p}: no mesh object named {object_name!r} (meshes: "
                                f"{', '.join(o.name for o in meshes) or 'none'})")
        return ob
    if not meshes:
        raise LandmarkError(f"{p}: the file has no mesh object")
    return max(meshes, key=lambda o: len(o.data.vertices))


def avatar_from_file(head, out, object_name=None, landmarks=None, report=None, sheet=None) -> dict:
    """``facecore avatar --from HEAD``: the head file's mesh with facial keys added, saved as ``out`` (.blend)."""
    from facecore.transfer.landmarks import LandmarkError

    from .pipeline import save_blend

    if Path(out).resolve() == Path(head).resolve():
        raise LandmarkError(f"{out}: the head file is never modified; --out must be another file")
    if not str(out).lower().endswith(".blend"):
        raise LandmarkError(f"{out}: the output must be a .blend file")
    ob = import_head(head, object_name)
    rep = add_facial_keys(ob, bpy.context.scene, landmarks_path=landmarks, report_path=None, sheet_path=sheet)
    rep["out"] = str(save_blend(out))
    rep["from"] = str(head)
    if report:
        Path(report).parent.mkdir(parents=True, exist_ok=True)
        Path(report).write_text(json.dumps(rep, indent=1))
        rep["report"] = str(report)
    return rep

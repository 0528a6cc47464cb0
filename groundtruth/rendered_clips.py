"""Rendered clips of the head model with known head pose and expression (ground truth for the tracker's and the
landmark front end's tests and benchmarks, issue 5).

A clip is the head model with an identity, animated with head rotations ``rot_deg`` (F, 3) ``[pitch, yaw, roll]``
(MPEG-4 signs, degrees, relative to frontal) and ARKit expression weights (0..1 per frame), rendered 320x240
(headless ``bpy``) by the demo clip's frontal camera (``facecore_blender.render.frame_camera``, margin 1.3).

Identity (``identity=``):

* ``"heldout"`` (default of :func:`render_clip`, the tracker acceptance clips): ``groundtruth.heldout.heldout_identity(
  seed)``, a head made only of identity targets held out of the tracker's identity basis;
* ``"basis"``: ``sample_identity(default_rng(seed), 1.0, 10 components)`` of the basis itself (the demo
  performer's recipe; the demo clip uses seed 7), inside the tracker's identity space.

Renderer (``renderer=``):

* ``"cycles"`` (default of :func:`render_clip`): ``groundtruth.render_cycles``: painted skin texture from the MPFB2 UV
  masks, eyebrows, lashes, iris/pupil eyes, key/fill/rim light, Cycles 4 samples + OpenImageDenoise (slow: a
  96-frame clip takes minutes on 2 shared cores; ``main`` prints the seconds per frame);
* ``"workbench"``: flat materials (lips, brows, irises), Workbench studio light, several times faster.

Per frame the render also records the truth: the camera-frame head pose ``R`` (F, 3, 3) / ``T`` (F, 3) mm read
from the posed rig (``X_cam = R X_head + T``, OpenCV camera frame) and the 68 landmarks of the posed, expressive
mesh projected into the image (``lm2d`` (F, 68, 2), inner points from ``lm_vertices``/``lm_bary``, jaw points
by ``HeadModel.jaw_contour`` for the pose).

Frames are cached by a content hash (:func:`clip_key`: recipe, renderer, identity mode and mesh vertices, head
model, the rendering code by :func:`groundtruth.cachekey.code_digest`, not by file names) under
``facecore.paths.cache_dir("renders")``; a cached clip loads in well under a second.

    clip = render_clip(201, rot_deg, {"jawOpen": w})   # -> Clip(images BGR uint8, focal_px, rot_deg, arkit, ...)
    .venv/bin/python -m groundtruth.rendered_clips 201 96 [--renderer cycles|workbench] [--identity heldout|basis]
        [--report] [--sheet out.png]
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundtruth.cachekey import code_digest

SIZE = (320, 240)

RENDERERS = ("cycles", "workbench")
IDENTITIES = ("heldout", "basis")


@dataclass
class Clip:
    images: list  # (H, W, 3) uint8 BGR per frame
    focal_px: float
    rot_deg: np.ndarray  # (F, 3) [pitch, yaw, roll] degrees
    arkit: dict  # name -> (F,) weights 0..1
    seed: int
    lm2d: np.ndarray | None = None  # (F, 68, 2) projected landmarks of the rendered mesh (image frame, px)
    T: np.ndarray | None = None  # (F, 3) camera-frame head translation, mm
    R: np.ndarray | None = None  # (F, 3, 3) camera-frame head rotation (X_cam = R X_head + T)
    renderer: str = "workbench"
    identity: str = "basis"
    info: dict | None = None  # meta.json of the render (timing, denoiser, key)


class _Identity:
    """The head model with the neutral vertices ``mean`` of another identity (duck-types what
    ``avatar_spec.build_spec`` reads, like ``facecore_blender.democlip._Performer``)."""

    def __init__(self, model, mean: np.ndarray, seed: int):
        self._m = model
        self.mean = np.asarray(mean, np.float64)
        if self.mean.shape != model.mean.shape:
            raise ValueError(f"identity vertices {self.mean.shape} do not fit the head model {model.mean.shape}")
        self.seed = seed

    def __getattr__(self, name):
        return getattr(self._m, name)

    def fp_positions(self, shape=None, names=None):
        return self._m.fp_positions(self.mean if shape is None else shape, names)


def identity_vertices(seed: int, identity: str = "heldout") -> np.ndarray:
    """Full-resolution (V, 3) neutral vertices (mm, head frame) of the clip performer; see the module docstring."""
    from facecore import model as hm

    if identity == "basis":
        m = hm.load()
        a = m.sample_identity(np.random.default_rng(seed), scale=1.0, n_components=min(10, m.n_id))
        return m.shape(a_id=a)
    if identity == "heldout":
        from groundtruth.heldout import heldout_identity

        return np.asarray(heldout_identity(seed), np.float64)
    raise ValueError(f"identity must be one of {IDENTITIES}, got {identity!r}")


def _truth(scene, res, model, shape_head: np.ndarray, cam, frames) -> dict:
    """Per frame: camera-frame head pose (R, T mm, OpenCV axes) of the posed rig and the 68 landmarks of the
    evaluated (posed + expressive) head mesh projected by the pinhole camera (principal point at the centre)."""
    import bpy
    from mathutils import Matrix

    from facecore.model import barycentric
    from facecore.retarget.rotation import HEAD_TO_BLENDER

    W, H = SIZE
    f = cam.data.lens / cam.data.sensor_width * W
    D = np.diag([1.0, -1.0, -1.0])
    pb = res.armature.pose.bones[res.bone]
    head = res.mesh
    n = len(head.data.vertices)
    Rs, Ts, L = [], [], []
    for fr in frames:
        scene.frame_set(int(fr))
        Cinv = np.array(cam.matrix_world.inverted())
        M = np.array(res.armature.matrix_world @ pb.matrix @ pb.bone.matrix_local.inverted())
        A = D @ (Cinv @ M)[:3, :3] @ HEAD_TO_BLENDER  # head-frame direction -> camera frame
        R = A / np.cbrt(np.linalg.det(A))
        T = 1000.0 * D @ (Cinv @ M)[:3, 3]
        dg = bpy.context.evaluated_depsgraph_get()
        ev = head.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.empty(3 * n, np.float32)
        me.vertices.foreach_get("co", co)
        mw = np.array(ev.matrix_world)
        ev.to_mesh_clear()
        Xw = co.reshape(-1, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3]
        Xc = 1000.0 * ((Xw @ Cinv[:3, :3].T + Cinv[:3, 3]) @ D.T)  # camera frame, mm
        shape = (Xc - T) @ R  # back into the head frame (posed mesh without the rigid motion)
        lm = barycentric(Xc, model.lm_vertices, model.lm_bary)
        lm[:17] = Xc[model.jaw_contour(shape, R, T, f)]
        uv = f * lm[:, :2] / lm[:, 2:3] + np.array([(W - 1) / 2.0, (H - 1) / 2.0])
        Rs.append(R)
        Ts.append(T)
        L.append(uv)
    return {"R": np.round(Rs, 9).tolist(), "T": np.round(Ts, 6).tolist(), "lm2d": np.round(L, 4).tolist()}


def _render(seed: int, rot_deg: np.ndarray, arkit: dict, out_dir: Path, *, purpose: str = "rendered clip",
            prefix: str = "frame", action: str = "clip", renderer: str = "workbench", vertices=None,
            identity: str = "basis", truth: bool = False) -> dict:
    """Render the head of identity ``seed`` (or of the neutral ``vertices`` (V, 3) mm when given) with per-frame
    ``rot_deg`` ``[pitch, yaw, roll]`` degrees and ARKit weights ``arkit`` (name -> (F,)) into
    ``out_dir/<prefix>NNNN.png`` (``renderer`` "workbench" or "cycles", ``SIZE``). Returns the file names, the
    render camera's focal length in pixels, seconds per frame, and with ``truth`` the per-frame pose and
    projected landmarks (:func:`_truth`). Runs in a process with bpy."""
    import time

    import bpy

    from facecore import model as hm
    from facecore.retarget import avatar_spec as S
    from facecore.retarget import rotation as rotm
    from facecore.retarget.mapping import Evaluation, HeadSpec
    from facecore_blender import animation, avatar, render as rnd
    from facecore_blender.democlip import _Performer

    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    m = hm.load()
    if vertices is None:
        perf = _Performer(m, seed)
        src = f"{purpose} (hm08, identity seed {seed})"
    else:
        perf = _Identity(m, vertices, seed)
        src = f"{purpose} (hm08, {identity} identity seed {seed})"
    spec = S.build_spec(perf, None, source=src)
    if renderer == "cycles":
        from groundtruth import render_cycles

        render_cycles.prepare_spec(spec, m)
    res = avatar.build(spec, scene)
    n = len(rot_deg)
    H = rotm.euler_to_head_rotation(*np.radians(rot_deg).T)
    ev = Evaluation(frames=np.arange(n), fps=24.0, channels={f"key:{k}": np.asarray(v, float) for k, v in arkit.items()},
                    head=rotm.make_continuous(rotm.matrix_to_quat(H)), head_spec=HeadSpec("bone", res.bone))
    animation.apply_evaluation(ev, meshes=res.parts, armature=res.armature, scene=scene, action_name=action)
    rnd.setup(scene, *SIZE)
    scene.frame_set(1)
    cam = rnd.frame_camera(scene, res.parts, margin=1.3)
    scene.frame_start, scene.frame_end = 1, n
    extra = {"renderer": renderer}
    if renderer == "cycles":
        extra.update(render_cycles.setup(scene, res, m, cam))
    if truth:
        extra.update(_truth(scene, res, m, perf.mean, cam, range(1, n + 1)))
    t0 = time.perf_counter()
    paths = rnd.render_frames(scene, range(1, n + 1), out_dir, prefix=prefix)
    extra["seconds_per_frame"] = (time.perf_counter() - t0) / max(n, 1)
    return {"paths": [p.name for p in paths], "focal_px": cam.data.lens / cam.data.sensor_width * SIZE[0], **extra}


def clip_key(seed: int, rot_deg, arkit: dict, renderer: str = "cycles", identity: str = "heldout",
             vertices=None) -> str:
    """Content hash of a clip: recipe (seed, rotations, ARKit weights, size), renderer and identity mode, the
    performer's neutral vertices (sha256 of the rounded (V, 3) mm array; computed from ``seed``/``identity``
    when not given), the head model file, the code of :func:`_render` and :func:`_truth`, and for Cycles the
    code of ``render_cycles`` (painter, materials, lights, sampling). Code enters by :func:`code_digest` (its syntax
    without docstrings and imports), so moving or renaming these files does not re-render a clip."""
    from facecore.model import MODEL_FILE
    from groundtruth import render_cycles

    if vertices is None:
        vertices = identity_vertices(seed, identity)
    h = hashlib.sha256()
    h.update(json.dumps([3, seed, np.round(np.asarray(rot_deg, float), 6).tolist(),
                         {k: np.round(np.asarray(v, float), 6).tolist() for k, v in sorted(arkit.items())},
                         SIZE, renderer, identity]).encode())
    h.update(hashlib.sha256(np.ascontiguousarray(np.round(np.asarray(vertices, np.float64), 6)).tobytes()).digest())
    h.update(MODEL_FILE.read_bytes())
    for fn in (_render, _truth):  # how the scene is built and the truth read
        h.update(code_digest(fn))
    if renderer == "cycles":
        h.update(code_digest(render_cycles))
    return h.hexdigest()[:20]


def clip_dir(seed: int, rot_deg, arkit: dict, renderer: str = "cycles", identity: str = "heldout",
             vertices=None) -> Path:
    """The cache folder of a clip (created); ``meta.json`` in it marks a complete render."""
    from facecore.paths import cache_dir

    key = clip_key(seed, rot_deg, arkit, renderer, identity, vertices)
    return cache_dir("renders", f"clip_{seed}_{renderer}_{identity}_{key}")


def cached_render(d: Path, render) -> tuple[dict, list]:
    """``(meta, images BGR uint8)`` of the clip cached in the folder ``d``; ``render()`` (which writes the frames
    into ``d`` and returns the meta dict) runs first when ``meta.json`` is missing, which is written last, so that
    it marks a complete render."""
    import cv2

    meta = d / "meta.json"
    if not meta.exists():
        info = render()
        info["key"] = d.name
        tmp = d / "meta.json.tmp"
        tmp.write_text(json.dumps(info))
        tmp.replace(meta)
    info = json.loads(meta.read_text())
    images = [cv2.imread(str(d / p)) for p in info["paths"]]
    if any(im is None for im in images):
        raise FileNotFoundError(f"{d}: a cached frame is missing or unreadable; delete the directory to re-render")
    return info, images


def render_clip(seed: int, rot_deg, arkit: dict | None = None, *, renderer: str = "cycles",
                identity: str = "heldout") -> Clip:
    """Render (or load from the cache) a clip; see the module docstring."""
    rot_deg = np.asarray(rot_deg, float)
    arkit = {k: np.asarray(v, float) for k, v in (arkit or {}).items()}
    verts = identity_vertices(seed, identity)
    d = clip_dir(seed, rot_deg, arkit, renderer, identity, verts)
    info, images = cached_render(d, lambda: _render(seed, rot_deg, arkit, d, renderer=renderer, vertices=verts,
                                                    identity=identity, truth=True))
    lm2d = np.asarray(info["lm2d"], float) if "lm2d" in info else None
    T = np.asarray(info["T"], float) if "T" in info else None
    R = np.asarray(info["R"], float) if "R" in info else None
    small = {k: v for k, v in info.items() if k not in ("lm2d", "T", "R", "paths")}
    return Clip(images, float(info["focal_px"]), rot_deg, arkit, seed, lm2d, T, R, renderer, identity, small)


def motion(n: int, seed: int, fps: float = 24.0, amp=(10.0, 25.0, 6.0)):
    """A smooth head-pose and expression trajectory: ``(rot_deg (n, 3), arkit {name: (n,)})``.

    Sums of two sinusoids per axis with random periods/phases (amplitudes ``amp`` degrees pitch/yaw/roll), a
    jaw opening, a blink and a smile at random times, neutral frames in between."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    rot = np.zeros((n, 3))
    for k in range(3):
        for w in (0.7, 0.3):
            per = rng.uniform(2.0, 5.0)
            rot[:, k] += w * amp[k] * np.sin(2 * np.pi * t / per + rng.uniform(0, 2 * np.pi))

    def bump(a, b, peak):
        f = np.arange(n, dtype=float)
        return np.clip(peak * np.sin(np.pi * np.clip((f - a) / (b - a), 0, 1)), 0, 1)

    slots = np.sort(rng.choice(np.arange(4), 3, replace=False)) * (n // 4) + rng.integers(2, max(3, n // 12), 3)
    jl, bl, sl = int(n // 5), int(n // 14) + 4, int(n // 5)
    arkit = {"jawOpen": bump(slots[0], slots[0] + jl, rng.uniform(0.5, 0.8)),
             "eyeBlinkLeft": bump(slots[1], slots[1] + bl, 1.0),
             "eyeBlinkRight": bump(slots[1], slots[1] + bl, 1.0),
             "mouthSmileLeft": bump(slots[2], slots[2] + sl, rng.uniform(0.5, 0.8)),
             "mouthSmileRight": bump(slots[2], slots[2] + sl, rng.uniform(0.5, 0.8))}
    return rot, arkit


def track_clip(clip: Clip, config=None):
    """Run ``facecore.track.Tracker`` over the clip's frames: ``(rotation_deg (F, 3), expression (F, K), names)``."""
    from facecore.track.tracker import Tracker, TrackerConfig

    cfg = config or TrackerConfig()
    if cfg.focal_px is None:
        cfg.focal_px = clip.focal_px
    tr = Tracker(SIZE[0], SIZE[1], config=cfg)
    rot, exp = [], []
    for i, im in enumerate(clip.images):
        r = tr.process(im, index=i, time=i / 24.0)
        rot.append(r.rotation_deg)
        exp.append(r.expression)
    return np.array(rot, float), np.array(exp, float), list(tr.model.exp_names)


def pnp_baseline(clip: Clip, landmarks=None):
    """Per-frame landmarks (Haar detection + 68-point predictor from the box) + PnP on the inner landmarks of the
    mean head: ``rotation_deg (F, 3)`` (NaN where no face was detected). With ``landmarks`` (F, 68, 2) given (e.g.
    the projected truth ``clip.lm2d``) PnP runs on those instead: the floor set by the mean-head model alone."""
    from facecore import model as hm
    from facecore.landmarks import FaceDetector, ShapePredictor
    from facecore.track.camera import Camera
    from facecore.track.deformable import DeformableModel
    from facecore.track.pose import matrix_to_euler
    from facecore.track.posit import solve_pnp

    dm = DeformableModel.from_head_model(hm.load(resolution="tracking"))
    X = dm.mean[dm.lm_tri[17:]]
    X = np.einsum("nc,ncd->nd", dm.lm_bary[17:], dm.mean[dm.lm_tri[17:]])
    cam = Camera.for_image(SIZE[0], SIZE[1], focal_px=clip.focal_px)
    sp, det = ShapePredictor.load(), FaceDetector()
    out = np.full((len(clip.images), 3), np.nan)
    for i, im in enumerate(clip.images):
        if landmarks is not None:
            lm = np.asarray(landmarks[i], float)
        else:
            g = im.mean(2).astype(np.uint8)
            d = det.detect_one(g)
            if d is None:
                continue
            lm = np.asarray(sp.predict(g, d.box, mode="subpixel"), float)
        R, _, _, _ = solve_pnp(X, lm[17:], cam)
        out[i] = matrix_to_euler(R)
    return out


def rotation_errors(est_deg, true_deg) -> np.ndarray:
    """(F,) geodesic angle (degrees) between estimated and true head rotations; NaN where not estimated."""
    from facecore.track.pose import euler_to_matrix

    out = np.full(len(true_deg), np.nan)
    for i, (e, t) in enumerate(zip(est_deg, true_deg)):
        if np.isfinite(e).all():
            Ra, Rb = euler_to_matrix(e), euler_to_matrix(t)
            out[i] = np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))
    return out


def expression_correlations(exp, names, arkit: dict) -> dict:
    """Pearson correlation of each animated ARKit weight with the tracked coefficient of the same name."""
    out = {}
    for k, v in arkit.items():
        if k in names and np.std(v) > 0:
            e = exp[:, names.index(k)]
            ok = np.isfinite(e)
            out[k] = float(np.corrcoef(e[ok], v[ok])[0, 1]) if np.std(e[ok]) > 0 else 0.0
    return out


GROUPS = {"brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48), "mouth": range(48, 68)}


def landmark_check(clip: Clip) -> dict:
    """Per-frame Haar detection (``FaceDetector().detect_one``) and the 68-point predictor (sub-pixel) against the
    projected truth ``clip.lm2d``: ``detected`` (F,) bool, ``pred`` (F, 68, 2) (NaN where not detected),
    ``err`` (F, 68) distance in % of the true outer-eye-corner distance (36-45)."""
    from facecore.landmarks import FaceDetector, ShapePredictor

    if clip.lm2d is None:
        raise ValueError("the clip has no projected landmark truth (rendered before truth was recorded)")
    sp, det = ShapePredictor.load(), FaceDetector()
    F = len(clip.images)
    pred = np.full((F, 68, 2), np.nan)
    for i, im in enumerate(clip.images):
        g = im.mean(2).astype(np.uint8)
        d = det.detect_one(g)
        if d is not None:
            pred[i] = np.asarray(sp.predict(g, d.box, mode="subpixel"), float)
    iod = np.linalg.norm(clip.lm2d[:, 36] - clip.lm2d[:, 45], axis=1)
    err = np.linalg.norm(pred - clip.lm2d, axis=2) / iod[:, None] * 100
    return {"detected": np.isfinite(pred[:, 0, 0]), "pred": pred, "err": err}


def evaluate(clip: Clip) -> dict:
    """Detection rate, inner-landmark error (17-67, % IOD: mean, median, per group; also px) and the per-frame
    landmarks + PnP baseline's rotation errors (RMSE per axis over detected frames, median geodesic)."""
    lc = landmark_check(clip)
    det = lc["detected"]
    e = lc["err"][det]
    px = np.linalg.norm(lc["pred"] - clip.lm2d, axis=2)[det]
    base = pnp_baseline(clip)
    ok = np.isfinite(base).all(1)
    d = base[ok] - clip.rot_deg[ok]
    out = {"frames": len(clip.images), "detection_rate": float(det.mean()),
           "inner_err_mean_pct": float(e[:, 17:].mean()), "inner_err_median_pct": float(np.median(e[:, 17:])),
           "inner_err_mean_px": float(px[:, 17:].mean()),
           "groups_pct": {g: float(e[:, list(r)].mean()) for g, r in GROUPS.items()},
           "jaw_err_mean_pct": float(e[:, :17].mean()),
           "pnp_rmse_deg": dict(zip(("pitch", "yaw", "roll"), np.sqrt((d ** 2).mean(0)).round(3).tolist())),
           "pnp_bias_deg": dict(zip(("pitch", "yaw", "roll"), d.mean(0).round(3).tolist())),
           "pnp_median_rotation_err_deg": float(np.nanmedian(rotation_errors(base, clip.rot_deg)))}
    dt = pnp_baseline(clip, landmarks=clip.lm2d) - clip.rot_deg  # same PnP on the true landmarks
    out["pnp_on_truth_rmse_deg"] = dict(zip(("pitch", "yaw", "roll"), np.sqrt((dt ** 2).mean(0)).round(3).tolist()))
    out["pnp_on_truth_bias_deg"] = dict(zip(("pitch", "yaw", "roll"), dt.mean(0).round(3).tolist()))
    if clip.info:
        out["seconds_per_frame"] = clip.info.get("seconds_per_frame")
    # detection by |yaw| bin
    yaw = np.abs(clip.rot_deg[:, 1])
    out["detection_by_abs_yaw"] = {f"{a}-{b}": float(det[(yaw >= a) & (yaw < b)].mean())
                                   for a, b in ((0, 15), (15, 30), (30, 45)) if ((yaw >= a) & (yaw < b)).any()}
    return out


def contact_sheet(clip: Clip, frames, out: Path, labels=None, scale: int = 2, check: dict | None = None) -> Path:
    """Save ``frames`` of ``clip`` side by side (``scale`` x), truth landmarks green, predicted red when
    ``check`` (:func:`landmark_check`) is given."""
    import cv2

    tiles = []
    for j, i in enumerate(frames):
        im = cv2.resize(clip.images[i], None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        if check is not None:
            for p in clip.lm2d[i, 17:]:
                cv2.circle(im, tuple(int(round(v * scale + (scale - 1) / 2)) for v in p), 2, (0, 200, 0), -1)
            if check["detected"][i]:
                for p in check["pred"][i, 17:]:
                    cv2.circle(im, tuple(int(round(v * scale + (scale - 1) / 2)) for v in p), 2, (0, 0, 255), -1)
        txt = labels[j] if labels else f"#{i} yaw {clip.rot_deg[i, 1]:+.0f}"
        cv2.putText(im, txt, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    cols = min(len(tiles), 3)
    rows = [np.hstack(tiles[r:r + cols] + [np.zeros_like(tiles[0])] * (cols - len(tiles[r:r + cols])))
            for r in range(0, len(tiles), cols)]
    cv2.imwrite(str(out), np.vstack(rows))
    return Path(out)


def main(argv=None) -> int:
    """``python -m groundtruth.rendered_clips SEED [N] [--renderer cycles|workbench] [--identity heldout|basis]
    [--report] [--sheet PNG]``: render (cache) the ``motion(N, SEED)`` clip; ``--report`` prints detection,
    landmark and PnP figures against the truth (JSON)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m groundtruth.rendered_clips", description=main.__doc__)
    ap.add_argument("seed", type=int)
    ap.add_argument("n", type=int, nargs="?", default=96)
    ap.add_argument("--renderer", choices=RENDERERS, default="cycles")
    ap.add_argument("--identity", choices=IDENTITIES, default="heldout")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--sheet", type=Path, default=None, help="contact sheet of a few frames (PNG)")
    args = ap.parse_args(argv)
    rot, arkit = motion(args.n, args.seed)
    try:
        clip = render_clip(args.seed, rot, arkit, renderer=args.renderer, identity=args.identity)
    except RuntimeError as exc:
        print(f"error: {exc}", file=__import__("sys").stderr)
        return 2
    spf = (clip.info or {}).get("seconds_per_frame")
    print(f"seed {args.seed}: {len(clip.images)} frames, {args.renderer}, {args.identity} identity, focal "
          f"{clip.focal_px:.2f} px" + (f", {spf:.2f} s/frame when rendered" if spf else "")
          + f" ({(clip.info or {}).get('key', '')})")
    if args.report:
        print(json.dumps(evaluate(clip), indent=1))
    if args.sheet:
        contact_sheet(clip, sheet_frames(clip), args.sheet, check=landmark_check(clip))
    return 0


def sheet_frames(clip: Clip) -> list:
    """Frontal-most, most-left and most-right yaw, widest jaw opening, deepest blink, strongest smile."""
    r = clip.rot_deg
    fr = [int(np.argmin(np.abs(r).sum(1))), int(np.argmin(r[:, 1])), int(np.argmax(r[:, 1]))]
    for k in ("jawOpen", "eyeBlinkLeft", "mouthSmileLeft"):
        if k in clip.arkit:
            fr.append(int(np.argmax(clip.arkit[k])))
    return fr


if __name__ == "__main__":
    raise SystemExit(main())

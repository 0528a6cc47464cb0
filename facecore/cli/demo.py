"""``facecore demo --out DIR``: the whole pipeline on the embedded default clip.

video (``facecore/data/demo/performer.mp4``, rendered by the project from the CC0 head, with ground
truth) -> ``facecore track`` -> FAPs (``facecore.fap.estimate``) -> the demo avatar animated
(``facecore avatar`` + retarget) -> ``DIR/demo.blend`` and side-by-side pictures ``DIR/side_by_side*.png``
(video frame with the tracked landmarks | the avatar rendered headless with Workbench) for a few frames,
plus ``DIR/demo.json``: what was produced, what is missing, and (for the default clip) the tracking
error against the clip's ground truth. Works offline: every input is in the repository.

Each stage that is not available in this build is reported as missing and the longest path that
exists is run; a stage replaced by a stand-in says so (``--use-truth`` uses the clip's ground-truth
motion instead of tracking, to exercise the Blender side alone).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

HELP = "run the whole pipeline on the embedded default clip (-> .blend + side-by-side pictures)"
DEFAULT_CLIP = Path(__file__).resolve().parent.parent / "data" / "demo" / "performer.mp4"


def add_arguments(p):
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--video", help="another video instead of the embedded default clip")
    p.add_argument("--pictures", type=int, default=4, help="number of side-by-side frames (default 4)")
    p.add_argument("--mapping", default="auto", help="auto (fap when FAPs exist, else arkit), fap, arkit or FILE.json")
    p.add_argument("--use-truth", action="store_true",
                   help="skip tracking: use the default clip's ground-truth motion (clearly labelled)")
    p.add_argument("--retrack", action="store_true", help="ignore a cached DIR/track.npz")
    p.add_argument("--frames", type=int, metavar="N", help="only the first N frames of the video")


def _truth_track(video: Path, truth: dict, frames=None):
    """A Track holding the clip's ground truth (head rotation, ARKit weights; no landmarks)."""
    import numpy as np

    from facecore import model as hm
    from facecore.retarget import rotation as rot
    from facecore.track.trackfile import Track

    m = hm.load()
    rd = np.asarray(truth["rotation_deg"], dtype=np.float64)[:frames]
    n = len(rd)
    q = rot.matrix_to_quat(rot.R0_FRONTAL @ rot.euler_to_head_rotation(*np.radians(rd).T))
    names = list(m.exp_names)
    expr = np.zeros((n, len(names)), np.float32)
    for k, v in truth["arkit"].items():
        expr[:, names.index(k)] = np.asarray(v)[:n]
    w, h = truth["size"]
    return Track(video=str(video), fps=float(truth["fps"]), width=int(w), height=int(h),
                 focal_px=float(truth["focal_px"]), frame=np.arange(n), time=np.arange(n) / truth["fps"],
                 status=np.zeros(n, np.int8), confidence=np.ones(n, np.float32), quaternion=q, rotation_deg=rd,
                 translation=np.tile([0.0, 0.0, 1000.0 * truth["camera_distance_m"]], (n, 1)), expression=expr,
                 identity=np.zeros(m.n_id, np.float32), landmarks=np.full((n, 68, 2), np.nan, np.float32),
                 expression_names=names, meta={"ground_truth": True})


def _track_args(focal, frames) -> list[str]:
    """The ``facecore track`` options the demo tracks with."""
    return (["--focal", f"{focal:.3f}"] if focal else []) + (["--end", str(int(frames))] if frames else [])


def _track(video: Path, out: Path, focal, ledger, frames=None) -> bool:
    try:
        import facecore.cli.track  # noqa: F401
    except ImportError:
        ledger["missing"].append("tracking: 'facecore track' is not in this build")
        return False
    cmd = [sys.executable, "-m", "facecore", "track", str(video), "-o", str(out), *_track_args(focal, frames)]
    print(f"demo: tracking {video.name} (facecore track) ...", flush=True)
    t0 = time.perf_counter()
    from facecore.cli.retarget import run_tracker

    rc, msg = run_tracker(cmd)
    if rc != 0:
        ledger["missing"].append(f"tracking failed: {msg}")
        return False
    ledger["produced"].append(f"track: {out} ({time.perf_counter() - t0:.1f} s)")
    return True


def _accuracy(track, truth) -> dict:
    import numpy as np

    rd = np.asarray(truth["rotation_deg"], dtype=np.float64)
    n = min(len(rd), track.n_frames)
    ok = track.usable()[:n]
    err = np.abs(np.asarray(track.rotation_deg[:n]) - rd[:n])[ok]
    out = {"frames_tracked": int(ok.sum()), "frames": int(n)}
    if ok.any():
        out["head_rotation_mae_deg"] = {k: round(float(v), 3) for k, v in zip(("pitch", "yaw", "roll"), err.mean(0))}
        out["head_rotation_max_deg"] = round(float(err.max()), 3)
        names = list(track.expression_names)
        for k in ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight"):
            if k in names and k in truth["arkit"]:
                a = np.asarray(track.expression[:n, names.index(k)], dtype=np.float64)[ok]
                b = np.asarray(truth["arkit"][k], dtype=np.float64)[:n][ok]
                if a.std() > 1e-9 and b.std() > 1e-9:
                    out[f"{k}_correlation"] = round(float(np.corrcoef(a, b)[0, 1]), 3)
    return out


def run(args) -> int:
    from facecore.cli import UserError

    from facecore import paths

    out_dir = Path(args.out)
    video = Path(args.video) if args.video else DEFAULT_CLIP
    if not video.is_file():
        raise UserError(f"{video}: no such video")
    if args.frames is not None and args.frames < 1:
        raise UserError(f"--frames {args.frames}: must be >= 1")
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir}: --out must be a folder, and this is a file")
    try:
        paths.check_outputs({f"--out {name}": out_dir / name for name in
                             ("track.npz", "clip.fap", "avatar.blend", "demo.blend", "demo.json", "side_by_side.png")},
                            {"--video": video})
    except paths.OutputError as exc:
        raise UserError(str(exc)) from None
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = None
    truth_path = video.with_suffix(".json")
    if video == DEFAULT_CLIP and truth_path.is_file():
        truth = json.loads(truth_path.read_text())
    if args.use_truth and truth is None:
        raise UserError("--use-truth needs the default clip (it has ground truth)")
    ledger = {"video": str(video), "produced": [], "missing": [], "stand_ins": [], "notes": []}
    t_all = time.perf_counter()

    from facecore.track.trackfile import Track, TrackFileError

    track_path = out_dir / "track.npz"
    have = False
    if args.use_truth:
        _truth_track(video, truth, args.frames).save(track_path)
        ledger["stand_ins"].append("tracking replaced by the clip's ground-truth motion (--use-truth)")
        have = True
    elif track_path.is_file() and not args.retrack:
        from facecore.cli.track import settings_for
        from facecore.paths import sha256_file

        try:
            cached = Track.load(track_path)
            settings = settings_for(_track_args(truth["focal_px"] if truth else None, args.frames))
            if not cached.meta.get("ground_truth") and cached.made_from(sha256_file(video), settings):
                have = True
                ledger["produced"].append(f"track: {track_path} (cached)")
        except TrackFileError:
            pass
    if not have:
        have = _track(video, track_path, truth["focal_px"] if truth else None, ledger, args.frames)
        if not have and truth is not None:
            _truth_track(video, truth, args.frames).save(track_path)
            ledger["stand_ins"].append("tracking unavailable: the clip's ground-truth motion stands in for the track")
            have = True
    if not have:
        raise UserError("; ".join(ledger["missing"]))
    track = Track.load(track_path)
    if truth is not None and not track.meta.get("ground_truth"):
        ledger["accuracy_vs_ground_truth"] = _accuracy(track, truth)

    # FAPs
    from facecore.fap import fapfile
    from facecore.retarget import inputs

    info = inputs.load(track_path)
    ledger["notes"].extend(info.notes)
    has_faps = bool(info.clip.mask[:, [k for k in range(68) if k not in (47, 48, 49)]].any())
    if has_faps:
        fap_path = fapfile.write_fap(info.clip, out_dir / "clip.fap")
        ledger["produced"].append(f"FAPs: {fap_path} ({info.clip.n_frames} frames)")
    else:
        ledger["missing"].append("FAPs: the estimator gave none (see the notes)")

    # avatar + retarget
    from facecore_blender import headless  # the Blender gateway (imports bpy; facecore itself never does)

    av = headless.run_avatar(out_dir / "avatar.blend")
    ledger["produced"].append(f"avatar: {av['out']} ({av['shape_keys']} shape keys; {av['source']})")
    if "no FAP-named keys" in av["source"]:
        ledger["missing"].append("FAP-named shape keys (no FDT)")
    mapping = args.mapping
    if mapping == "auto":
        mapping = "fap" if has_faps and "no FAP-named keys" not in av["source"] else "arkit"
    rep = headless.run_retarget(track_path, out_dir / "avatar.blend", out_dir / "demo.blend", mapping=mapping)
    a = rep["apply"]
    ledger["produced"].append(f"animated avatar: {rep['outputs']['blend']} (mapping {mapping}, action "
                              f"'{a['action']}', {a['n_frames']} frames, {len(a['keys'])} shape-key channels, "
                              f"head: {a['head']})")
    ledger["retarget_warnings"] = rep["warnings"]

    pics = headless.run_side_by_side(video, track, out_dir, args.pictures, ledger)
    if pics:
        ledger["produced"].append(f"side-by-side: {pics[0]} (+{len(pics) - 1} single frames)")
    ledger["seconds"] = round(time.perf_counter() - t_all, 1)
    paths.atomic_write(out_dir / "demo.json", json.dumps(ledger, indent=2) + "\n")

    print("\nfacecore demo: produced")
    for p in ledger["produced"]:
        print(f"  + {p}")
    for s in ledger["stand_ins"]:
        print(f"  ~ STAND-IN: {s}")
    for m in ledger["missing"]:
        print(f"  - MISSING: {m}")
    for n in ledger["notes"]:
        print(f"  note: {n}")
    if "accuracy_vs_ground_truth" in ledger:
        print(f"  tracking vs ground truth: {json.dumps(ledger['accuracy_vs_ground_truth'])}")
    print(f"  summary: {out_dir / 'demo.json'} ({ledger['seconds']} s)")
    return 0

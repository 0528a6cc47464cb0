"""``facecore retarget (VIDEO | TRACK.npz | CLIP.fap) --avatar AVATAR.blend --out OUT.blend``.

Tracks a video (``facecore track``; the track is cached as ``OUT.track.npz`` and reused), converts it to
FAPs, evaluates the channel mapping (``--mapping fap|arkit|FILE.json``) and writes a NEW Action onto the
avatar (head rotation on the head bone in its local space, or at object level for a rig-less avatar;
shape-key values), keeps any existing animation, saves OUT.blend and optionally exports glTF/FBX.
Missing keys/bones of the avatar are reported, not fatal; a named head bone that does not exist and an
apply that writes nothing exit 2 (no OUT.blend is written, so ``facecore batch`` counts the clip failed).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HELP = "apply a video, track or FAP clip to an avatar .blend (head rotation + shape keys)"


def add_arguments(p):
    p.add_argument("input", metavar="INPUT", help="a video, a TRACK.npz or a .fap/.csv/.json FAP clip")
    p.add_argument("--avatar", required=True, metavar="AVATAR.blend", help="the avatar .blend (not modified)")
    p.add_argument("--out", required=True, metavar="OUT.blend", help="output .blend")
    p.add_argument("--mapping", default="fap", help="fap (default), arkit or a JSON mapping file")
    p.add_argument("--export", metavar="OUT.glb|OUT.fbx", help="also export glTF (.glb/.gltf) or FBX")
    p.add_argument("--track-end", type=int, metavar="N", help="video input: track only the frames before N")
    p.add_argument("--focal", type=float, metavar="PX", help="video input: camera focal length in pixels")
    add_apply_options(p)
    p.add_argument("--save-mapping", metavar="MAP.json",
                   help="write the mapping actually used as an editable JSON mapping file")
    p.add_argument("--report", metavar="REPORT.json", help="write the report as JSON here")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def add_apply_options(p):
    p.add_argument("--head", choices=("bone", "object", "none"), help="head rotation target (default: mapping's)")
    p.add_argument("--bone", help="head bone name (default: the mapping's, then common head bone names); a named "
                                  "bone that does not exist is refused; a bone driven by constraints/drivers "
                                  "(Rigify DEF-*) gets the rotation on its control bone (Rigify 'head') or is "
                                  "refused")
    p.add_argument("--smoothing", type=float, default=0.0, help="temporal smoothing 0..1 (default 0)")
    p.add_argument("--gain", type=float, default=1.0, help="gain on every shape-key channel (default 1)")
    p.add_argument("--neutral", type=int, nargs=2, metavar=("FIRST", "LAST"),
                   help="clip frames of a neutral expression (subtracted)")
    p.add_argument("--frames", type=int, nargs=2, metavar=("FIRST", "LAST"), help="clip frames to apply")
    p.add_argument("--start", type=int, default=1,
                   help="scene frame of the first applied frame (default 1); keys land on whole frames: the "
                        "output's scene fps is set to the clip's and its frame range to the applied frames")
    p.add_argument("--head-frame", choices=("neutral", "camera"), default="neutral",
                   help="head rotation of a video/TRACK.npz input: relative to the performer's neutral pose (default; "
                        "the avatar rests where the performer rests, as MPEG-4 FAPs 48-50 are) or to the camera")
    p.add_argument("--translation", type=float, default=0.0, metavar="SCALE",
                   help="also move the head by the tracked translation times SCALE (default 0 = rotation only)")


def options_from_args(args):
    from facecore.cli import UserError
    from facecore.retarget.mapping import Options

    if not 0.0 <= args.smoothing <= 1.0:
        raise UserError(f"--smoothing must be in 0..1, got {args.smoothing}")
    if args.gain < 0:
        raise UserError(f"--gain must be >= 0, got {args.gain}")
    if args.translation < 0:
        raise UserError(f"--translation must be >= 0, got {args.translation}")
    return Options(gain=args.gain, smoothing=args.smoothing, translation=args.translation,
                   neutral=tuple(args.neutral) if args.neutral else None,
                   frame_range=tuple(args.frames) if args.frames else None, head_frame=args.head_frame)


def run_tracker(cmd: list[str]) -> tuple[int, str]:
    """Run a ``facecore track`` command, streaming its progress bar to stderr. Returns
    ``(exit code, last message line)`` (the ``facecore track: error:`` prefix removed)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, bufsize=1)
    tail = ""
    for chunk in iter(lambda: proc.stderr.read(256), ""):
        sys.stderr.write(chunk)
        sys.stderr.flush()
        tail = (tail + chunk)[-4000:]
    rc = proc.wait()
    lines = [ln.strip() for ln in tail.replace("\r", "\n").splitlines() if ln.strip()]
    msg = lines[-1] if lines else "(no message)"
    return rc, msg.split("facecore track: error: ", 1)[-1]


def video_tracker(cache_path: Path, extra: list[str] | None = None):
    """``track_video(path) -> Track`` running ``facecore track`` in a subprocess, cached at ``cache_path``.
    The cache is reused only when its header says it was made from a video with the same bytes (sha256), with
    the same tracker settings (``extra`` tracker arguments) and by this facecore version and head model
    (``Track.made_from``); otherwise the video is tracked again and the cache replaced."""
    from facecore.cli import UserError

    def track_video(video):
        from facecore import paths
        from facecore.cli import track as track_cli
        from facecore.track.trackfile import Track, TrackFileError

        digest = paths.sha256_file(video)
        settings = track_cli.settings_for(list(extra or []))
        if cache_path.is_file():
            try:
                cached = Track.load(cache_path)
                if cached.made_from(digest, settings):
                    return cached
            except TrackFileError:
                pass
        cmd = [sys.executable, "-m", "facecore", "track", str(video), "-o", str(cache_path), *(extra or [])]
        rc, msg = run_tracker(cmd)
        if rc != 0:
            raise UserError(f"{video}: tracking failed: {msg}")
        try:
            return Track.load(cache_path)
        except TrackFileError as exc:
            raise UserError(str(exc)) from None

    return track_video


def run(args) -> int:
    from facecore.cli import UserError
    from facecore.retarget.inputs import InputError, kind_of
    from facecore.retarget.mapping import MappingError

    opts = options_from_args(args)
    out = Path(args.out)
    if out.suffix.lower() != ".blend":
        raise UserError(f"{out}: --out must be a .blend file")
    if args.export and Path(args.export).suffix.lower() not in (".glb", ".gltf", ".fbx"):
        raise UserError(f"{args.export}: --export must end in .glb, .gltf or .fbx")
    try:
        kind = kind_of(args.input)
    except InputError as exc:
        raise UserError(str(exc)) from None
    if args.track_end is not None and args.track_end < 1:
        raise UserError(f"--track-end {args.track_end}: must be a frame number >= 1")
    if args.focal is not None and not (0 < args.focal <= 1e6):
        raise UserError(f"--focal {args.focal}: must be a positive number of pixels")
    extra = (["--end", str(args.track_end)] if args.track_end else []) + \
        (["--focal", repr(float(args.focal))] if args.focal else [])
    cache = out.with_suffix(".track.npz") if kind == "video" else None
    from facecore import paths

    mapping_file = args.mapping if args.mapping not in ("fap", "arkit") else None
    try:
        paths.check_outputs({"--out": out, "--export": args.export, "--report": args.report,
                             "--save-mapping": args.save_mapping, "the track cache": cache},
                            {"the input": args.input, "--avatar": args.avatar, "--mapping": mapping_file})
    except paths.OutputError as exc:
        raise UserError(str(exc)) from None
    tracker = video_tracker(cache, extra) if kind == "video" else None

    from facecore_blender import headless  # the Blender gateway (imports bpy)

    try:
        rep = headless.run_retarget(args.input, args.avatar, out, mapping=args.mapping, export_path=args.export,
                                    options=opts, head_mode=args.head, bone=args.bone, track_video=tracker,
                                    scene_start=args.start, save_mapping=args.save_mapping)
    except (InputError, MappingError, headless.AvatarError) as exc:
        raise UserError(str(exc)) from None
    if args.report:
        paths.atomic_write(args.report, json.dumps(rep, indent=2) + "\n")
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        a = rep["apply"]
        print(f"wrote {rep['outputs']['blend']}: action '{a['action']}', {a['n_frames']} frames, "
              f"{len(a['keys'])} shape key channels, head: {a['head']}")
        for w in rep["warnings"] + rep["notes"]:
            print(f"  note: {w}")
        if "export" in rep["outputs"]:
            print(f"exported {rep['outputs']['export']}")
    return 0

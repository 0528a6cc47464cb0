"""``facecore track``: track the face of a video in 3D and write TRACK.npz (+ JSON, overlay video)."""

from __future__ import annotations

import sys
import time

HELP = "track the face in a video in 3D (head pose + expression) and write TRACK.npz"
DESCRIPTION = (
    "Deformable 3D face tracking: per frame the head rotation/translation and the expression coefficients of "
    "the head model, from semantic landmarks, silhouette and interest-point correspondences. Writes TRACK.npz "
    "(read by 'facecore fap'); --json writes the per-frame JSON, --overlay an MP4 with the projected mesh and "
    "the three feature types drawn."
)


def add_arguments(parser) -> None:
    parser.add_argument("video", help="input video file (or a sample name such as cap12)")
    parser.add_argument("-o", "--output", required=True, metavar="TRACK.npz", help="track file to write")
    parser.add_argument("--json", metavar="TRACK.json", help="also write the per-frame JSON")
    parser.add_argument("--overlay", metavar="OUT.mp4", help="write an overlay video")
    parser.add_argument("--start", type=int, default=0, metavar="N", help="first frame (default 0)")
    parser.add_argument("--end", type=int, default=None, metavar="M", help="stop before frame M (default: end)")
    parser.add_argument("--focal", type=float, default=None, metavar="PX", help="focal length in pixels")
    parser.add_argument("--fov", type=float, default=None, metavar="DEG",
                        help="horizontal field of view used when --focal is not given (default 60)")
    parser.add_argument("--fps", type=float, default=None, metavar="FPS",
                        help="frame rate of the video (default: the container's; needed when it declares none)")
    parser.add_argument("--no-silhouette", action="store_true", help="do not use silhouette features")
    parser.add_argument("--no-interest", action="store_true", help="do not use interest points")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr  # the current one (not the one at import)
        self.t0 = time.perf_counter()
        self.last = 0.0

    def __call__(self, done, total):
        now = time.perf_counter()
        if now - self.last < 0.2 and done != total:
            return
        self.last = now
        fps = done / max(now - self.t0, 1e-9)
        if total:
            w = 30
            k = int(w * done / total)
            bar = "#" * k + "-" * (w - k)
            msg = f"\rtrack [{bar}] {done}/{total} frames {fps:5.1f} fps"
        else:
            msg = f"\rtrack {done} frames {fps:5.1f} fps"
        self.stream.write(msg)
        self.stream.flush()

    def close(self):
        self.stream.write("\n")
        self.stream.flush()


def config_from_args(args):
    """The ``TrackerConfig`` of parsed ``facecore track`` arguments; ``UserError`` for bad values."""
    import math

    from facecore.cli import UserError
    from facecore.track.tracker import TrackerConfig

    if args.start < 0 or (args.end is not None and args.end <= args.start):
        raise UserError(f"--start {args.start} --end {args.end}: empty frame range")
    if args.focal is not None and not (math.isfinite(args.focal) and 0 < args.focal <= 1e6):
        raise UserError(f"--focal {args.focal}: must be a positive number of pixels")
    if args.fov is not None and not (math.isfinite(args.fov) and 1.0 <= args.fov <= 170.0):
        raise UserError(f"--fov {args.fov}: must be a horizontal field of view of 1..170 degrees")
    if args.fps is not None:
        from facecore.video import FPS_MAX, FPS_MIN, plausible_fps

        if not plausible_fps(args.fps):
            raise UserError(f"--fps {args.fps}: must be within {FPS_MIN:g}..{FPS_MAX:g} frames per second")
    return TrackerConfig(focal_px=args.focal, fov_deg=args.fov, use_silhouette=not args.no_silhouette,
                         use_interest=not args.no_interest)


def settings_for(argv: list[str]) -> dict:
    """The ``meta["settings"]`` a ``facecore track VIDEO -o X.npz *argv`` run writes (for cache checks)."""
    import argparse

    from facecore.track.driver import tracker_settings

    p = argparse.ArgumentParser(prog="facecore track")
    add_arguments(p)
    args = p.parse_args(["video", "-o", "x.npz", *argv])
    return tracker_settings(config_from_args(args), args.start, args.end, args.fps)


def run(args) -> int:
    import json
    from pathlib import Path

    from facecore import paths
    from facecore.cli import UserError
    from facecore.track.trackfile import LOW_CONFIDENCE
    from facecore.track.driver import track_to_file
    from facecore.track.trackfile import Track

    path = Path(args.video)
    if not path.exists():
        from facecore import samples

        if args.video in getattr(samples, "SAMPLES", {}):
            path = samples.fetch(args.video)
        else:
            raise UserError(f"{args.video}: no such video file")
    if path.is_dir():
        raise UserError(f"{path}: is a folder, not a video file")
    out = Path(args.output)
    if out.suffix.lower() != ".npz":
        raise UserError(f"{args.output}: -o must name a .npz track file")
    if args.overlay is not None and Path(args.overlay).suffix.lower() not in (".mp4", ".avi", ".mkv", ".mov"):
        raise UserError(f"{args.overlay}: --overlay must name a video file (.mp4, .avi, .mkv or .mov)")
    try:
        paths.check_outputs({"-o": args.output, "--json": args.json, "--overlay": args.overlay},
                            {"the video": path})
    except paths.OutputError as exc:
        raise UserError(str(exc)) from None
    cfg = config_from_args(args)
    prog = None if args.quiet else _Progress()
    try:  # streamed to -o (memory does not grow with the clip)
        tr = track_to_file(path, args.output, start=args.start, end=args.end, config=cfg, overlay=args.overlay,
                           progress=prog, fps=args.fps, warn=lambda msg: print(
                               f"{chr(10) if prog else ''}{path}: warning: {msg}", file=sys.stderr, flush=True))
    except (ValueError, OSError, RuntimeError) as exc:  # VideoError is a RuntimeError naming the file
        raise UserError(str(exc) if str(path) in str(exc) or str(args.output) in str(exc)
                        else f"{path}: {exc}") from exc
    finally:
        if prog:
            prog.close()
    out = tr.path
    try:
        if args.json:
            paths.atomic_write(args.json, json.dumps(Track.load(out).to_json_dict()) + "\n")
    except (OSError, ValueError) as exc:
        raise UserError(str(exc) if str(args.json) in str(exc) else f"{args.json}: {exc}") from exc
    print(f"{out}: {tr.n_frames} frames, {100 * tr.usable_fraction:.1f} % tracked with confidence >= {LOW_CONFIDENCE}, "
          f"focal {tr.focal_px:.1f} px ({tr.meta['camera']['focal_source']})", file=sys.stderr)
    return 0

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
    parser.add_argument("--no-silhouette", action="store_true", help="do not use silhouette features")
    parser.add_argument("--no-interest", action="store_true", help="do not use interest points")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    def __init__(self, stream=sys.stderr):
        self.stream = stream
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


def run(args) -> int:
    import json
    from pathlib import Path

    from facecore.cli import UserError
    from facecore.track.clip import track_video
    from facecore.track.tracker import TrackerConfig

    path = Path(args.video)
    if not path.exists():
        from facecore import samples

        if args.video in getattr(samples, "SAMPLES", {}):
            path = samples.fetch(args.video)
        else:
            raise UserError(f"{args.video}: no such video file")
    if args.start < 0 or (args.end is not None and args.end <= args.start):
        raise UserError(f"--start {args.start} --end {args.end}: empty frame range")
    if args.focal is not None and args.focal <= 0:
        raise UserError(f"--focal {args.focal}: must be a positive number of pixels")
    cfg = TrackerConfig(focal_px=args.focal, fov_deg=args.fov, use_silhouette=not args.no_silhouette,
                        use_interest=not args.no_interest)
    prog = None if args.quiet else _Progress()
    try:
        tr = track_video(path, start=args.start, end=args.end, config=cfg, overlay=args.overlay, progress=prog)
    except (ValueError, OSError, RuntimeError) as exc:  # VideoError is a RuntimeError naming the file
        raise UserError(str(exc)) from exc
    finally:
        if prog:
            prog.close()
    out = tr.save(args.output)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(tr.to_json_dict()) + "\n")
    usable = tr.usable().mean() if tr.n_frames else 0.0
    print(f"{out}: {tr.n_frames} frames, {100 * usable:.1f} % tracked with confidence >= 0.35, "
          f"focal {tr.focal_px:.1f} px ({tr.meta['camera']['focal_source']})", file=sys.stderr)
    return 0

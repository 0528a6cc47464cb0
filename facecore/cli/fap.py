"""``facecore fap``: MPEG-4 FAPs from a TRACK.npz (.fap, CSV, JSON, ARKit weights, a plot)."""

from __future__ import annotations

import sys
from pathlib import Path

HELP = "convert a TRACK.npz to MPEG-4 facial animation parameters (.fap, CSV, JSON, ARKit, plot)"
DESCRIPTION = (
    "Neutral calibration (FAPUs on the performer's neutral face), per-frame FAPs by bounded least squares "
    "on the face deformation table, head rotation FAPs 48-50 relative to the neutral pose, One-Euro "
    "smoothing with low-confidence frames interpolated. Writes an MPEG-4 .fap text file (players: Xface, "
    "Greta), optionally CSV/JSON with named channels and FAPUs, ARKit-52 weights and a PNG plot."
)


def add_arguments(parser) -> None:
    from facecore.track.trackfile import LOW_CONFIDENCE

    parser.add_argument("track", metavar="TRACK.npz",
                        help="track file written by 'facecore track'; or an existing clip (.fap/.csv/.json) to "
                             "re-filter, convert, map to ARKit or plot")
    parser.add_argument("-o", "--output", required=True, metavar="CLIP.fap", help=".fap file to write")
    parser.add_argument("--csv", nargs="?", const=True, metavar="CLIP.csv",
                        help="also write CSV (default path: the output with .csv)")
    parser.add_argument("--json", nargs="?", const=True, metavar="CLIP.json",
                        help="also write JSON (default path: the output with .json)")
    parser.add_argument("--arkit", metavar="OUT.json", help="also write ARKit-52 weights (0..1) per frame")
    parser.add_argument("--arkit-names", default="apple", metavar="SCHEME",
                        help="spelling of the ARKit names in --arkit: apple (eyeBlinkLeft, default), arkit_raw "
                             "(eyeBlink_L), livelink (EyeBlinkLeft), snake (eye_blink_left), blender (eyeBlink.L)")
    parser.add_argument("--neutral", default="rest", metavar="rest|first|auto|START:END",
                        help="neutral frames: 'rest' (default) the frames closest to the performer's resting face "
                             "once the tracker has fixed the identity, 'first' the first well-tracked frames, "
                             "'auto' the most neutral stretch, or an input frame range (END exclusive)")
    parser.add_argument("--smooth", default=None, metavar="SPEC",
                        help="'on' (default for a track; a clip input is only filtered when this is given), "
                             "'off', or settings like 'min_cutoff=1.0,beta=8,d_cutoff=1' "
                             "(One-Euro: cutoff Hz, speed coefficient per range/s)")
    parser.add_argument("--gain", action="append", default=[], metavar="FAP=G",
                        help="per-channel gain, FAP by number, name or 'all' (repeatable), e.g. open_jaw=1.5")
    parser.add_argument("--offset", action="append", default=[], metavar="FAP=V",
                        help="per-channel offset in FAP units, subtracted before the gain (repeatable)")
    parser.add_argument("--dead-zone", action="append", default=[], metavar="FAP=V",
                        help="per-channel dead zone in FAP units: |value| below V becomes 0 (repeatable)")
    parser.add_argument("--min-confidence", type=float, default=LOW_CONFIDENCE, metavar="C",
                        help=f"frames below this tracker confidence are interpolated (default {LOW_CONFIDENCE})")
    parser.add_argument("--ridge", type=float, default=None, metavar="L",
                        help="relative ridge of the FAP least squares (default 1e-4)")
    parser.add_argument("--plot", metavar="CLIP.png", help="write a plot of the main FAP curves")
    parser.add_argument("--quiet", action="store_true", help="no summary on stdout")


def _side_path(output: Path, value, suffix: str) -> Path | None:
    if value is None:
        return None
    return output.with_suffix(suffix) if value is True else Path(value)


def _channel_args(settings, items, key, UserError):
    for item in items:
        if "=" not in item:
            raise UserError(f"--{key.replace('_', '-')} {item!r}: expected FAP=VALUE (e.g. open_jaw=1.5)")
        fap, val = item.split("=", 1)
        try:
            v = float(val)
        except ValueError:
            raise UserError(f"--{key.replace('_', '-')} {item!r}: {val!r} is not a number") from None
        try:
            settings.set_channel(fap.strip(), **{key: v})
        except KeyError as exc:
            raise UserError(f"--{key.replace('_', '-')} {item!r}: {exc.args[0]}") from None


def _fdt_ranges() -> dict | None:
    """FAP number -> (lo, hi) of the packaged FDT (spans for the filter), None when unavailable."""
    try:
        from facecore import fdt as fdtmod

        f = fdtmod.load()
    except Exception:  # noqa: BLE001 - the filter falls back to default spans
        return None
    return {int(k): (float(r[0]), float(r[1])) for k, r in zip(f.fap_ids, f.ranges)}


def run(args) -> int:
    import json

    import numpy as np

    from facecore.cli import UserError
    from facecore.fap import estimate, fapfile
    from facecore.fap import filter as ffilter
    from facecore.fap.neutral import NeutralError, parse_range
    from facecore.track.trackfile import Track, TrackFileError

    out = Path(args.output)
    if out.suffix.lower() != ".fap":
        raise UserError(f"{out}: the output must be a .fap file (use --csv/--json for the other formats)")
    clip_input = Path(args.track).suffix.lower() in (".fap", ".csv", ".json")
    from facecore import paths

    try:
        paths.check_outputs({"-o": out, "--csv": _side_path(out, args.csv, ".csv"),
                             "--json": _side_path(out, args.json, ".json"), "--arkit": args.arkit,
                             "--plot": args.plot}, {"the input": args.track})
    except paths.OutputError as exc:
        raise UserError(str(exc)) from None
    try:
        smooth = ffilter.SmoothSettings.parse(args.smooth if args.smooth is not None
                                              else ("off" if clip_input else "on"))
    except ValueError as exc:
        raise UserError(f"--smooth: {exc}") from None
    _channel_args(smooth, args.gain, "gain", UserError)
    _channel_args(smooth, args.offset, "offset", UserError)
    _channel_args(smooth, args.dead_zone, "dead_zone", UserError)
    if args.neutral in ("rest", "first", "auto"):
        neutral = args.neutral
    else:
        try:
            neutral = parse_range(args.neutral)
        except ValueError as exc:
            raise UserError(f"--neutral: {exc}") from None
    if not 0.0 <= args.min_confidence <= 1.0:
        raise UserError("--min-confidence must be within 0..1")
    if args.arkit:
        from facecore.fap import arkit

        if args.arkit_names not in arkit.SCHEMES:
            raise UserError(f"--arkit-names: unknown scheme {args.arkit_names!r} "
                            f"(one of {', '.join(arkit.SCHEMES)})")
    if clip_input:
        if args.neutral != "rest" or args.ridge is not None:
            raise UserError("--neutral and --ridge apply to a TRACK.npz input, not to a clip")
        try:
            clip = fapfile.read(args.track)
        except fapfile.FapFileError as exc:
            raise UserError(str(exc)) from None
        rep = track = None
        clip = ffilter.smooth_clip(clip, ffilter.SmoothSettings(
            **{**smooth.__dict__, "min_confidence": args.min_confidence}), _fdt_ranges())
        if args.arkit:
            from facecore.fap import arkit

            arkit.with_arkit(clip)
    else:
        try:
            track = Track.load(args.track)
        except TrackFileError as exc:
            raise UserError(str(exc)) from None
        opts = estimate.EstimateOptions(neutral=neutral, min_confidence=args.min_confidence, smooth=smooth,
                                        arkit=bool(args.arkit))
        if args.ridge is not None:
            if not args.ridge >= 0:
                raise UserError("--ridge must be >= 0")
            opts.ridge = args.ridge
        try:
            clip, rep = estimate.estimate(track, options=opts, name=str(args.track))
        except (NeutralError, estimate.EstimateError) as exc:
            raise UserError(str(exc)) from None
        clip.name = Path(args.track).name.split(".")[0] or clip.name

    written = []
    try:
        written.append(fapfile.write_fap(clip, out, renumber=not np.array_equal(clip.frames,
                                                                                 np.arange(clip.n_frames))))
        p = _side_path(out, args.csv, ".csv")
        if p:
            written.append(fapfile.write_csv(clip, p))
        p = _side_path(out, args.json, ".json")
        if p:
            written.append(fapfile.write_json(clip, p))
        if args.arkit:
            from facecore.fap import arkit

            written.append(paths.atomic_write(args.arkit, json.dumps(arkit.to_json_dict(clip, args.arkit_names)) + "\n"))
        if args.plot:
            from facecore.fap import plot

            with paths.atomic_output(args.plot) as tmp:
                plot.save(clip, tmp, min_confidence=args.min_confidence)
            written.append(Path(args.plot))
    except (OSError, ValueError) as exc:  # FapFileError / OutputError name the file
        raise UserError(str(exc)) from None

    if not args.quiet and rep is None:
        print(f"{args.track}: clip of {clip.n_frames} frames at {clip.fps:g} fps; smoothing "
              f"{'on' if smooth.enabled else 'off'}")
        for p in written:
            print(f"wrote {p}")
    elif not args.quiet:
        n = rep.neutral
        f0 = ", ".join(f"{k} {v:.2f}" for k, v in clip.fapu0.items())
        print(f"{args.track}: {clip.n_frames} frames at {clip.fps:g} fps; {rep.solved_frames} solved, "
              f"{rep.untrusted_frames} interpolated (confidence < {args.min_confidence})")
        print(f"neutral: {n.describe(track.frame)}; FAPU0 (mm): {f0}")
        print(f"{len(rep.fap_numbers)} FAPs by least squares + head rotation 48-50; smoothing "
              f"{'on' if smooth.enabled else 'off'}")
        sat = sorted(((fr, n) for n, fr in rep.at_bound.items() if fr >= 0.02), reverse=True)
        if sat:
            from facecore.fap import table

            print("at a range end (the FDT range may be too narrow for this performer): " + ", ".join(
                f"{n} {table.info(n).name} {100 * fr:.0f} %" for fr, n in sat[:6]))
        for p in written:
            print(f"wrote {p}")
    sys.stdout.flush()
    return 0

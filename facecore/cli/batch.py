"""``facecore batch CLIP... --avatar AVATAR.blend --out DIR [--jobs N]``: retarget many clips headless.

Each input (video, TRACK.npz or .fap/.csv/.json clip) is retargeted in its own process
(``facecore retarget``; a crash or a bad file in one clip cannot take the others down), ``--jobs`` at a
time, with a progress bar on stderr. Outputs per clip: ``DIR/<name>.blend`` (+ ``DIR/<name>.<fmt>`` with
``--export``) and ``DIR/<name>.json`` (the clip's report, written last). A clip whose report says it
finished, whose outputs exist and whose input and settings are unchanged is skipped, so an interrupted
batch resumes where it stopped (``--force`` redoes everything). ``DIR/summary.json`` lists per clip:
status (done / skipped / failed), frames, tracked fraction, mean confidence, seconds, output paths and
the error. Exit status 0 when every clip succeeded, 1 otherwise.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

HELP = "retarget many clips onto an avatar in parallel processes (resumable, summary JSON)"
SUMMARY = "summary.json"


def add_arguments(p):
    from facecore.cli.retarget import add_apply_options

    p.add_argument("inputs", nargs="+", metavar="CLIP", help="videos, TRACK.npz files or .fap/.csv/.json clips")
    p.add_argument("--avatar", required=True, metavar="AVATAR.blend")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--jobs", "-j", type=int, default=max(1, min(4, (os.cpu_count() or 2) // 2)),
                   help="clips processed at the same time (default: half the CPUs, at most 4)")
    p.add_argument("--mapping", default="fap", help="fap (default), arkit or a JSON mapping file")
    p.add_argument("--export", choices=("glb", "fbx"), help="also export each result")
    p.add_argument("--force", action="store_true", help="redo clips that already finished")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds per clip before it is stopped")
    p.add_argument("--track-end", type=int, metavar="N", help="video inputs: track only the frames before N")
    add_apply_options(p)


def _names(inputs) -> list[str]:
    """Output base names, unique even when two inputs share a file name."""
    out, seen = [], {}
    for i in inputs:
        stem = Path(i).stem.replace(".track", "")
        n = seen.get(stem, 0)
        seen[stem] = n + 1
        out.append(stem if n == 0 else f"{stem}-{n + 1}")
    return out


def _retarget_args(args, src: Path, out_dir: Path, name: str) -> list[str]:
    cmd = [str(src), "--avatar", str(Path(args.avatar).resolve()), "--out", str(out_dir / f"{name}.blend"),
           "--mapping", args.mapping, "--smoothing", str(args.smoothing), "--gain", str(args.gain),
           "--start", str(args.start), "--report", str(out_dir / f"{name}.json.part")]
    if args.export:
        cmd += ["--export", str(out_dir / f"{name}.{args.export}")]
    if args.head:
        cmd += ["--head", args.head]
    if args.bone:
        cmd += ["--bone", args.bone]
    if args.neutral:
        cmd += ["--neutral", *map(str, args.neutral)]
    if args.frames:
        cmd += ["--frames", *map(str, args.frames)]
    if args.track_end:
        cmd += ["--track-end", str(args.track_end)]
    if args.translation:
        cmd += ["--translation", str(args.translation)]
    return cmd


def _fingerprint(path: Path, settings: list[str]) -> str:
    try:
        st = path.stat()
        ident = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}"
    except OSError:
        ident = str(path)
    return hashlib.sha1(json.dumps([ident, settings]).encode()).hexdigest()


def _finished(report_path: Path, fingerprint: str) -> dict | None:
    try:
        rep = json.loads(report_path.read_text())
    except (OSError, ValueError):
        return None
    if rep.get("error") or rep.get("fingerprint") != fingerprint:
        return None
    if not all(Path(p).is_file() for p in rep.get("outputs", {}).values()):
        return None
    return rep


class _Progress:
    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.done, self.stream = total, 0, stream
        self.lock = threading.Lock()
        self.t0 = time.perf_counter()

    def step(self, name: str, status: str, seconds: float | None):
        with self.lock:
            self.done += 1
            width = 24
            fill = int(width * self.done / max(1, self.total))
            extra = f" ({seconds:.1f} s)" if seconds is not None else ""
            print(f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} {name}: {status}{extra}",
                  file=self.stream, flush=True)


def _run_one(args, src: Path, name: str, out_dir: Path, settings: list[str]) -> dict:
    report = out_dir / f"{name}.json"
    fp = _fingerprint(src, settings)
    entry = {"input": str(src), "name": name, "status": "failed", "frames": None, "tracked_fraction": None,
             "mean_confidence": None, "seconds": None, "outputs": {}, "error": None}
    if not args.force:
        rep = _finished(report, fp)
        if rep is not None:
            entry.update({k: rep.get(k) for k in ("frames", "tracked_fraction", "mean_confidence", "seconds",
                                                   "outputs")})
            entry["status"] = "skipped"
            return entry
    part = out_dir / f"{name}.json.part"
    part.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "facecore", "retarget", *_retarget_args(args, src, out_dir, name)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
        rc, err = proc.returncode, proc.stderr
    except subprocess.TimeoutExpired:
        rc, err = -1, f"timed out after {args.timeout:g} s"
    entry["seconds"] = round(time.perf_counter() - t0, 3)
    if rc == 0 and part.is_file():
        rep = json.loads(part.read_text())
        for k in ("frames", "tracked_fraction", "mean_confidence", "outputs"):
            entry[k] = rep.get(k)
        entry["warnings"] = rep.get("warnings", [])
        entry["status"] = "done"
        rep.update({"fingerprint": fp, "error": None, "seconds": entry["seconds"]})
        report.write_text(json.dumps(rep, indent=2) + "\n")
        part.unlink(missing_ok=True)
    else:
        lines = [ln for ln in (err or "").strip().splitlines() if ln.strip()]
        msg = next((ln for ln in reversed(lines) if "error" in ln.lower()), lines[-1] if lines else f"exit code {rc}")
        entry["error"] = msg.split("facecore retarget: error: ", 1)[-1]
        report.write_text(json.dumps({"input": str(src), "error": entry["error"], "fingerprint": fp}, indent=2) + "\n")
        part.unlink(missing_ok=True)
    return entry


def run(args) -> int:
    from facecore.cli import UserError

    if args.jobs < 1:
        raise UserError(f"--jobs must be >= 1, got {args.jobs}")
    avatar = Path(args.avatar)
    if not avatar.is_file():
        raise UserError(f"{avatar}: no such avatar file")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    srcs = [Path(i) for i in args.inputs]
    names = _names(srcs)
    a = avatar.resolve().stat()
    mapping_id = args.mapping
    if Path(args.mapping).is_file():
        mapping_id += "|" + hashlib.sha1(Path(args.mapping).read_bytes()).hexdigest()
    settings = [str(avatar.resolve()), str(a.st_mtime_ns), mapping_id, args.export or "", str(args.smoothing),
                str(args.gain), str(args.neutral), str(args.frames), str(args.start), str(args.head), str(args.bone),
                str(args.track_end), str(args.translation)]
    progress = _Progress(len(srcs))
    t0 = time.perf_counter()
    results: dict[int, dict] = {}
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futs = {pool.submit(_run_one, args, s, n, out_dir, settings): i for i, (s, n) in enumerate(zip(srcs, names))}
        for fut in as_completed(futs):
            i = futs[fut]
            try:
                e = fut.result()
            except Exception as exc:  # noqa: BLE001 - one clip must not stop the batch
                e = {"input": str(srcs[i]), "name": names[i], "status": "failed", "error": f"{type(exc).__name__}: {exc}",
                     "frames": None, "tracked_fraction": None, "mean_confidence": None, "seconds": None, "outputs": {}}
            results[i] = e
            progress.step(e["name"], e["status"] if not e["error"] else f"FAILED: {e['error']}",
                          e["seconds"] if e["status"] != "skipped" else None)
    clips = [results[i] for i in range(len(srcs))]
    summary = {"avatar": str(avatar), "mapping": args.mapping, "out": str(out_dir),
               "seconds": round(time.perf_counter() - t0, 3),
               "counts": {s: sum(c["status"] == s for c in clips) for s in ("done", "skipped", "failed")},
               "clips": clips}
    (out_dir / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
    c = summary["counts"]
    print(f"batch: {c['done']} done, {c['skipped']} skipped, {c['failed']} failed; summary {out_dir / SUMMARY}")
    for e in clips:
        if e["error"]:
            print(f"  {e['input']}: {e['error']}", file=sys.stderr)
    return 0 if c["failed"] == 0 else 1

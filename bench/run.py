#!/usr/bin/env python3
"""Run facecore's benchmarks and report them as a table and as JSON.

Usage::

    .venv/bin/python bench/run.py [--only NAME ...] [--quick] [--out results.json]

Every module ``bench/bench_<name>.py`` is discovered and its ``run(ctx) -> list[dict]`` called.
Each returned dict is one figure:

==============  ======================================================================
``figure``      short name of what was measured, e.g. ``"decode cap12 (facecore.video)"``
``value``       the number (float or int)
``unit``        its unit, e.g. ``"ms/frame"``, ``"px"``, ``"%"``
``peer``        optional: name of the reference it is compared with (e.g. ``"cv2 raw"``)
``peer_value``  optional: the reference's value, measured in the same run, same unit
``ratio``       optional: value / peer_value (computed here when peer_value is given)
``note``        optional: free text (data set, settings, caveats)
==============  ======================================================================

The ``ctx`` handed to ``run`` offers:

* ``ctx.timeit(fn, repeat=5, number=1, warmup=1)``: calls ``fn()`` ``number`` times per
  repetition, ``repeat`` repetitions after ``warmup`` untimed calls, and returns the **median
  seconds per call** (``time.perf_counter``). Use several repetitions and report medians.
* ``ctx.timings(fn, repeat=5, number=1, warmup=1)``: the list of per-call seconds of each repetition.
* ``ctx.quick``: True with ``--quick`` (use shorter clips / fewer repetitions).
* ``ctx.out_dir``: a ``pathlib.Path`` (created) where a module may write artefacts (plots, logs).
* ``ctx.sample(name)``: ``facecore.samples.fetch(name)``, the cached sample media path.
* ``ctx.log(*args)``: progress output on stderr, prefixed with the module name.

``BLENDER_USER_RESOURCES`` is set to a temporary folder (unless already set), so benchmarks that
import ``bpy`` leave the user's Blender configuration alone.

A module that raises, or returns malformed figures, is reported (traceback on stderr, an ``error``
entry in the JSON) and the remaining modules still run; the exit status is then 1.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.util
import json
import math
import os
import platform
import statistics
import sys
import time
import traceback
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent

REQUIRED_KEYS = ("figure", "value", "unit")
OPTIONAL_KEYS = ("peer", "peer_value", "ratio", "note")


class Context:
    """Helpers passed to every benchmark's ``run(ctx)``."""

    def __init__(self, quick: bool, out_dir: Path, module: str = ""):
        self.quick = quick
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.module = module

    def timings(self, fn, repeat: int = 5, number: int = 1, warmup: int = 1) -> list[float]:
        """Per-call seconds of each of ``repeat`` repetitions of ``number`` calls of ``fn()``."""
        if repeat < 1 or number < 1:
            raise ValueError("repeat and number must be >= 1")
        for _ in range(max(0, warmup)):
            fn()
        out = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            out.append((time.perf_counter() - t0) / number)
        return out

    def timeit(self, fn, repeat: int = 5, number: int = 1, warmup: int = 1) -> float:
        """Median seconds per call of ``fn()`` over ``repeat`` repetitions (see ``timings``)."""
        return statistics.median(self.timings(fn, repeat=repeat, number=number, warmup=warmup))

    def sample(self, name: str) -> Path:
        """Path of the cached sample ``name`` (downloaded and verified on first use)."""
        from facecore import samples

        return samples.fetch(name)

    def log(self, *args) -> None:
        print(f"[{self.module}]", *args, file=sys.stderr, flush=True)


def discover(bench_dir: Path = BENCH_DIR) -> list[tuple[str, Path]]:
    """``[(name, path)]`` of every ``bench_<name>.py`` in ``bench_dir``, sorted by name."""
    return [(p.stem[len("bench_"):], p) for p in sorted(bench_dir.glob("bench_*.py"))]


def _select(found, only):
    if not only:
        return found
    wanted = {o[len("bench_"):] if o.startswith("bench_") else o for o in only}
    wanted = {w[:-3] if w.endswith(".py") else w for w in wanted}
    names = {n for n, _ in found}
    unknown = sorted(wanted - names)
    if unknown:
        raise SystemExit(
            f"bench/run.py: no benchmark named {', '.join(unknown)}; available: {', '.join(sorted(names)) or '(none)'}"
        )
    return [(n, p) for n, p in found if n in wanted]


def _load_module(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    if not callable(getattr(mod, "run", None)):
        raise TypeError(f"{path.name} has no run(ctx) function")
    return mod


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(float(x))


def normalise(rows, module: str) -> list[dict]:
    """Check the figures a module returned; fill ``ratio`` from ``peer_value``. Raises ValueError."""
    if not isinstance(rows, (list, tuple)):
        raise ValueError(f"run() must return a list of dicts, got {type(rows).__name__}")
    out = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise ValueError(f"figure #{i} is a {type(row).__name__}, not a dict")
        missing = [k for k in REQUIRED_KEYS if k not in row]
        if missing:
            raise ValueError(f"figure #{i} ({row.get('figure', '?')}) lacks {', '.join(missing)}")
        unknown = sorted(set(row) - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
        if unknown:
            raise ValueError(f"figure {row['figure']!r} has unknown keys {unknown}")
        r = {k: row[k] for k in REQUIRED_KEYS + OPTIONAL_KEYS if k in row}
        for k in ("value", "peer_value", "ratio"):
            if k in r and r[k] is not None:
                v = r[k]
                if hasattr(v, "item"):  # numpy scalar
                    v = v.item()
                if not _finite_number(v):
                    raise ValueError(f"figure {row['figure']!r}: {k} = {v!r} is not a finite number")
                r[k] = float(v) if isinstance(v, float) else v
        if r.get("ratio") is None and r.get("peer_value") not in (None, 0):
            r["ratio"] = float(r["value"]) / float(r["peer_value"])
        r["module"] = module
        out.append(r)
    return out


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        a = abs(v)
        if a == 0:
            return "0"
        if a >= 1000:
            return f"{v:,.0f}"
        if a >= 100:
            return f"{v:.1f}"
        if a >= 0.01:
            return f"{v:.3f}"
        return f"{v:.3g}"
    return str(v)


def format_table(rows: list[dict]) -> str:
    """Plain-text table with columns figure, value, unit, peer, peer value, ratio."""
    head = ["figure", "value", "unit", "peer", "peer value", "ratio"]
    body = [
        [
            r["figure"],
            _fmt(r["value"]),
            str(r["unit"]),
            str(r.get("peer") or ""),
            _fmt(r.get("peer_value")),
            (f"{r['ratio']:.2f}x" if r.get("ratio") is not None else ""),
        ]
        for r in rows
    ]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    right = {1, 4, 5}

    def line(cells):
        return "  ".join(c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    lines = [line(head), line(["-" * w for w in widths])]
    lines += [line(b) for b in body]
    return "\n".join(lines)


def _environment() -> dict:
    env = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }
    for mod in ("numpy", "cv2", "scipy"):
        try:
            env[mod] = importlib.import_module(mod).__version__
        except Exception:  # noqa: BLE001 - reporting only
            pass
    try:
        import facecore

        env["facecore"] = facecore.__version__
    except Exception:  # noqa: BLE001
        pass
    return env


def run_all(only=None, quick=False, out_dir: Path | None = None, bench_dir: Path = BENCH_DIR):
    """Run the selected benchmarks. Returns ``(figures, errors, seconds_per_module)``."""
    out_dir = Path(out_dir) if out_dir else REPO / "bench" / "results"
    for p in (str(REPO), str(bench_dir)):
        if p not in sys.path:
            sys.path.insert(0, p)
    figures, errors, durations = [], [], {}
    for name, path in _select(discover(bench_dir), only):
        ctx = Context(quick=quick, out_dir=out_dir / name, module=name)
        print(f"bench: running {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            mod = _load_module(name, path)
            figures += normalise(mod.run(ctx), name)
        except Exception as exc:  # noqa: BLE001 - one failing module must not stop the others
            tb = traceback.format_exc()
            print(f"bench: {name} FAILED: {type(exc).__name__}: {exc}\n{tb}", file=sys.stderr, flush=True)
            errors.append({"module": name, "error": f"{type(exc).__name__}: {exc}", "traceback": tb})
        durations[name] = round(time.perf_counter() - t0, 3)
    return figures, errors, durations


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Run facecore's benchmarks (bench/bench_*.py).")
    ap.add_argument("--only", action="append", metavar="NAME",
                    help="run only this benchmark (bench_NAME.py); repeatable or comma-separated")
    ap.add_argument("--quick", action="store_true", help="shorter runs (ctx.quick = True)")
    ap.add_argument("--out", type=Path, help="write the results as JSON to this file")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = ap.parse_args(argv)

    if args.list:
        for name, path in discover():
            print(f"{name}\t{path.relative_to(REPO)}")
        return 0
    only = [o.strip() for item in (args.only or []) for o in item.split(",") if o.strip()]
    # Benchmarks that import bpy must not touch the user's Blender config: isolate it like the
    # tests do (set before any module imports bpy), unless the caller chose a folder.
    tmp_blender = None
    if "BLENDER_USER_RESOURCES" not in os.environ:
        import tempfile

        tmp_blender = tempfile.mkdtemp(prefix="facecore-bench-blender-")
        os.environ["BLENDER_USER_RESOURCES"] = tmp_blender
    out_dir = (args.out.parent if args.out else REPO / "bench" / "results") / "artefacts"
    t0 = time.perf_counter()
    figures, errors, durations = run_all(only=only, quick=args.quick, out_dir=out_dir)
    print(format_table(figures))
    if errors:
        print(f"\n{len(errors)} benchmark module(s) failed: " + ", ".join(e["module"] for e in errors))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        doc = {
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "quick": args.quick,
            "environment": _environment(),
            "seconds": round(time.perf_counter() - t0, 3),
            "module_seconds": durations,
            "figures": figures,
            "errors": errors,
        }
        args.out.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"\nwrote {args.out}", file=sys.stderr)
    if tmp_blender:
        import shutil

        shutil.rmtree(tmp_blender, ignore_errors=True)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())

"""bench/run.py: discovery, figure checking, failure isolation, table and JSON output."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _runner():
    spec = importlib.util.spec_from_file_location("bench_runner_under_test", REPO / "bench" / "run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def fake_bench(tmp_path):
    d = tmp_path / "bench"
    d.mkdir()
    (d / "bench_alpha.py").write_text(
        "def run(ctx):\n"
        "    return [{'figure': 'a', 'value': 2.0, 'unit': 'ms', 'peer': 'p', 'peer_value': 4.0},\n"
        "            {'figure': 'q', 'value': 1, 'unit': 'px', 'note': 'quick=%s' % ctx.quick}]\n")
    (d / "bench_boom.py").write_text("def run(ctx):\n    raise RuntimeError('kaboom')\n")
    (d / "bench_bad.py").write_text("def run(ctx):\n    return [{'figure': 'x', 'unit': 'ms'}]\n")
    (d / "bench_zeta.py").write_text(
        "import math\ndef run(ctx):\n    return [{'figure': 'z', 'value': 3, 'unit': 's'}]\n")
    (d / "helper.py").write_text("raise SystemExit('not a benchmark, must not be imported')\n")
    return d


def test_failures_do_not_stop_other_modules(fake_bench, tmp_path):
    run = _runner()
    assert [n for n, _ in run.discover(fake_bench)] == ["alpha", "bad", "boom", "zeta"]
    figures, errors, durations = run.run_all(quick=True, out_dir=tmp_path / "out", bench_dir=fake_bench)
    assert [f["figure"] for f in figures] == ["a", "q", "z"]
    a = figures[0]
    assert a["ratio"] == pytest.approx(0.5) and a["module"] == "alpha"
    assert figures[1]["note"] == "quick=True"
    assert {e["module"] for e in errors} == {"boom", "bad"}
    assert "kaboom" in next(e["error"] for e in errors if e["module"] == "boom")
    assert "lacks value" in next(e["error"] for e in errors if e["module"] == "bad")
    assert set(durations) == {"alpha", "bad", "boom", "zeta"}
    table = run.format_table(figures)
    header = table.splitlines()[0].split()
    assert header[:3] == ["figure", "value", "unit"] and "ratio" in header
    assert "0.50x" in table


def test_only_selects_and_rejects_unknown(fake_bench, tmp_path):
    run = _runner()
    figures, errors, _ = run.run_all(only=["zeta", "bench_alpha"], out_dir=tmp_path, bench_dir=fake_bench)
    assert {f["module"] for f in figures} == {"alpha", "zeta"} and errors == []
    with pytest.raises(SystemExit, match="nosuch"):
        run.run_all(only=["nosuch"], out_dir=tmp_path, bench_dir=fake_bench)


def test_timeit_returns_median_seconds_per_call(tmp_path):
    run = _runner()
    ctx = run.Context(quick=False, out_dir=tmp_path)
    calls = []

    def f():
        calls.append(1)
        time.sleep(0.002)

    t = ctx.timeit(f, repeat=5, number=3, warmup=1)
    assert len(calls) == 1 + 5 * 3
    assert 0.0019 < t < 0.05
    assert len(ctx.timings(lambda: None, repeat=4)) == 4


def test_normalise_rejects_bad_figures():
    run = _runner()
    with pytest.raises(ValueError, match="not a finite number"):
        run.normalise([{"figure": "n", "value": float("nan"), "unit": "ms"}], "m")
    with pytest.raises(ValueError, match="unknown keys"):
        run.normalise([{"figure": "n", "value": 1, "unit": "ms", "colour": "red"}], "m")
    with pytest.raises(ValueError, match="list of dicts"):
        run.normalise({"figure": "n"}, "m")


def test_command_line_writes_json(tmp_path):
    out = tmp_path / "r.json"
    # The real runner on its real bench/ folder, one cheap module: the video decode benchmark.
    r = subprocess.run([sys.executable, str(REPO / "bench" / "run.py"), "--only", "video", "--quick",
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["errors"] == [] and doc["environment"]["python"]
    figs = {f["figure"]: f for f in doc["figures"]}
    dec = figs["decode cap12 BGR (facecore.video)"]
    assert dec["unit"] == "ms/frame" and 0 < dec["value"] < 100 and dec["peer_value"] > 0
    assert "decode cap12 BGR" in r.stdout

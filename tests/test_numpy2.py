"""facecore must work on numpy 2.x as well as on 1.26 (the Blender env pins numpy<2).

A numpy 2 wheel is installed once with ``pip install --no-deps --target`` into the cache and put
first on ``PYTHONPATH`` of a subprocess (opencv-python-headless 4.11 and scipy 1.17 support both
numpy ABIs). Every facecore module must import there, and the video and sample tests must pass.
``make test-numpy2`` runs all bpy-free test files this way.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from facecore.paths import cache_dir

REPO = Path(__file__).resolve().parent.parent
NUMPY2 = "2.2.6"


def install_numpy2() -> Path:
    """The cached ``--target`` folder holding numpy 2 (installed from PyPI on first use)."""
    target = cache_dir("numpy2", NUMPY2)
    stamp = target / ".complete"
    if not stamp.is_file():
        r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--disable-pip-version-check",
                            "--upgrade", "--target", str(target), f"numpy=={NUMPY2}"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"could not install numpy {NUMPY2} from PyPI into {target}:\n{r.stderr[-2000:]}")
        stamp.write_text(NUMPY2)
    return target


@pytest.fixture(scope="module")
def numpy2_path() -> Path:
    return install_numpy2()


def _env(numpy2_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(numpy2_path)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


@pytest.mark.slow
def test_every_module_imports_under_numpy2(numpy2_path):
    code = r"""
import importlib, json, pathlib, sys, traceback
import numpy, facecore
root = pathlib.Path(facecore.__file__).parent
mods = []
for p in sorted(root.rglob("*.py")):
    parts = list(p.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    if "__pycache__" not in parts and parts[-1] != "__main__":
        mods.append(".".join(parts))
errors = {}
for m in mods:
    try:
        importlib.import_module(m)
    except Exception:
        errors[m] = traceback.format_exc(limit=3)
print(json.dumps({"numpy": numpy.__version__, "n": len(mods), "errors": errors, "bpy": "bpy" in sys.modules}))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(numpy2_path),
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["numpy"] == NUMPY2
    assert out["n"] >= 5 and not out["bpy"]
    assert not out["errors"], "\n".join(f"{m}:\n{tb}" for m, tb in out["errors"].items())


@pytest.mark.slow
def test_video_and_samples_under_numpy2(numpy2_path):
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        str(REPO / "tests" / "test_video.py"), str(REPO / "tests" / "test_samples.py"),
                        "-k", "not unreachable and not without_npm and not tampered and not mismatch"],
                       capture_output=True, text=True, env=_env(numpy2_path), cwd=REPO, timeout=900)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert " passed" in r.stdout


def main(argv: list[str]) -> int:
    """``python tests/test_numpy2.py [pytest args]``: every bpy-free test file under numpy 2."""
    files = [str(p) for p in sorted((REPO / "tests").glob("test_*.py"))
             if "blender" not in p.name and "bpy" not in p.read_text()]
    cmd = [sys.executable, "-m", "pytest", "-q", "-ra", "-m", "not blender", *argv, *files]
    return subprocess.call(cmd, env=_env(install_numpy2()), cwd=REPO)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""facecore never imports bpy (nor the banned run-time frameworks), and every module imports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import facecore

FORBIDDEN = ["bpy", "torch", "tensorflow", "dlib", "mediapipe"]


def _py(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


def test_import_facecore_imports_no_bpy():
    r = _py("import sys, facecore, facecore.video, facecore.samples, facecore.paths, facecore.cli; "
            f"print([m for m in {FORBIDDEN!r} if m in sys.modules])")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def _all_modules() -> list[str]:
    root = Path(facecore.__file__).parent
    mods = []
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if "__pycache__" in parts or parts[-1] == "__main__":
            continue
        mods.append(".".join(parts))
    return mods


def test_every_module_imports_without_bpy():
    mods = _all_modules()
    assert "facecore.video" in mods and "facecore.samples" in mods and len(mods) >= 5
    code = f"""
import importlib, json, sys, traceback
errors = {{}}
for m in {mods!r}:
    try:
        importlib.import_module(m)
    except Exception:
        errors[m] = traceback.format_exc(limit=3)
print(json.dumps({{"errors": errors, "forbidden": [m for m in {FORBIDDEN!r} if m in sys.modules]}}))
"""
    r = _py(code)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert not out["errors"], "modules that fail to import:\n" + "\n".join(
        f"{m}:\n{tb}" for m, tb in out["errors"].items())
    assert out["forbidden"] == [], f"importing facecore pulled in {out['forbidden']}"


def test_source_never_mentions_import_bpy():
    root = Path(facecore.__file__).parent
    offenders = []
    for p in root.rglob("*.py"):
        for i, line in enumerate(p.read_text().splitlines(), 1):
            s = line.strip()
            if s.startswith(("import bpy", "from bpy")) or s.startswith(("import bpy_extras", "from bpy_extras")):
                offenders.append(f"{p.relative_to(root.parent)}:{i}: {s}")
    assert not offenders, "\n".join(offenders)

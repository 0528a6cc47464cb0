#!/usr/bin/env python3
"""Build facecore's installable Blender extension (``dist/facecore-<version>.zip``).

What it does, in order:

1. stages ``blender_addon/`` (the Blender glue, add-on id ``facecore``) into a temporary folder;
2. builds an **unmodified** facecore wheel from this repository (``pip wheel --no-deps``, from a
   clean copy of the packaging files, ``facecore/`` including its package data under
   ``facecore/data/``, and ``blender_addon/``, which setup.py also ships as ``facecore_blender``);
3. downloads the **unmodified** binary wheels of facecore's run-time dependencies for Blender's
   Python (CPython 3.11, linux-x64, manylinux_2_28 or older, which is what Blender 5.0 on Linux
   runs on): ``opencv-python-headless``, ``scipy``, ``trimesh`` at the versions pinned in
   ``BUNDLED`` below, checks each against its pinned sha256 and caches it in
   ``facecore.paths.cache_dir("addon-wheels")``. numpy is *not* bundled: Blender ships it;
4. writes the staged ``blender_manifest.toml`` with ``version = facecore.__version__`` and the
   ``wheels`` list of exactly the bundled files;
5. runs Blender's own ``blender_ext.py build`` on the stage and ``blender_ext.py validate`` on
   the zip (``blender_ext.py`` is stdlib-only; it comes with the ``bpy`` module:
   ``bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py``, or pass ``--blender-ext``).

Blender installs the wheels itself when the extension is installed; nothing calls pip at run time.

Usage::

    python build_addon.py [--out dist] [--offline] [--keep-stage DIR] [--blender-ext PATH]

The library entry points ``build(out_dir, ...) -> Path`` and ``validate(path)`` are used by the tests.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent
ADDON_SRC = REPO / "blender_addon"
ADDON_ID = "facecore"
PYTHON_VERSION = "3.11"  # Blender 5.0's Python
# Blender 5.0 for Linux needs glibc 2.28, so manylinux_2_28 and every older manylinux tag work.
PLATFORMS = [f"manylinux_2_{m}_x86_64" for m in range(28, 16, -1)] + ["manylinux2014_x86_64"]

# Run-time dependencies bundled as wheels: (distribution, version, wheel file, sha256).
# Versions match the development environment (scripts/requirements-dev.txt resolves to these);
# opencv-python-headless stays <4.12 (4.12+ needs numpy 2; Blender 5.0 ships numpy 1.26).
BUNDLED = [
    ("opencv-python-headless", "4.11.0.86",
     "opencv_python_headless-4.11.0.86-cp37-abi3-manylinux_2_17_x86_64.manylinux2014_x86_64.whl",
     "0e0a27c19dd1f40ddff94976cfe43066fbbe9dfbb2ec1907d66c19caef42a57b"),
    ("scipy", "1.17.1",
     "scipy-1.17.1-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl",
     "43af8d1f3bea642559019edfe64e9b11192a8978efbd1539d7bc2aaa23d92de4"),
    ("trimesh", "5.2.4", "trimesh-5.2.4-py3-none-any.whl",
     "7df0c41da5733bc55b701d2ad5a22f2100733c006d6a2a83177c39264d0d1b03"),
]
NOT_BUNDLED = {"numpy"}  # provided by Blender


class BuildError(RuntimeError):
    pass


def _log(*a):
    print("build_addon:", *a, file=sys.stderr, flush=True)


def _sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _facecore_version() -> str:
    text = (REPO / "facecore" / "__init__.py").read_text()
    m = re.search(r'^__version__\s*=\s*["\']([^"\']+)["\']', text, re.M)
    if not m:
        raise BuildError("cannot find __version__ in facecore/__init__.py")
    return m.group(1)


def _facecore_paths():
    """facecore.paths from this checkout (the build may run before facecore is installed)."""
    sys.path.insert(0, str(REPO))
    try:
        import facecore.paths
    finally:
        sys.path.pop(0)
    return facecore.paths


def _cache_dir() -> Path:
    return _facecore_paths().cache_dir("addon-wheels")


def _sha256(path: Path) -> str:
    return _facecore_paths().sha256_file(path)


def find_blender_ext(explicit: str | None = None) -> Path:
    """Path of Blender's ``blender_ext.py`` (from ``--blender-ext``, ``$BLENDER_EXT`` or bpy)."""
    cand = explicit or os.environ.get("BLENDER_EXT")
    if cand:
        p = Path(cand)
        if not p.is_file():
            raise BuildError(f"blender_ext.py not found at {p}")
        return p
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("cannot find Blender's blender_ext.py: the bpy module is not installed here; "
                         "pass --blender-ext PATH (it is in <blender>/<version>/scripts/addons_core/bl_pkg/cli/)")
    base = Path(list(spec.submodule_search_locations)[0])
    found = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"no */scripts/addons_core/bl_pkg/cli/blender_ext.py under {base}")
    return found[-1]


def _run(cmd, what: str, **kw) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if res.returncode != 0:
        out = "\n".join(ln for ln in (res.stdout + "\n" + res.stderr).splitlines()
                        if "is ignored: it is neither a file nor a directory" not in ln)
        raise BuildError(f"{what} failed (exit {res.returncode}): {' '.join(map(str, cmd))}\n{out.strip()}")
    return res


def build_facecore_wheel(dest: Path) -> Path:
    """``pip wheel --no-deps`` of a clean copy of the package (so concurrent builds in the shared
    working tree don't share a ``build/`` folder). Returns the wheel path."""
    with tempfile.TemporaryDirectory(prefix="facecore-wheel-src-") as tmp:
        src = Path(tmp) / "src"
        src.mkdir()
        for name in ("pyproject.toml", "setup.py", "setup.cfg", "MANIFEST.in", "README.md"):
            if (REPO / name).is_file():
                shutil.copy2(REPO / name, src / name)
        # setup.py also packages blender_addon/ (as facecore_blender, for the headless commands).
        for name in ("facecore", "blender_addon"):
            if (REPO / name).is_dir():
                shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns(
                    "__pycache__", "*.pyc", "*.egg-info", "wheels"))
        out = Path(tmp) / "out"
        _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
              "--disable-pip-version-check", "-q", "-w", str(out), str(src)], "building the facecore wheel")
        wheels = list(out.glob("facecore-*.whl"))
        if len(wheels) != 1:
            raise BuildError(f"pip wheel produced {[w.name for w in out.iterdir()]}")
        target = dest / wheels[0].name
        shutil.copy2(wheels[0], target)
    return target


def fetch_dependency_wheels(dest: Path, offline: bool = False) -> list[Path]:
    """Copy the pinned dependency wheels into ``dest`` (downloading into the cache if needed)."""
    cache = _cache_dir()
    missing = [(d, v, f, s) for d, v, f, s in BUNDLED if not ((cache / f).is_file() and _sha256(cache / f) == s)]
    if missing:
        if offline:
            raise BuildError(f"--offline but {', '.join(f for _, _, f, _ in missing)} not in {cache}")
        with tempfile.TemporaryDirectory(prefix="facecore-wheels-", dir=cache) as tmp:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
                   "--disable-pip-version-check", "-q", "--python-version", PYTHON_VERSION,
                   "--implementation", "cp", "-d", tmp]
            for p in PLATFORMS + ["any"]:
                cmd += ["--platform", p]
            cmd += [f"{d}=={v}" for d, v, _, _ in missing]
            _log(f"downloading {', '.join(f'{d}=={v}' for d, v, _, _ in missing)} for CPython "
                 f"{PYTHON_VERSION} linux-x64 into {cache}")
            _run(cmd, "downloading the dependency wheels (is PyPI reachable?)")
            for d, v, f, s in missing:
                got = Path(tmp) / f
                if not got.is_file():
                    raise BuildError(f"pip download of {d}=={v} did not produce {f} "
                                     f"(got {sorted(p.name for p in Path(tmp).iterdir())})")
                sha = _sha256(got)
                if sha != s:
                    raise BuildError(f"sha256 mismatch for {f}: expected {s}, got {sha}")
                os.replace(got, cache / f)
    out = []
    for _, _, f, _ in BUNDLED:
        shutil.copy2(cache / f, dest / f)
        out.append(dest / f)
    return out


def write_manifest(src: Path, dst: Path, version: str, wheels: list[str]) -> dict:
    """Copy the manifest, setting ``version`` and the ``wheels`` list. Returns the parsed result."""
    text = src.read_text()
    new_wheels = "wheels = [\n" + "".join(f'  "./wheels/{w}",\n' for w in wheels) + "]"
    text, n_w = re.subn(r"^wheels\s*=\s*\[[^\]]*\]", new_wheels, text, count=1, flags=re.M)
    text, n_v = re.subn(r'^version\s*=\s*"[^"]*"', f'version = "{version}"', text, count=1, flags=re.M)
    if n_w != 1 or n_v != 1:
        raise BuildError(f"{src}: needs one top-level 'version = \"...\"' and one 'wheels = [...]' line")
    dst.write_text(text)
    doc = tomllib.loads(text)
    if doc.get("id") != ADDON_ID:
        raise BuildError(f"{src}: id must be {ADDON_ID!r}, is {doc.get('id')!r}")
    return doc


def stage(stage_dir: Path, offline: bool = False) -> dict:
    """Prepare the extension source tree in ``stage_dir``; returns the manifest dict."""
    if stage_dir.exists():
        shutil.rmtree(stage_dir)
    shutil.copytree(ADDON_SRC, stage_dir,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "wheels", "blender_manifest.toml"))
    wheel_dir = stage_dir / "wheels"
    wheel_dir.mkdir()
    own = build_facecore_wheel(wheel_dir)
    deps = fetch_dependency_wheels(wheel_dir, offline=offline)
    wheels = [own.name] + [p.name for p in deps]
    bad = [w for w in wheels if w.split("-")[0].lower() in NOT_BUNDLED]
    if bad:
        raise BuildError(f"refusing to bundle {bad}: Blender ships numpy")
    return write_manifest(ADDON_SRC / "blender_manifest.toml", stage_dir / "blender_manifest.toml",
                          _facecore_version(), wheels)


def validate(path: Path, blender_ext: str | None = None) -> str:
    """Run ``blender_ext.py validate`` on a zip or source folder; returns its output."""
    ext = find_blender_ext(blender_ext)
    res = _run([sys.executable, str(ext), "validate", str(path)], f"blender_ext.py validate {path}")
    return (res.stdout + res.stderr).strip()


def build(out_dir: Path = REPO / "dist", offline: bool = False, keep_stage: Path | None = None,
          blender_ext: str | None = None) -> Path:
    """Build and validate the extension zip in ``out_dir``; returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ext = find_blender_ext(blender_ext)
    with tempfile.TemporaryDirectory(prefix="facecore-addon-") as tmp:
        stage_dir = Path(keep_stage) if keep_stage else Path(tmp) / ADDON_ID
        manifest = stage(stage_dir, offline=offline)
        zip_path = out_dir / f"{ADDON_ID}-{manifest['version']}.zip"
        if zip_path.exists():
            zip_path.unlink()
        _run([sys.executable, str(ext), "build", "--source-dir", str(stage_dir),
              "--output-filepath", str(zip_path)], "blender_ext.py build")
    validate(zip_path, str(ext))
    return zip_path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Build facecore's Blender extension zip.")
    ap.add_argument("--out", type=Path, default=REPO / "dist", help="output folder (default: dist/)")
    ap.add_argument("--offline", action="store_true", help="use cached dependency wheels only")
    ap.add_argument("--keep-stage", type=Path, metavar="DIR", help="stage the extension in DIR and keep it")
    ap.add_argument("--blender-ext", metavar="PATH", help="path of Blender's blender_ext.py")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    try:
        zip_path = build(args.out, offline=args.offline, keep_stage=args.keep_stage, blender_ext=args.blender_ext)
    except BuildError as exc:
        print(f"build_addon: error: {exc}", file=sys.stderr)
        return 1
    import zipfile

    with zipfile.ZipFile(zip_path) as zf:
        wheels = sorted(n for n in zf.namelist() if n.endswith(".whl"))
    info = {"zip": str(zip_path), "bytes": zip_path.stat().st_size, "wheels": wheels}
    if args.json:
        print(json.dumps(info))
    else:
        print(f"{zip_path} ({info['bytes'] / 2**20:.1f} MB), validated; bundles:")
        for w in wheels:
            print(f"  {w}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

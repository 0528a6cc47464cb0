#!/usr/bin/env bash
# Idempotent setup: a Python 3.11 virtual environment in .venv with facecore (editable), the
# Blender module (bpy 5.0.1, numpy<2), the test tools and the reference implementations used by
# tests and benchmarks (dlib-bin, face-recognition-models). Fast when already done: a stamp
# file records the hash of everything that defines the environment.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${FACECORE_VENV:-.venv}
PY=${FACECORE_PYTHON:-}

# System libraries that bpy's __init__.so links against (Debian names).
need_libs=(libx11-6 libxrender1 libxfixes3 libxi6 libxkbcommon0 libxext6 libsm6 libgl1)
missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for p in "${need_libs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
else
  echo "setup: not a Debian system; make sure bpy's libraries are installed: ${need_libs[*]}" >&2
fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing system libraries for bpy: ${missing[*]}"
  if [ "$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi
  $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

if [ -z "$PY" ]; then
  for c in python3.11 "$HOME/.pyenv/versions/3.11.7/bin/python3.11" python3; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PY=$(command -v "$c"); break
    fi
  done
fi
[ -n "$PY" ] || { echo "setup: Python 3.11 is required (bpy 5.0.1 is built only for 3.11)" >&2; exit 1; }

stamp="$VENV/.facecore-setup"
want=$(cat pyproject.toml $(ls setup.py 2>/dev/null) scripts/setup.sh scripts/requirements-dev.txt | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && "$VENV/bin/python" -c "import facecore" 2>/dev/null; then
  exit 0
fi

if [ ! -x "$VENV/bin/python" ]; then
  if ! "$PY" -m venv "$VENV"; then
    # Debian's python3 needs the pythonX.Y-venv package for ensurepip.
    rm -rf "$VENV"
    if command -v apt-get >/dev/null 2>&1; then
      if [ "$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi
      echo "setup: installing python3.11-venv (needed to create $VENV)"
      $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3.11-venv
      "$PY" -m venv "$VENV"
    else
      echo "setup: '$PY -m venv' failed; install Python 3.11 with its venv module" >&2; exit 1
    fi
  fi
fi
# pip prints one warning per package for local index folders this machine may lack; hide those.
pip() { "$VENV/bin/python" -m pip "$@" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2); }
# setuptools>=77 for the SPDX licence string; <82 keeps pkg_resources, which
# face_recognition_models (reference model files for tests/benchmarks) imports.
pip install -q 'pip>=23' 'setuptools>=77,<82' wheel
echo "setup: installing facecore and the pinned test/Blender environment into $VENV (first run: a few minutes)"
pip install -q -r scripts/requirements-dev.txt
pip install -q --no-deps --no-build-isolation -e .
echo "$want" > "$stamp"
echo "setup: done ($("$VENV/bin/python" -c 'import numpy, cv2; print("numpy", numpy.__version__, "opencv", cv2.__version__)'))"

"""Where facecore keeps files it derives or downloads.

``cache_dir()`` is ``$FACECORE_CACHE`` if set, else ``$XDG_CACHE_HOME/facecore`` (default
``~/.cache/facecore``). Sub-folders are created on demand. Nothing here is needed at run time that
cannot be rebuilt: deleting the cache only costs time.
"""

from __future__ import annotations

import os
import hashlib
from pathlib import Path

PACKAGE_DATA = Path(__file__).resolve().parent / "data"


def cache_dir(*parts: str) -> Path:
    """Return (and create) ``cache_dir()/parts...``."""
    root = os.environ.get("FACECORE_CACHE")
    if root:
        base = Path(root).expanduser()
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "facecore"
    path = base.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


def read_package_npz(path: str | Path, missing: str) -> dict:
    """All arrays of a package-data ``.npz`` at ``path``, made read-only (callers cache and share them).

    ``missing`` is the sentence of the FileNotFoundError raised (after the path) when the file is absent,
    e.g. how to build it.
    """
    import numpy as np

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: {missing}")
    with np.load(p, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    for a in data.values():
        a.setflags(write=False)
    return data


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()

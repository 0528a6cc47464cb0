"""Where facecore keeps files it derives or downloads.

``cache_dir()`` is ``$FACECORE_CACHE`` if set, else ``$XDG_CACHE_HOME/facecore`` (default
``~/.cache/facecore``). Sub-folders are created on demand. Nothing here is needed at run time that
cannot be rebuilt: deleting the cache only costs time.
"""

from __future__ import annotations

import os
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

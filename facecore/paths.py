"""Where facecore keeps files it derives or downloads, and how every output file is written.

``cache_dir()`` is ``$FACECORE_CACHE`` if set, else ``$XDG_CACHE_HOME/facecore`` (default
``~/.cache/facecore``). Sub-folders are created on demand. Nothing here is needed at run time that
cannot be rebuilt: deleting the cache only costs time.

Outputs: every writer goes through ``atomic_output(path)`` (or ``atomic_write``): the data is written
to a temporary file beside ``path`` (same folder, same suffix, so format-by-extension writers such as
OpenCV and Blender keep working) and renamed onto ``path`` with ``os.replace`` only when writing
succeeded; on any error the temporary file is removed and an existing ``path`` is left as it was.
``check_outputs(outputs, inputs)`` refuses, before any work, an output that is one of the inputs (same
resolved path or the same file through another name), two outputs on one path, an output that is a
folder and an output whose parent is a file. Errors are ``OutputError`` naming the path.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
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


class OutputError(ValueError):
    """An output path that cannot or must not be written (it is an input, a folder, ...); names the path."""


def same_path(a, b) -> bool:
    """True when ``a`` and ``b`` name the same file: the same existing file (``os.path.samefile``: links,
    ``./x`` vs ``x``, hard links) or, when either does not exist, the same resolved path."""
    a, b = Path(a).expanduser(), Path(b).expanduser()
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve(strict=False) == b.resolve(strict=False)


def is_inside(path, folder) -> bool:
    """True when ``path`` is ``folder`` or lies anywhere below it (resolved paths)."""
    p, f = Path(path).expanduser().resolve(strict=False), Path(folder).expanduser().resolve(strict=False)
    return p == f or f in p.parents


def check_output(path, label: str = "output") -> Path:
    """``path`` as a Path when it can be written as a file: not an existing folder, not ending in a
    separator, no parent that is a file. Raises ``OutputError`` naming it."""
    text = os.fspath(path)
    p = Path(text).expanduser()
    if text.endswith(("/", os.sep)) or p.is_dir():
        raise OutputError(f"{text}: {label} is a folder; give a file name")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{text}: {label} cannot be written: {parent} is a file, not a folder")
            break
    return p


def check_outputs(outputs: dict, inputs: dict | None = None) -> None:
    """Refuse outputs that would overwrite an input or each other (see the module docstring).

    ``outputs`` / ``inputs``: label (e.g. ``"-o"``, ``"--avatar"``) -> path; None values are skipped.
    Raises ``OutputError`` with a one-line message naming the path and both labels."""
    outs = [(k, v) for k, v in outputs.items() if v is not None]
    ins = [(k, v) for k, v in (inputs or {}).items() if v is not None]
    for label, o in outs:
        check_output(o, label)
        for ilabel, i in ins:
            if same_path(o, i):
                raise OutputError(f"{o}: {label} would overwrite {ilabel}; choose another path")
    for j, (label, o) in enumerate(outs):
        for label2, o2 in outs[j + 1:]:
            if same_path(o, o2):
                raise OutputError(f"{o}: {label} and {label2} are the same file")


def temp_path_for(path) -> Path:
    """A fresh temporary path beside ``path`` with the same suffix (``.NAME.<random>.part<suffix>``)."""
    p = Path(path)
    return p.with_name(f".{p.stem}.{os.getpid()}-{secrets.token_hex(4)}.part{p.suffix}")


@contextlib.contextmanager
def atomic_output(path):
    """Context manager yielding a temporary path to write instead of ``path``; on a normal exit it is
    renamed onto ``path`` (``os.replace``, atomic on one file system), on an exception (or when the writer
    made no file) it is removed and ``path`` is untouched::

        with atomic_output("take.mp4") as tmp:
            write_video(tmp)
    """
    p = check_output(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(p)
    try:
        yield tmp
        if not tmp.exists():
            raise OutputError(f"{p}: nothing was written")
        os.replace(tmp, p)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def atomic_write(path, data: str | bytes, encoding: str = "utf-8") -> Path:
    """Write ``data`` (text encoded with ``encoding``, or bytes) to ``path`` through ``atomic_output``.
    A text that cannot be encoded raises before anything is written. Returns ``path`` as a Path."""
    p = Path(path)
    raw = data if isinstance(data, bytes) else data.encode(encoding)
    with atomic_output(p) as tmp:
        with open(tmp, "wb") as f:
            f.write(raw)
    return p

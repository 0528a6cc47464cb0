"""Console hygiene for the headless commands (no bpy needed)."""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def _silenced(stream):
    """Point the file descriptor behind ``stream`` at /dev/null for the duration (C-level prints included);
    a no-op when the stream has no file descriptor. Python exceptions still propagate."""
    try:
        fd = stream.fileno()
    except (AttributeError, ValueError, OSError):
        yield
        return
    stream.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        stream.flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def quiet_stdout():
    """Silence Blender's C-level prints ("Info: Saved as ...", "Read blend: ...") on stdout, so the
    commands' own output (e.g. ``--json``) stays clean."""
    return _silenced(sys.stdout)


def quiet_stderr():
    """Silence C-level stderr (Workbench's headless "EGL Error ... EGL_BAD_MATCH" lines, which do not
    affect the render)."""
    return _silenced(sys.stderr)

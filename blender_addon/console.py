"""Console hygiene for the headless commands (no bpy needed)."""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def quiet_stdout():
    """Silence Blender's C-level prints ("Info: Saved as ...", "Read blend: ...") on stdout, so the
    commands' own output (e.g. ``--json``) stays clean. A no-op when stdout has no file descriptor."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


@contextlib.contextmanager
def quiet_stderr():
    """Silence C-level stderr (Workbench's headless "EGL Error ... EGL_BAD_MATCH" lines, which do not
    affect the render). Python exceptions still propagate; a no-op when stderr has no descriptor."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, ValueError, OSError):
        yield
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)

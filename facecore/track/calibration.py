"""Calibrated inner-landmark correspondences (iBUG 17..67) for the tracking mesh.

``facecore/data/landmark_calibration.npz`` (built by ``fdt/calibrate_landmarks.py`` from renders of the head
model at known poses) re-places each inner landmark on the tracking-resolution mesh where the 68-point
predictor puts it, instead of the anatomical convention of the model's landmark table (brows on the brow
ridge, ...). The difference is a systematic pose bias otherwise (demo clip: +4 deg pitch).

Surface points are head-frame barycentric blends of mesh vertices (mm, MPEG-4 head frame).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .deformable import DeformableModel, SurfacePoints

PATH = Path(__file__).resolve().parent.parent / "data" / "landmark_calibration.npz"


@lru_cache(maxsize=4)
def _load(path: str):
    with np.load(path) as d:
        return (np.asarray(d["rows"], np.int64), np.asarray(d["tri"], np.int64), np.asarray(d["bary"], float),
                int(d["n_vertices"]))


def inner_landmarks(model: DeformableModel, calibrated: bool = True, path: str | Path | None = None) -> SurfacePoints:
    """SurfacePoints of landmarks 17..67 on ``model``: the calibrated ones when the calibration file exists and
    was built for a mesh with the model's vertex count, else the model's own table."""
    table = SurfacePoints(model.lm_tri[17:], model.lm_bary[17:])
    p = Path(path) if path is not None else PATH
    if not calibrated or not p.exists():
        return table
    rows, tri, bary, nv = _load(str(p))
    if nv != model.n_vertices or not np.array_equal(rows, np.arange(17, 68)):
        if path is not None:
            raise ValueError(f"{p}: landmark calibration for {nv} vertices / rows {rows.min()}..{rows.max()}, "
                             f"the model has {model.n_vertices} vertices")
        return table
    return SurfacePoints(tri, bary)

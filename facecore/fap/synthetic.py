"""A synthetic, FDT-shaped face deformation table with known ground truth.

It ships with the library, not with the tests' ground truth (``groundtruth/``), because the run time uses it:
``facecore avatar --synthetic`` and the demo avatar when the real head model is unavailable build their stand-in
head from it (``facecore.retarget.avatar_spec.synthetic_sources``). The FAP tests and ``bench/bench_fap.py`` use
it as ground truth.

It mimics what ``facecore.fdt.load()`` provides, with the same shapes and units, on a flat grid of
vertices around a face-sized region in the MPEG-4 head frame (mm; +x = face's left, +y = up, +z =
forward): for each observable FAP a smooth Gaussian bump centred on its feature point, moving along
the FAP's positive direction by ``FAPU0/1024`` mm per FAP unit at the FP. Inner and outer lip FPs lie
4-6 mm apart and open_jaw moves the whole chin, so the basis has the near-collinearities of a real
face table. Nothing here is fitted to data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facecore.fap import table

# Approximate feature-point positions (mm, head frame) of an average adult face.
FP_POS = {
    "2.1": (0, -75, 5), "2.2": (0, -42, 12), "2.3": (0, -44, 12), "2.4": (22, -43, 5), "2.5": (-22, -43, 5),
    "2.6": (11, -42, 10), "2.7": (-11, -42, 10), "2.8": (11, -44, 10), "2.9": (-11, -44, 10),
    "2.10": (0, -62, 12),
    "3.1": (32, 3, 0), "3.2": (-32, 3, 0), "3.3": (32, -7, 0), "3.4": (-32, -7, 0),
    "4.1": (15, 15, 2), "4.2": (-15, 15, 2), "4.3": (32, 20, 0), "4.4": (-32, 20, 0),
    "4.5": (48, 15, -8), "4.6": (-48, 15, -8),
    "5.1": (45, -30, -5), "5.2": (-45, -30, -5), "5.3": (40, -12, 0), "5.4": (-40, -12, 0),
    "8.1": (0, -37, 15), "8.2": (0, -50, 14), "8.3": (26, -43, 4), "8.4": (-26, -43, 4),
    "8.5": (13, -37, 13), "8.6": (-13, -37, 13), "8.7": (13, -49, 12), "8.8": (-13, -49, 12),
    "9.1": (15, -22, 5), "9.2": (-15, -22, 5), "9.3": (0, -18, 25),
    "3.5": (32, -2, 0), "3.6": (-32, -2, 0), "9.15": (0, -28, 12),
}
# Observable FAPs of the synthetic table: everything that displaces a surface FP listed above.
_UPPER = {"2.2", "2.6", "2.7", "8.1", "8.5", "8.6", "3.1", "3.2"}
_LOWER = {"2.3", "2.8", "2.9", "8.2", "8.7", "8.8", "3.3", "3.4"}
FAP_IDS = tuple(list(range(3, 23)) + list(range(31, 43)) + list(range(51, 65)))


def _range(num: int) -> tuple[float, float]:
    f = table.info(num)
    if num in (19, 20):
        return (-300.0, 1024.0)
    if num in (21, 22):
        return (-200.0, 500.0)
    if num == 3:
        return (0.0, 1024.0)
    if not f.bidirectional:
        return (0.0, 600.0)
    return (-500.0, 500.0)


@dataclass
class SyntheticFDT:
    """Same fields as the real FDT: ``fap_ids`` (n,), ``names``, ``units``, ``ranges`` (n, 2) FAP units,
    ``basis`` (n, V, 3) mm per one FAP unit on ``mean`` (V, 3) mm, ``fapu0`` {name: mm}."""

    fap_ids: np.ndarray
    names: list
    units: list
    directions: list
    ranges: np.ndarray
    basis: np.ndarray
    mean: np.ndarray
    fapu0: dict

    fp_index: dict = None  # FP name -> vertex index on the grid

    def fapu(self, shape=None) -> dict:
        """FAPU0 distances (mm) measured on ``shape`` (V, 3) with the standard feature points."""
        return measure_fapu0(self.mean if shape is None else shape, self.fp_index)


def measure_fapu0(shape: np.ndarray, fp_index: dict) -> dict:
    """The five FAPU0 distances (mm) on ``shape`` from FP vertices (definitions: facecore.fdt.fapu_from_points)."""
    from facecore.fdt import fapu_from_points

    out = fapu_from_points({k: np.asarray(shape)[i] for k, i in fp_index.items()})
    return {k: v for k, v in out.items() if k != "AU"}


def make_fdt(spacing_mm: float = 3.0, fap_ids=FAP_IDS) -> SyntheticFDT:
    """Build the synthetic table (about 2 000 vertices at 3 mm spacing)."""
    xs = np.arange(-70.0, 70.0 + 1e-9, spacing_mm)
    ys = np.arange(-90.0, 40.0 + 1e-9, spacing_mm)
    gx, gy = np.meshgrid(xs, ys)
    mean = np.column_stack([gx.ravel(), gy.ravel(), 10.0 - 0.004 * gx.ravel() ** 2])
    fp_index = {k: int(np.argmin(((mean[:, :2] - np.asarray(v[:2], float)) ** 2).sum(axis=1)))
                for k, v in FP_POS.items()}
    fapu0 = measure_fapu0(mean, fp_index)
    basis = np.zeros((len(fap_ids), len(mean), 3))
    names, units, dirs, ranges = [], [], [], []
    for i, num in enumerate(fap_ids):
        f = table.info(num)
        fp = f.fp if f.fp in FP_POS else None
        if fp is None:
            raise ValueError(f"synthetic FDT has no position for FAP {num} ({f.name})")
        centre = np.asarray(FP_POS[fp], dtype=float)
        sigma = 25.0 if num in (3, 14, 15) else (4.0 if f.group == 3 else 7.0)
        r2 = ((mean[:, :2] - centre[:2]) ** 2).sum(axis=1)
        fall = np.exp(-0.5 * r2 / sigma ** 2)
        # Lips and eyelids are two surfaces: an upper-lip/lid FP moves only the vertices above the
        # mouth/eye line, a lower one only those below (as on a real mesh with an open mouth slit).
        if fp in _UPPER or fp in _LOWER:
            line = -43.0 if fp[0] in "28" else -2.0
            side = 1.0 if fp in _UPPER else -1.0
            fall = fall / (1.0 + np.exp(-side * (mean[:, 1] - line) / 0.5))
        vec = table.direction_vector(num)
        if vec is None:
            vec = (0.0, 1.0, 0.0)
        mm_per_unit = fapu0[f.fapu0] / table.FAPU_DIVISOR
        basis[i] = fall[:, None] * np.asarray(vec)[None, :] * mm_per_unit
        names.append(f.name)
        units.append(f.unit)
        dirs.append(f.direction)
        ranges.append(_range(num))
    return SyntheticFDT(fap_ids=np.asarray(fap_ids), names=names, units=units, directions=dirs,
                        ranges=np.asarray(ranges, dtype=float), basis=basis, mean=mean, fapu0=fapu0,
                        fp_index=fp_index)


@dataclass
class SyntheticModel:
    """A head-model-shaped object on the synthetic grid with known FAP content per expression unit.

    ``exp_basis[j] = sum_k exp_faps[j, k] * fdt.basis[k]`` (+ ``leak`` mm of out-of-span noise), so an
    expression vector ``e`` has ground-truth FAPs ``e @ exp_faps`` (in the mean head's FAP units).
    ``id_basis``: 0 = widen the face (x scaled by 1 % per unit), 1 = lengthen it (y, 1 % per unit).
    """

    mean: np.ndarray
    id_basis: np.ndarray
    exp_basis: np.ndarray
    exp_names: tuple
    exp_faps: np.ndarray
    fp_index: dict

    def shape(self, a_id=None, a_exp=None) -> np.ndarray:
        s = self.mean.copy()
        if a_id is not None:
            s += np.tensordot(np.asarray(a_id, float), self.id_basis[: len(a_id)], axes=1)
        if a_exp is not None:
            s += np.tensordot(np.asarray(a_exp, float), self.exp_basis[: len(a_exp)], axes=1)
        return s

    def fp_positions(self, shape=None, names=None):
        s = self.mean if shape is None else shape
        return np.asarray([s[self.fp_index[n]] for n in names])


def make_model(fdt: SyntheticFDT, n_exp: int = 12, leak: float = 0.0, seed: int = 0) -> SyntheticModel:
    """Expression units with sparse known FAP content (within half the FAP ranges)."""
    rng = np.random.default_rng(seed)
    n = len(fdt.fap_ids)
    span = fdt.ranges[:, 1] - fdt.ranges[:, 0]
    faps = np.zeros((n_exp, n))
    for j in range(n_exp):
        ks = rng.choice(n, size=4, replace=False)
        lo, hi = fdt.ranges[ks, 0], fdt.ranges[ks, 1]
        faps[j, ks] = rng.uniform(np.maximum(lo, -0.5 * span[ks]) * 0.5, 0.5 * hi)
    exp_basis = np.tensordot(faps, fdt.basis, axes=1) + rng.normal(0, leak, (n_exp,) + fdt.mean.shape)
    m = fdt.mean
    id_basis = np.zeros((2,) + m.shape)
    id_basis[0, :, 0] = 0.01 * m[:, 0]
    id_basis[1, :, 1] = 0.01 * m[:, 1]
    return SyntheticModel(mean=m.copy(), id_basis=id_basis, exp_basis=exp_basis,
                          exp_names=tuple(f"unit{j}" for j in range(n_exp)), exp_faps=faps,
                          fp_index=dict(fdt.fp_index))

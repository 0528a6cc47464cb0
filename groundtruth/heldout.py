"""Test performers made of identity targets HELD OUT of the model's identity basis (issue 5).

The tracker's acceptance test renders clips of the MakeHuman head "using identity targets that were held out of
the tracker's identity basis, so the test is not the model fitting itself". ``fdt.build_model`` leaves the targets
``HELDOUT_TARGETS`` (35 local sliders spread over head shape, nose, mouth, chin/jaw, cheeks, eyes, brows/forehead
and 3 adult macros) out of the identity PCA; this module builds random performers from those targets only::

    from groundtruth.heldout import heldout_identity, heldout_residual_mm
    V = heldout_identity(201)            # (3260, 3) float64, mm, MPEG-4 head frame, order of model.load().mean
    heldout_residual_mm(V)               # RMS mm the identity basis cannot explain (least squares)
    H = heldout_helpers(201)             # {"eye_l": (n,3), ...}: eyeballs, teeth, tongue, lashes moved alike

Construction (the build's own, see ``fdt.build_model.Builder.identity``): each held-out target is read from the
pinned ``anny==0.6.2`` wheel (``fdt.source``, downloaded and sha256-checked once, cached), restricted to the head,
converted to mm and similarity-normalised onto the mean head (Umeyama), exactly as the build normalises the
targets it keeps. The build's prior covariance is ``0.5 * sum_i tau_i^2 (d_i d_i^T + M d_i (M d_i)^T)`` (each
field and its mirror image ``M d_i``), so a sample of it is::

    V = mean + sum_i (w_i d_i + w'_i M d_i) / sqrt(2),    w_i, w'_i ~ N(0, (scale * tau_i)^2), clipped to [-1, 1]

(the clip is MakeHuman's slider range; it is almost never active). ``tau`` = ``TAU_MACRO`` = 0.12 for the macros,
as in the build, but ``PERFORMER_TAU_LOCAL`` = 0.3 for the local sliders instead of the build's 0.07: the build's
0.07 spreads the local prior over 252 sliders, and 35 held-out sliders at 0.07 leave a performer too close to what
the basis explains to test anything; 0.3 is a compromise between that and full slider values, documented with its
figures in ``groundtruth/README.md`` [D] (``python -m groundtruth.heldout SEEDS`` prints each performer's offset
from the mean head and residual outside the basis). ``scale`` multiplies all taus;
``heldout_identity(seed, scale=0.07 / 0.3)`` is *not* the build's prior either, because the macros are scaled too.

Results are cached in ``facecore.paths.cache_dir("heldout")``: the normalised fields (one file) and each
performer (``identity-<seed>-<scale>-<key>.npz``), keyed by the wheel's sha256, the held-out names, the taus and
``VERSION``. The random stream is ``numpy.random.default_rng(seed)``: ``w`` then ``w'``, in ``HELDOUT_TARGETS``
order.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from fdt.build_model import HELDOUT_MACRO, HELDOUT_TARGETS, TAU_MACRO, mirror_field

VERSION = 2  # 2: helpers
PERFORMER_TAU_LOCAL = 0.3  # prior std of a held-out local slider in a test performer (see the module docstring)
PERFORMER_TAU_MACRO = TAU_MACRO  # as the build
SLIDER_LIMIT = 1.0  # MakeHuman slider range [-1, 1]


def performer_tau(name: str) -> float:
    return PERFORMER_TAU_MACRO if name in HELDOUT_MACRO else PERFORMER_TAU_LOCAL


def _key() -> str:
    from fdt.source import WHEEL_SHA256

    doc = {"wheel": WHEEL_SHA256, "targets": list(HELDOUT_TARGETS), "tau_local": PERFORMER_TAU_LOCAL,
           "tau_macro": PERFORMER_TAU_MACRO, "limit": SLIDER_LIMIT, "version": VERSION}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def _cache_dir() -> Path:
    from facecore.paths import cache_dir

    return cache_dir("heldout")


def _save(path: Path, **arrays) -> None:
    """Write atomically (other processes may read the cache at the same time)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    os.replace(tmp, path)


HELPER_PAIRS = {"eye_l": "eye_r", "eye_r": "eye_l", "eyelashes_l": "eyelashes_r", "eyelashes_r": "eyelashes_l"}


def _compute_fields() -> dict[str, np.ndarray]:
    from fdt.build_model import (Builder, MACRO_DIR, identity_members, normalised_identity_field, target_name,
                                 umeyama)
    from fdt.source import Source, SourceError, fetch_wheel

    src = Source(fetch_wheel())
    b = Builder(src, log=lambda *a, **k: None)
    b.head_region()
    b.helpers()
    by_name = {target_name(m): m for m in identity_members(src)}
    fields, helper_fields = [], {k: [] for k in b.helper}
    for name in HELDOUT_TARGETS:
        member = by_name.get(name)
        if member is None or member.startswith(MACRO_DIR) != (name in HELDOUT_MACRO):
            raise SourceError(f"held-out target {name!r} not found in the source")
        d = normalised_identity_field(src, member, b.N, b.hv, b.mean)
        if d is None:
            raise SourceError(f"held-out target {name!r} is negligible on the head")
        fields.append(d)
        # the helpers (eyeballs, teeth, tongue, lashes) move with the target too; the head's similarity applies
        dense = src.dense_target(member, b.N) * 100.0
        sc, R, t = umeyama(b.mean + dense[b.hv], b.mean)  # the same transform normalised_identity_field removed
        for k, (gv, pos, _) in b.helper.items():
            helper_fields[k].append(sc * (pos + dense[gv]) @ R.T + t - pos)
    F = np.array(fields)
    out = {"names": np.array(HELDOUT_TARGETS), "fields": F,
           "mirrored": np.array([mirror_field(d, b.mirror) for d in F]),
           "mean": b.mean, "source_vertex": b.hv.astype(np.int64)}
    for k, (gv, pos, _) in b.helper.items():
        other = HELPER_PAIRS.get(k, k)
        opos = b.helper[other][1]
        idx = np.argmin(np.linalg.norm((pos * [-1, 1, 1])[:, None] - opos[None], axis=2), axis=1)
        Hf = np.array(helper_fields[other])[:, idx]  # the mirror image of the partner helper's field
        Hf[..., 0] *= -1
        out[f"helper_{k}_mean"] = pos
        out[f"helper_{k}_fields"] = np.array(helper_fields[k])
        out[f"helper_{k}_mirrored"] = Hf
    return out


@lru_cache(maxsize=1)
def heldout_fields() -> dict[str, np.ndarray]:
    """The held-out targets, normalised as in the build: ``names`` (n,), ``fields`` and ``mirrored`` (n,V,3) mm,
    ``mean`` (V,3) the build's float64 mean head, ``source_vertex`` (V,) hm08 vertex ids. Cached on disk."""
    path = _cache_dir() / f"fields-{_key()}.npz"
    if path.exists():
        try:
            with np.load(path) as z:
                data = {k: z[k] for k in z.files}
            if [str(n) for n in data["names"]] == list(HELDOUT_TARGETS):
                return data
        except (OSError, ValueError, KeyError):  # a damaged cache file is rebuilt
            pass
    data = _compute_fields()
    _save(path, **data)
    return data


def heldout_weights(seed: int, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The slider weights ``(w, w')`` (n,) each of performer ``seed`` (``w'`` multiplies the mirror images)."""
    tau = np.array([performer_tau(n) for n in HELDOUT_TARGETS]) * float(scale)
    rng = np.random.default_rng(int(seed))
    w = rng.standard_normal((2, len(tau))) * tau
    w = np.clip(w, -SLIDER_LIMIT, SLIDER_LIMIT)
    return w[0], w[1]


def _performer(seed: int, scale: float) -> dict[str, np.ndarray]:
    path = _cache_dir() / f"identity-{int(seed)}-{float(scale):g}-{_key()}.npz"
    if path.exists():
        try:
            with np.load(path) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError):
            pass
    data = heldout_fields()
    w, wm = heldout_weights(seed, scale)

    def combine(mean, F, Fm):
        return mean + (np.tensordot(w, F, axes=1) + np.tensordot(wm, Fm, axes=1)) / np.sqrt(2.0)

    out = {"vertices": combine(data["mean"], data["fields"], data["mirrored"]), "weights": w,
           "weights_mirrored": wm, "names": np.array(HELDOUT_TARGETS)}
    for k in [n[len("helper_"):-len("_mean")] for n in data if n.startswith("helper_") and n.endswith("_mean")]:
        out[f"helper_{k}"] = combine(data[f"helper_{k}_mean"], data[f"helper_{k}_fields"],
                                     data[f"helper_{k}_mirrored"])
    _save(path, **out)
    return out


def heldout_identity(seed: int, scale: float = 1.0) -> np.ndarray:
    """The FULL-resolution neutral head (V,3) float64 mm (MPEG-4 head frame, vertex order of
    ``facecore.model.load().mean``) of random performer ``seed`` made of the held-out identity targets only."""
    return np.array(_performer(seed, scale)["vertices"], dtype=np.float64)


def heldout_helpers(seed: int, scale: float = 1.0) -> dict[str, np.ndarray]:
    """The helper meshes of the same performer: name (as ``facecore.model.load().helpers``: eye_l, eye_r,
    teeth_upper, teeth_lower, tongue, eyelashes_l, eyelashes_r) -> (n,3) float64 mm, vertex order of
    ``model.helpers[name][0]`` (triangles unchanged). The held-out targets move them too (e.g. eye-scale moves
    the eyeballs with the lids); render these instead of the mean head's helpers."""
    p = _performer(seed, scale)
    return {k[len("helper_"):]: np.array(v, dtype=np.float64) for k, v in p.items() if k.startswith("helper_")}


def heldout_residual_mm(V: np.ndarray, *, expression: bool = False, vertices=None, model=None) -> float:
    """How much of the shape ``V`` (V,3) mm the model's identity basis can NOT explain: the per-vertex RMS (mm) of
    ``V - mean`` after its least-squares projection onto the span of ``id_basis`` (unbounded coefficients, no
    prior: a lower bound of what a tracker must leave unexplained). ``expression=True`` also lets the expression
    units absorb what they can (unbounded, so again a lower bound). ``vertices``: fit and measure on these
    vertex ids only (e.g. the face without scalp/neck: ``np.setdiff1d(arange(V), model.artificial_contour)``)."""
    if model is None:
        from facecore import model as hm

        model = hm.load()
    D = np.asarray(V, dtype=np.float64) - np.asarray(model.mean, dtype=np.float64)
    bases = [np.asarray(model.id_basis, dtype=np.float64)]
    if expression:
        bases.append(np.asarray(model.exp_basis, dtype=np.float64))
    B = np.concatenate(bases)
    if vertices is not None:
        vertices = np.asarray(vertices, dtype=np.int64)
        D, B = D[vertices], B[:, vertices]
    A = B.reshape(len(B), -1).T
    coef, *_ = np.linalg.lstsq(A, D.reshape(-1), rcond=None)
    r = (D.reshape(-1) - A @ coef).reshape(-1, 3)
    return float(np.sqrt((r ** 2).sum(1).mean()))


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="residual of held-out test performers outside the identity basis")
    ap.add_argument("seeds", nargs="*", type=int, default=[201, 202, 203])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--sheet", type=Path, default=None,
                    help="also write a PNG: the mean head, then each performer, frontal and at 45 deg yaw")
    args = ap.parse_args(argv)
    from facecore import model as hm

    m = hm.load()
    face = np.setdiff1d(np.arange(len(m.mean)), m.artificial_contour)
    for seed in args.seeds:
        V = heldout_identity(seed, args.scale)
        d = np.linalg.norm(V - m.mean, axis=1)
        print(f"seed {seed}: offset from mean RMS {np.sqrt((d ** 2).mean()):.2f} mm (face {np.sqrt((d[face] ** 2).mean()):.2f}, "
              f"p99 {np.percentile(d, 99):.1f}, max {d.max():.1f}); residual outside the identity basis "
              f"{heldout_residual_mm(V, model=m):.2f} mm (face {heldout_residual_mm(V, model=m, vertices=face):.2f}; "
              f"with expression units {heldout_residual_mm(V, model=m, expression=True):.2f})")
    if args.sheet is not None:
        write_sheet(args.sheet, args.seeds, args.scale)
    return 0


def write_sheet(out: Path, seeds, scale: float = 1.0, max_mm: float = 8.0) -> None:
    """Inspection sheet (NumPy rasteriser of fdt/raster.py): columns = the mean head, then the performers; rows =
    frontal, 45 deg yaw, and frontal coloured by the distance from the mean head (white 0 .. red ``max_mm``)."""
    import cv2

    from facecore import model as hm
    from fdt.raster import Camera, render
    from fdt.render_sheet import SKIN

    m = hm.load()
    cols = []
    for label, V in [("mean", m.mean)] + [(f"seed {s}", heldout_identity(s, scale)) for s in seeds]:
        panels = []
        for yaw in (0, 45):
            cam = Camera(size=(300, 300), scale=1.25, centre=(0, -25, 0), yaw=yaw)
            img, _ = render(cam, [(V, m.triangles, SKIN)])
            panels.append(np.ascontiguousarray(img[:, :, ::-1]))
        d = np.linalg.norm(V - m.mean, axis=1)
        level = np.minimum((d[m.triangles].mean(1) / max_mm * 8).astype(int), 7)  # 8 colour bins per triangle
        meshes = [(V, m.triangles[level == k], (255, int(255 * (1 - (k + 0.5) / 8)), int(255 * (1 - (k + 0.5) / 8))))
                  for k in range(8) if np.any(level == k)]
        img, _ = render(Camera(size=(300, 300), scale=1.25, centre=(0, -25, 0), yaw=0), meshes)
        panels.append(np.ascontiguousarray(img[:, :, ::-1]))
        cv2.putText(panels[0], label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(panels[2], f"max {d.max():.1f} mm", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
        cols.append(np.vstack(panels))
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.hstack(cols))


if __name__ == "__main__":
    raise SystemExit(main())

"""Expression transfer onto the user's own head mesh (the thesis' transfer of FAPs to a new face model;
expression cloning). No bpy: the Blender side (``blender_addon.transfer_ops``) only reads and writes meshes.

Stages, one module each:

1. :mod:`.landmarks`: the target's 68 landmarks (target frame), found on a frontal render by facecore's own
   detector + ``ShapePredictor`` and back-projected onto the surface, or read from a JSON of 68 3D points;
2. :mod:`.register`: similarity + identity fit of ``facecore.model`` to those landmarks, then non-rigid ICP;
3. :mod:`.fapu`: the target's FAP units on the registered shape;
4. :mod:`.deform`: the FDT's FAP fields and the ARKit units carried onto the target's vertices in local frames;
5. :mod:`.keys`: FAP- and ARKit-named keys with the demo avatar's ranges, and the coverage report.

>>> from facecore import transfer
>>> res = transfer.transfer(V, T, landmarks_3d)   # V (n,3) any unit/axes, T (m,3), landmarks (68,3) same frame
>>> res.keys.names, res.keys.offsets              # (K,n,3) displacements at key value 1.0, target frame/unit
>>> res.report()                                   # JSON-ready: keys, residuals (mm), unit, FAPU
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import deform, fapu, keys, register

__all__ = ["TransferResult", "transfer", "deform", "fapu", "keys", "register"]


@dataclass
class TransferResult:
    reg: register.Registration
    corr: deform.Correspondence
    fapu: dict
    keys: keys.KeySet
    surface_residual_mm: np.ndarray  # target vertices near the head: distance to the registered surface
    model_tri: np.ndarray | None = None  # (m,) each target triangle's model triangle (deform.FieldTransfer.model_tri)

    def report(self) -> dict:
        r = self.reg.landmark_residual_mm
        ok = np.isfinite(r)
        main = ok & (self.reg.weights >= 0.5)  # the landmarks the fit trusts (not the jaw line, brows, inner lip)
        moving = self.corr.weight > 0
        return {
            "keys": list(self.keys.names),
            "n_fap_keys": sum(k == "fap" for k in self.keys.kinds),
            "n_arkit_keys": sum(k == "arkit" for k in self.keys.kinds),
            "fap_ranges": {str(k): list(v) for k, v in self.keys.fap_ranges.items()},
            "key_basis": self.keys.basis.name if self.keys.basis is not None else None,
            "landmark_residual_mm": {"rms": float(np.sqrt(np.mean(r[ok] ** 2))), "max": float(r[ok].max()),
                                     "rms_trusted": float(np.sqrt(np.mean(r[main] ** 2))) if main.any() else None,
                                     "trusted": [int(i) for i in np.nonzero(main)[0]],
                                     "per_landmark": [None if not np.isfinite(x) else round(float(x), 3) for x in r]},
            "surface_residual_mm": {"rms": float(np.sqrt(np.mean(self.surface_residual_mm ** 2))),
                                    "p95": float(np.percentile(self.surface_residual_mm, 95))}
            if len(self.surface_residual_mm) else None,
            "similarity_scale": self.reg.s,
            "unit": self.reg.unit,
            "facing": {"forward": [round(float(x), 4) for x in self.reg.facing[0]],
                       "up": [round(float(x), 4) for x in self.reg.facing[1]]},
            "fapu0_target_unit": self.fapu["fapu0_target"],
            "fapu0_model_mm": self.fapu["fapu0_mm"],
            # the keys that still turn target triangles over where the FDT's field does not (deform.FoldRepair)
            "folds_beyond_source": dict(self.keys.folds_left),
            "vertices": int(len(self.corr.weight)),
            "vertices_moving": int(moving.sum()),
            "notes": list(self.reg.notes),
        }


def transfer(target_V, target_tris, target_lm, model=None, fdt=None, detected: bool = False) -> TransferResult:
    """Register, measure, transfer and build the keys for the target mesh ``(target_V (n,3), target_tris (m,3))``
    with 68 landmarks ``target_lm`` (68,3, NaN rows = unknown) in the target's frame and unit; ``detected``: they
    come from :func:`facecore.transfer.landmarks.detect` (then weighted by ``DETECTED_WEIGHTS``, see
    :func:`facecore.transfer.register.register`)."""
    from facecore import fdt as _fdt
    from facecore import model as _model

    model = model or _model.load()
    fdt = fdt or _fdt.load()
    V = np.asarray(target_V, float)
    if detected:
        from .landmarks import DETECTED_WEIGHTS as weights
    else:
        weights = None
    reg = register.register(model, V, target_lm, weights=weights, detected=detected)
    corr = deform.correspond(model, reg, V, np.asarray(target_tris, np.int64))
    fp = fapu.measure(model, fdt, reg)
    ft = deform.FieldTransfer(model, reg, corr, np.asarray(target_tris, np.int64), deform.SMOOTH_STEPS)
    ks = keys.build(model, fdt, ft, fp, keys.key_ranges(model, fdt))
    near = corr.distance_mm[corr.weight > 0.999]
    return TransferResult(reg=reg, corr=corr, fapu=fp, keys=ks, surface_residual_mm=near,
                          model_tri=getattr(ft, "model_tri", None))

"""FAP trajectories of a rendered clip: the truth (from the ARKit weights the clip was animated with) and the
tracker's (from its expression coefficients), through the same FDT solve (issue 5, "expression/FAP
trajectories correlating > 0.8 with the truth").

The clips are animated with the head model's own ARKit expression units (``facecore_blender`` shape keys
built from ``model.exp_basis``), so a frame's true expression coefficients are the ARKit weights at those
units' indices. Both coefficient vectors go through one ``facecore.fap.estimate.FapEstimator`` (mean-head
FAPUs, neutral = zero expression): ``FAP = solve(P e)``, bounded least squares of the FDT basis, FAP units.

Why FAPs as well as the units: the expression basis has near-collinear units (the two smile units and the
lip stretchers move the mouth corners almost alike), so a symmetric smile may land on either unit while the
mouth-corner FAPs it produces are right.
"""

from __future__ import annotations

import numpy as np

# the FAPs each animated ARKit unit is about (MPEG-4 numbers, facecore.fap.table)
FAPS_OF = {"jawOpen": (3,), "eyeBlinkLeft": (19,), "eyeBlinkRight": (20,),
           "mouthSmileLeft": (53, 59), "mouthSmileRight": (54, 60)}


def _estimator(n_exp: int):
    from facecore import fdt as fdt_mod
    from facecore import model as hm
    from facecore.fap.estimate import FapEstimator
    from facecore.fap.neutral import Neutral, neutral_fapu0

    model, fdt = hm.load(), fdt_mod.load()
    fapu0 = neutral_fapu0(model, model.mean, fdt)
    neutral = Neutral(np.arange(1), "first", np.zeros(n_exp), np.array([1.0, 0, 0, 0]), model.mean, fapu0)
    return FapEstimator(model, fdt, neutral, n_exp), list(model.exp_names)


def trajectories(exp: np.ndarray, names, arkit: dict):
    """``(truth (F, n), tracked (F, n), fap_numbers)`` in FAP units; NaN rows where the tracker gave none."""
    exp = np.asarray(exp, float)
    est, model_names = _estimator(exp.shape[1])
    if list(names) != model_names[:exp.shape[1]]:
        raise ValueError("expression names of the track and the head model differ")
    F = len(exp)
    true_e = np.zeros_like(exp)
    for k, w in arkit.items():
        true_e[:, list(names).index(k)] = np.asarray(w, float)
    truth = np.array([est.solve_frame(true_e[i]) for i in range(F)])
    tracked = np.full_like(truth, np.nan)
    for i in range(F):
        if np.isfinite(exp[i]).all():
            tracked[i] = est.solve_frame(exp[i])
    return truth, tracked, list(est.fap_numbers)


def correlations(exp, names, arkit: dict) -> dict:
    """Pearson r of the tracked vs true trajectory of the FAPs the clip animates (``FAPS_OF``), by FAP name."""
    from facecore.fap import table

    truth, tracked, nums = trajectories(exp, names, arkit)
    out = {}
    for k in arkit:
        for n in FAPS_OF.get(k, ()):
            j = nums.index(n)
            t, e = truth[:, j], tracked[:, j]
            ok = np.isfinite(e)
            if np.std(t[ok]) <= 0:
                continue
            out[table.info(n).name] = float(np.corrcoef(t[ok], e[ok])[0, 1]) if np.std(e[ok]) > 0 else 0.0
    return out

"""Build the FAP -> ARKit-52 mapping table ``fdt/arkit_map.json`` (and its package copy
``facecore/fap/data/arkit_map.json``) from the head model and the FDT.

    .venv/bin/python -m fdt.arkit_build            # rebuild both files (a few seconds)
    .venv/bin/python -m fdt.arkit_build --check    # exit 1 if the committed files are stale

Method (see ``facecore/fap/arkit.py`` for the run-time side): for each of the 52 ARKit expression
units of ``facecore.model`` (displacement at weight 1, mm, mean head) solve the FAPs that best
reproduce it with the FDT basis, using the same bounded least squares as the tracker path
(``facecore.fap.solver.BoxLSQ``, FDT ranges as bounds, default ridge): its FAP *signature*. Keys
whose skin motion is only a side effect of gaze (``eyeLook*``) or that have no skin motion
(``tongueOut``) are instead mapped by explicit rules from the eyeball-rotation FAPs 23-26 and FAP 45
(mpeg4_facts §6.2), with V_full = the end of the FDT range (the table of ``facecore.fdt``).

The model's other expression units (``mh:*``, which the tracker uses too): each gets a FAP signature solved the
same way and an ARKit meaning, its displacement decomposed into the fitted keys' displacements by non-negative
least squares on the FDT support. Those that the keys alone misread (cosine between the keys' reading of the
unit's FAPs and its meaning below MISREAD_COS) go into the table as ``extra_units``, solved with the keys at run
time with the added ridge of EXTRA_RIDGES that reads mixtures of all the model's units best (on a seed of its own).

The script also evaluates the mapping on synthetic mixtures (4 random fitted keys at weights
0.2..1, 0.1 mm noise, FAPs solved from the displacement, weights solved from the FAPs) and records
the per-key RMS weight error in ``evaluation``; it compares with the alternative of fitting the ARKit
shapes to the FAP-implied displacement on the FDT support, which is worse (recorded too); and on mixtures of 4
random units of the whole model (keys and ``mh:*`` units, truth = their ARKit meanings), with and without the extra
units.
Derived data of the CC0 MakeHuman model (see fdt/ATTRIBUTION.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "arkit_map.json"
PACKAGE_OUT = HERE.parent / "facecore" / "fap" / "data" / "arkit_map.json"
SCRIPT_VERSION = 2
RIDGE = 1e-3
# expression units of the head model that are no ARKit key (MakeHuman's "mh:*"): the tracker's weights go into
# them, so their FAP patterns get signatures too, read as ARKit weights through their displacement decomposition
EXTRA_PREFIX = "mh:"
# their added ridge at run time (relative, facecore.fap.arkit): of these, the one whose map reads synthetic mixtures
# of all the model's units best (``unit_mixture_error`` on SELECT_SEED, not the seed the table reports)
EXTRA_RIDGES = (0.0, 0.01, 0.03, 0.1, 0.3)
SELECT_SEED = 1
# an extra unit gets its own signature only when the ARKit keys alone misread it: cosine between their reading of
# it and its meaning (unit at 0.5) below this; each added unknown makes the solve less determined
MISREAD_COS = 0.7
SIGNATURE_WEIGHT = 0.05  # ARKit weight at which a key's FAP signature is solved
# eyeBlink* = 1 where the lids touch: close_t_*_eyelid + close_b_*_eyelid = IRISD0 = 1024 FAP units (the neutral
# lid gap, mpeg4_facts §1.2), not where the model's blink shape ends (its upper lid travels further)
LIDS_TOUCH = {"eyeBlinkLeft": (19, 21), "eyeBlinkRight": (20, 22)}
LIDS_CLOSED = 1024.0
# fitted keys whose FAP signatures (each FAP by its range width) point this nearly opposite are antagonists
# (eyeBlink/eyeWide, mouthSmile/mouthFrown, ...): never both active in a frame (facecore.fap.arkit)
EXCLUSIVE_COS = -0.8
# (ARKit key, FAP, sign): c = clamp(sign * v / V_full, 0, 1); V_full = the FDT range end on that side
RULES = [
    ("eyeLookOutLeft", 23, +1), ("eyeLookInLeft", 23, -1),
    ("eyeLookInRight", 24, +1), ("eyeLookOutRight", 24, -1),
    ("eyeLookDownLeft", 25, +1), ("eyeLookUpLeft", 25, -1),
    ("eyeLookDownRight", 26, +1), ("eyeLookUpRight", 26, -1),
    ("tongueOut", 45, +1),
]


def build(extra_prefix: str = EXTRA_PREFIX, extra_ridge: float | None = None,
          misread_cos: float = MISREAD_COS) -> dict:
    """The table (see the module docstring); ``extra_ridge`` None = chosen from EXTRA_RIDGES."""
    from facecore import fdt as fdtmod
    from facecore import model as hm
    from facecore.fap import arkit
    from facecore.fap.solver import DEFAULT_RIDGE, BoxLSQ

    m = hm.load("full")
    f = fdtmod.load()
    ids = [int(i) for i in f.fap_ids]
    n = len(ids)
    C = np.asarray(f.basis, dtype=np.float64).reshape(n, -1).T
    lo, hi = f.ranges[:, 0], f.ranges[:, 1]
    span = hi - lo
    solver = BoxLSQ(C, lo, hi, ridge=DEFAULT_RIDGE)
    rule_keys = {k for k, _, _ in RULES}
    signatures, residual = {}, {}
    E = {}
    for name in arkit.NAMES:
        d = np.asarray(m.exp_basis[m.exp_index(name)], dtype=np.float64).reshape(-1)
        E[name] = d
        if name in rule_keys:
            continue
        # solved at a small weight, where no FAP meets its range end, and scaled back (the solve is linear
        # inside the box): a frame's FAPs at a range end are censored at run time, not matched to the bound
        a = solver.solve(SIGNATURE_WEIGHT * d, warm=False) / SIGNATURE_WEIGHT
        if name in LIDS_TOUCH:  # weight 1 = lids touching: upper + lower lid closure = one neutral gap (IRISD0)
            up, low = (ids.index(k) for k in LIDS_TOUCH[name])
            a = a * (LIDS_CLOSED / (a[up] + a[low]))
        signatures[name] = [round(float(x), 3) for x in a]
        residual[name] = round(float(np.linalg.norm(C @ a - d) / max(np.linalg.norm(d), 1e-12)), 4)
    blink_scale = {}  # ARKit weight per model-shape weight (eyeBlink*: weight 1 = lids touching)
    for name in LIDS_TOUCH:
        a = solver.solve(SIGNATURE_WEIGHT * E[name], warm=False) / SIGNATURE_WEIGHT
        up, low = (ids.index(k) for k in LIDS_TOUCH[name])
        blink_scale[name] = float((a[up] + a[low]) / LIDS_CLOSED)
    extras = extra_units(m, C, solver, E, [k for k in arkit.NAMES if k in signatures], blink_scale, extra_prefix)
    exclusive = antagonists(signatures, span)
    rules = {}
    for key, fap, sign in RULES:
        r = fdtmod.FAP_TABLE[fap][5]
        rules[key] = {"fap": fap, "sign": sign, "full": float(r[1] if sign > 0 else -r[0])}
    doc = {
        "format": arkit.MAP_FORMAT,
        "version": SCRIPT_VERSION,
        "source": {"model": m.version, "fdt": f.version, "script": "fdt/arkit_build.py"},
        "method": ("FAP signature of each ARKit unit of the head model (bounded least squares on the FDT); "
                   "weights per frame = argmin ||D (A^T w - a)||^2 + ridge, 0 <= w <= 1, D = 1/range width"),
        "names": list(arkit.NAMES),
        "fap_ids": ids,
        "fap_names": [f.names[j] for j in range(n)],
        "fap_span": [float(s) for s in span],
        "fap_range": [[float(a), float(b)] for a, b in zip(lo, hi)],
        "ridge": RIDGE,
        "extra_ridge": extra_ridge or 0.0,
        "signatures": signatures,
        "signature_residual": residual,
        "rules": rules,
        "exclusive": exclusive,
        "left_right": "ARKit Left = the face's anatomical left = MPEG-4 left (verify with a wink test)",
    }
    misread = misreadings(doc, m, ids, solver, extras)
    doc["extra_units"] = {k: u for k, u in extras.items() if misread[k] < misread_cos}
    doc["extra_unit_reading_cos"] = misread
    if extra_ridge is None:
        score = {r: unit_mixture_error({**doc, "extra_ridge": r}, m, solver, E, extras, seed=SELECT_SEED)
                 for r in EXTRA_RIDGES}
        doc["extra_ridge"] = min(EXTRA_RIDGES, key=lambda r: (score[r], r))
    doc["evaluation"] = evaluate(doc, C, lo, hi, E, solver)
    doc["evaluation"].update(unit_mixture_evaluation(doc, m, solver, E, extras))
    return doc


def misreadings(doc, m, ids, solver, extras) -> dict:
    """Per extra unit: the cosine between the fitted keys' weights the ARKit keys alone (``doc`` without extra
    units) read from it (unit at 0.5 -> FAPs -> weights) and its meaning (``arkit`` of ``extras``, at 0.5)."""
    from facecore.fap import arkit

    mapper = arkit.ArkitMapper({k: v for k, v in doc.items() if k != "extra_units"})
    cols = [k - 1 for k in ids]
    out = {}
    for name, u in extras.items():
        d = np.asarray(m.exp_basis[m.exp_index(name)], dtype=np.float64).reshape(-1)
        a = _fitted_weights(mapper, cols, 0.5 * solver.solve(SIGNATURE_WEIGHT * d, warm=False) / SIGNATURE_WEIGHT)
        b = np.array([min(1.0, 0.5 * u["arkit"].get(k, 0.0)) for k in mapper.fitted])
        out[name] = round(float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)), 3)
    return out


def extra_units(m, C, solver, E, keys, blink_scale, prefix: str = EXTRA_PREFIX) -> dict:
    """FAP signature and ARKit meaning of each expression unit of the model whose name starts with ``prefix``.

    Meaning: the unit's displacement (weight 1, mm, mean head) decomposed into the displacements of the fitted
    ARKit ``keys`` by non-negative least squares on the FDT support (the face the FAPs move); solved at
    SIGNATURE_WEIGHT and scaled back like the signatures, eyeBlink* converted to lid-touching weights. The
    signature is solved as the ARKit keys' are."""
    from facecore.fap.solver import BoxLSQ

    support = np.abs(C).reshape(-1, 3, C.shape[1]).max(axis=(1, 2)) > 1e-3 * np.abs(C).max()
    Emat = np.stack([E[k] for k in keys], axis=1)
    dec = BoxLSQ(Emat, np.zeros(len(keys)), np.ones(len(keys)), ridge=RIDGE, vertex_weights=support.astype(float))
    out = {}
    for name in m.exp_names:
        if not prefix or not name.startswith(prefix):
            continue
        d = np.asarray(m.exp_basis[m.exp_index(name)], dtype=np.float64).reshape(-1)
        c = dec.solve(SIGNATURE_WEIGHT * d, warm=False) / SIGNATURE_WEIGHT
        scaled = {k: round(float(x * blink_scale.get(k, 1.0)), 3) for k, x in zip(keys, c)}
        meaning = {k: x for k, x in scaled.items() if x > 0}
        dw = d * np.repeat(support, 3)
        a = solver.solve(SIGNATURE_WEIGHT * d, warm=False) / SIGNATURE_WEIGHT
        out[name] = {
            "signature": [round(float(x), 3) for x in a],
            "arkit": meaning,
            "decomposition_residual": round(float(np.linalg.norm((Emat @ c) * np.repeat(support, 3) - dw)
                                                  / max(np.linalg.norm(dw), 1e-12)), 4),
        }
    return out


def antagonists(signatures: dict, span) -> list:
    """Pairs of keys whose range-normalised FAP signatures have a cosine below EXCLUSIVE_COS (names order)."""
    names = list(signatures)
    A = np.array([signatures[n] for n in names], dtype=np.float64) / np.asarray(span, dtype=np.float64)
    U = A / np.maximum(np.linalg.norm(A, axis=1, keepdims=True), 1e-12)
    cos = U @ U.T
    return [[names[i], names[j]] for i in range(len(names)) for j in range(i + 1, len(names))
            if cos[i, j] < EXCLUSIVE_COS]


def evaluate(doc, C, lo, hi, E, solver, trials: int = 200, seed: int = 0) -> dict:
    from facecore.fap import arkit
    from facecore.fap.solver import BoxLSQ

    mapper = arkit.ArkitMapper(doc)
    keys = mapper.fitted
    rng = np.random.default_rng(seed)
    Emat = np.stack([E[k] for k in keys], axis=1)
    # the alternative: ARKit shapes fitted to the FAP-implied displacement on the FDT support
    support = np.abs(C).reshape(-1, 3, C.shape[1]).max(axis=(1, 2)) > 1e-3 * np.abs(C).max()
    alt = BoxLSQ(Emat, np.zeros(len(keys)), np.ones(len(keys)), ridge=RIDGE,
                 vertex_weights=support.astype(float))
    Q = alt.CtW @ C
    err, err_alt = [], []
    cols = [k - 1 for k in doc["fap_ids"]]
    for _ in range(trials):
        w = np.zeros(len(keys))
        pick = rng.choice(len(keys), size=4, replace=False)
        w[pick] = rng.uniform(0.2, 1.0, 4)
        a = solver.solve(Emat @ w + rng.normal(0, 0.1, C.shape[0]), warm=False)
        err.append(_fitted_weights(mapper, cols, a) - w)
        err_alt.append(alt.solve_rhs(Q @ a, warm=False) - w)
    err, err_alt = np.array(err), np.array(err_alt)
    per_key = np.sqrt(np.mean(err ** 2, axis=0))
    return {
        "protocol": f"{trials} mixtures of 4 random fitted keys, weights U(0.2, 1), 0.1 mm noise, seed {seed}",
        "rms_weight_error": round(float(np.sqrt(np.mean(err ** 2))), 4),
        "rms_weight_error_alternative_displacement_fit": round(float(np.sqrt(np.mean(err_alt ** 2))), 4),
        "per_key_rms": {k: round(float(v), 4) for k, v in zip(keys, per_key)},
    }


def _fitted_weights(mapper, cols, faps) -> np.ndarray:
    """The fitted keys' weights (``mapper.fitted`` order) the map reads from one frame's FAP values ``faps`` at the
    0-based FAP columns ``cols``."""
    from facecore.fap import arkit
    from facecore.fap.clip import N_FAPS

    vals = np.zeros((1, N_FAPS))
    vals[0, cols] = faps
    mask = np.zeros((1, N_FAPS), bool)
    mask[0, cols] = True
    got = mapper.weights(vals, mask)[0]
    return np.array([got[arkit.NAMES.index(k)] for k in mapper.fitted])


def _read(mapper, solver, d, rng, cols) -> np.ndarray:
    """The fitted keys' weights the map reads from displacement ``d`` (mm) plus 0.1 mm noise."""
    return _fitted_weights(mapper, cols, solver.solve(d + rng.normal(0, 0.1, len(d)), warm=False))


def unit_mixture_error(doc, m, solver, E, extras, trials: int = 200, seed: int = 0) -> float:
    """RMS weight error of the map ``doc`` on mixtures of 4 random expression units of the model, drawn from the
    fitted keys and all ``extras`` (whether they have a signature in ``doc`` or not), weights U(0.2, 1), 0.1 mm
    noise. The truth: a key's own weight, an extra unit's ``arkit`` decomposition times its weight, clipped to 1:
    the tracker fits faces with all these units."""
    from facecore.fap import arkit

    mapper = arkit.ArkitMapper(doc)
    keys = mapper.fitted
    pool = keys + list(extras)
    rng = np.random.default_rng(seed)
    cols = [k - 1 for k in doc["fap_ids"]]
    err = []
    for _ in range(trials):
        truth = np.zeros(len(keys))
        d = np.zeros(len(next(iter(E.values()))))
        for p, w in zip(rng.choice(len(pool), size=4, replace=False), rng.uniform(0.2, 1.0, 4)):
            u = pool[p]
            if u in keys:
                d += w * E[u]
                truth[keys.index(u)] += w
            else:
                d += w * np.asarray(m.exp_basis[m.exp_index(u)], dtype=np.float64).reshape(-1)
                for k, x in extras[u]["arkit"].items():
                    truth[keys.index(k)] += w * x
        err.append(_read(mapper, solver, d, rng, cols) - np.minimum(truth, 1.0))
    return round(float(np.sqrt(np.mean(np.array(err) ** 2))), 4)


def unit_mixture_evaluation(doc, m, solver, E, extras, trials: int = 200, seed: int = 0) -> dict:
    """:func:`unit_mixture_error` of the table and of the same table without its extra units."""
    plain = {k: v for k, v in doc.items() if k != "extra_units"}
    return {
        "model_units_protocol": (f"{trials} mixtures of 4 random units of the model (fitted keys and every "
                                 f"'{EXTRA_PREFIX}' unit, truth = its ARKit decomposition), weights U(0.2, 1), "
                                 f"0.1 mm noise, seed {seed}"),
        "model_units_rms_weight_error": unit_mixture_error(doc, m, solver, E, extras, trials, seed),
        "model_units_rms_weight_error_without_extra_units": unit_mixture_error(plain, m, solver, E, extras,
                                                                               trials, seed),
    }


def render(doc: dict) -> str:
    return json.dumps(doc, indent=1, sort_keys=False) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only check that the committed tables are current")
    args = ap.parse_args(argv)
    text = render(build())
    if args.check:
        stale = [p for p in (OUT, PACKAGE_OUT) if not p.is_file() or p.read_text() != text]
        for p in stale:
            print(f"arkit_build: {p} is stale; run python -m fdt.arkit_build", file=sys.stderr)
        return 1 if stale else 0
    for p in (OUT, PACKAGE_OUT):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
        print(f"arkit_build: wrote {p}")
    doc = json.loads(text)
    ev = doc["evaluation"]
    print(f"arkit_build: {len(doc['extra_units'])} extra units, extra ridge {doc['extra_ridge']}; RMS weight error "
          f"{ev['rms_weight_error']} (alternative {ev['rms_weight_error_alternative_displacement_fit']}); on "
          f"mixtures of the model's units {ev['model_units_rms_weight_error']} (without extra units "
          f"{ev['model_units_rms_weight_error_without_extra_units']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

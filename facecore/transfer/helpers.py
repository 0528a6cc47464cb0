"""Separate eye, teeth, tongue and lash objects of the target (stage 4 for the helpers): which of the model's
helpers (``model.helpers``: eye_l, eye_r, teeth_upper, teeth_lower, tongue, eyelashes_l, eyelashes_r) an object
is, and its keys from the FDT's ``helper_basis`` (FAP keys: the lower teeth and tongue ride with the jaw, lashes
with the lids) and the model's ``helper_exp_basis`` (ARKit keys: the eyes rotate with eyeLook*).

A helper field that is a rigid motion of the helper (eyeballs, teeth) is applied to the object as that rigid motion
(Kabsch fit of the helper's vertices before/after), whatever the object's tessellation; any other (tongue, lashes)
is carried by the closest point on the helper mesh moved onto the object's centroid. Frames and units as in
:mod:`.deform`: object vertices in the target's frame, fields in the model frame (mm), output in the target's.
"""

from __future__ import annotations

import numpy as np

from .geometry import ClosestPoint

MATCH_MM = 15.0  # an object's centroid within this of a helper's (model frame) ...
SHAPE_TOL = 0.1  # ... and its shape within this fraction of the helper's size (centred chamfer distance)
RIGID_TOL = 1e-3  # a field is rigid when the Kabsch fit leaves less than this fraction of its largest motion


def _size(P):
    return float(np.linalg.norm(P.max(0) - P.min(0)))


def _chamfer(A, B) -> float:
    """Symmetric mean nearest-neighbour distance between point sets A and B."""
    from scipy.spatial import cKDTree

    return 0.5 * (float(cKDTree(B).query(A)[0].mean()) + float(cKDTree(A).query(B)[0].mean()))


def match(model, reg, objects: dict) -> dict:
    """``{object name: helper name}`` for the objects ``{name: (n,3) target-frame vertices}`` that sit near where a
    model helper sits after the registration (centroids within ``MATCH_MM``) and have its shape (chamfer distance
    with the centroids aligned below ``SHAPE_TOL`` x the helper's size); each helper goes to at most one object,
    the best by shape then place."""
    best = {}
    for oname, V in objects.items():
        P = reg.to_model(V)
        c = P.mean(0)
        for hname, (hv, _) in (getattr(model, "helpers", {}) or {}).items():
            hv = np.asarray(hv, float)
            d = float(np.linalg.norm(c - hv.mean(0)))
            if d > MATCH_MM:
                continue
            ch = _chamfer(P - c, hv - hv.mean(0))
            if ch > SHAPE_TOL * _size(hv):
                continue
            score = ch + 0.1 * d
            if hname not in best or score < best[hname][1]:
                best[hname] = (oname, score)
    out = {}
    for h, (o, sc) in sorted(best.items(), key=lambda kv: kv[1][1]):
        if o not in out:
            out[o] = h
    return out


def _kabsch(A, B):
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((B - cb).T @ (A - ca))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, cb - R @ ca


def carry(model, reg, helper: str, V_obj: np.ndarray, fields: np.ndarray) -> np.ndarray:
    """(K, n_h, 3) model-frame helper fields (mm) -> (K, n, 3) displacements of the object's vertices ``V_obj``
    (target frame) in the target's frame and unit."""
    hv, ht = model.helpers[helper]
    H = np.asarray(hv, float)
    P = reg.to_model(V_obj)
    shift = P.mean(0) - H.mean(0)
    cp = None
    out = np.zeros((len(fields), len(P), 3))
    for k, F in enumerate(np.asarray(fields, float)):
        big = float(np.abs(F).max())
        if big == 0.0:
            continue
        R, t = _kabsch(H + shift, H + shift + F)
        if np.abs((H + shift) @ R.T + t - (H + shift + F)).max() < RIGID_TOL * big:
            out[k] = P @ R.T + t - P
            continue
        if cp is None:
            ti, ba, _ = ClosestPoint(ht, len(H)).query(H + shift, P)
            cp = (np.asarray(ht, np.int64)[ti], ba)
        out[k] = np.einsum("nc,ncd->nd", cp[1], F[cp[0]])
    return reg.s * out @ reg.R.T


def keys(model, fdt, reg, helper: str, V_obj: np.ndarray, fapu: dict, body_keys):
    """A :class:`facecore.transfer.keys.KeySet` for the object: the keys of ``body_keys`` (the head's key set,
    same names, ranges and slider_min) whose field moves this helper."""
    from facecore.fdt import fap_id

    from .keys import KeySet

    ids = [int(x) for x in np.asarray(fdt.fap_ids).ravel()]
    hb = (getattr(fdt, "helper_basis", {}) or {}).get(helper)
    if hb is not None and body_keys.basis is not None:  # the helper moves with the body's keys (their basis)
        hb = body_keys.basis.key_fields(ids, hb)
    he = (getattr(model, "helper_exp_basis", {}) or {}).get(helper)
    names, fields, kinds = [], [], []
    for nm, kind in zip(body_keys.names, body_keys.kinds):
        if kind == "fap" and hb is not None:
            k = fap_id(nm)
            i = ids.index(k)
            F = np.asarray(hb[i], float) * body_keys.fap_ranges[k][1] * fapu["ratio"][i]
        elif kind == "arkit" and he is not None:
            F = np.asarray(he[list(model.exp_names).index(nm)], float)
        else:
            continue
        if np.abs(F).max() > 1e-6:
            names.append(nm)
            fields.append(F)
            kinds.append(kind)
    off = carry(model, reg, helper, V_obj, np.stack(fields)) if fields else np.zeros((0, len(V_obj), 3))
    return KeySet(names=names, offsets=off, slider_min={n: body_keys.slider_min[n] for n in names
                                                       if n in body_keys.slider_min},
                  fap_ranges={}, kinds=kinds)

"""Stage 5: the shape keys for the target, named, ranged and in the key basis of the demo avatar (DEVELOPERS.md
"FAP-named shape keys": key value 1.0 = the key at the upper bound of its range, ``slider_min`` = lower/upper for
a bidirectional FAP; ``facecore.retarget.keybasis``; ARKit-named keys at weight 1.0), plus the coverage report."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def key_ranges(model, fdt) -> dict:
    """FAP -> (lower, upper) FAP units of the keys: the demo avatar's ranges
    (``facecore.retarget.avatar_spec.cached_whole_key_ranges``)."""
    from facecore.retarget import avatar_spec

    return avatar_spec.cached_whole_key_ranges(model, fdt)


@dataclass
class KeySet:
    """Shape keys for one target mesh, in its frame and unit."""

    names: list  # key names, FAP keys first (fdt order), then ARKit (model order)
    offsets: np.ndarray  # (K,n,3) displacement of every target vertex at key value 1.0
    slider_min: dict  # name -> slider_min for bidirectional FAP keys
    fap_ranges: dict  # FAP number -> (lower, upper): what ``facecore_fap_ranges`` stores
    kinds: list = field(default_factory=list)  # "fap" / "arkit" per key
    folds_left: dict = field(default_factory=dict)  # name -> triangles still turned over beyond the source's
    basis: object = None  # the FAP keys' facecore.retarget.keybasis.KeyBasis (what ``facecore_key_basis`` stores)


def build(model, fdt, transfer, fapu: dict, ranges: dict) -> KeySet:
    """Every FDT FAP with a positive upper bound at that bound, and every ARKit unit of ``model.exp_basis``, carried
    by ``transfer`` (a :class:`facecore.transfer.deform.FieldTransfer`), each cleared of folds at both ends. The FAP
    keys' fields are those of the demo avatar's key basis (``avatar_spec.avatar_key_basis``; its carried FAPs
    share the carrier's FAP unit, so one FAPU ratio scales a key)."""
    from facecore.fdt import fap_name
    from facecore.retarget import avatar_spec
    from facecore.retarget.mapping import ARKIT_NAMES

    ids = [int(k) for k in np.asarray(fdt.fap_ids).ravel()]
    key_basis = avatar_spec.avatar_key_basis(model, ids)
    key_fields = key_basis.key_fields(ids, fdt.basis)
    names, scale, own, fields, kinds, smin, fr, ends = [], [], [], [], [], {}, {}, []
    for i, k in enumerate(ids):
        lo, hi = ranges.get(k, tuple(fdt.ranges[i]))
        if hi <= 0:
            continue
        nm = fap_name(k)
        names.append(nm)
        kinds.append("fap")
        fields.append(key_fields[i])
        scale.append(hi * fapu["ratio"][i])
        own.append(hi)  # the key's range bound on the FDT's own (mean) head
        fr[k] = (float(lo), float(hi))
        if lo < 0:
            smin[nm] = max(-10.0, float(lo / hi))
        ends.append((1.0, smin[nm]) if nm in smin else (1.0,))
    arkit = set(ARKIT_NAMES)
    for j, nm in enumerate(model.exp_names):
        if nm in arkit:
            names.append(nm)
            kinds.append("arkit")
            fields.append(np.asarray(model.exp_basis[j], float))
            scale.append(1.0)
            own.append(1.0)
            ends.append((1.0,))
    offsets = transfer(np.stack(fields), np.asarray(scale), ends, np.asarray(own))
    return KeySet(names=names, offsets=offsets, slider_min=smin, fap_ranges=fr, kinds=kinds,
                  folds_left={nm: int(c) for nm, c in zip(names, transfer.folds_left) if c}, basis=key_basis)

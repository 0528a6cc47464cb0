"""The basis of an avatar's FAP-named shape keys: which FDT fields each key moves, and the FAP -> key conversion.

FAP values ``f`` (FAP units, one per FAP) and key amounts ``u`` (in the FAP units of each key's own FAP; key value =
``u / upper bound of the key's range``) are related by ``f = T u``. The key of FAP ``j`` is the field
``sum_i T[i, j] * field_i`` (the FDT's fields, mm per FAP unit), so a mix of keys at ``u = T^-1 f`` is exactly the
face ``sum_i f_i field_i`` for every FAP vector: the basis changes what one key alone shows, never a mix.

* ``mpeg4`` (``PLAIN``, T = I): each key is its FAP's field. What an avatar without the ``facecore_key_basis``
  property (e.g. a third-party head with MPEG-4 FAP-named keys) is taken to have.
* ``jaw_relative`` (:func:`jaw_relative`, the demo avatar and ``facecore avatar --from``): by MPEG-4's definition
  open_jaw moves the chin and not the lips, so the lower-lip FAPs carry the jaw travel of every open mouth, and
  one lower-lip key alone at that travel turns the lip over its held outer edge. As in a rig (ARKit's
  mouthLowerDown is relative to jawOpen): the open_jaw key carries the lower lip the way the FDT carries the lower
  teeth (with the jaw point 2.1), each outer lower-lip key (52, 57, 58) carries its inner lip point (5, 10, 11),
  and the inner keys move the lip margin relative to the outer lip.

``T`` is stored as its off-diagonal ``carry``: key FAP -> {carried FAP: FAP units of the carried FAP per FAP unit
of the key}. The avatar declares it (custom property ``PROP`` on the head mesh, :meth:`KeyBasis.to_json`); every
writer of FAP values onto keys converts them here (:meth:`KeyBasis.key_rows`, used by the ``fap`` mapping preset).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from facecore.fap.table import INNER_OUTER_LIP, number

PROP = "facecore_key_basis"  # custom property of the head mesh: KeyBasis.to_json()

LOWER_LIP_INNER = tuple(number(n) for n in ("raise_b_midlip", "raise_b_lip_lm", "raise_b_lip_rm"))  # 2.3, 2.8, 2.9
LOWER_LIP_OUTER = tuple(dict(INNER_OUTER_LIP)[i] for i in LOWER_LIP_INNER)  # the same points of the outer lip
LOWER_LIP = LOWER_LIP_INNER + LOWER_LIP_OUTER
JAW = number("open_jaw")


class KeyBasisError(ValueError):
    """A ``facecore_key_basis`` value that cannot be read (the message says why)."""


@dataclass(frozen=True)
class KeyBasis:
    name: str
    carry: dict = field(default_factory=dict)  # key FAP -> {carried FAP: ratio}; T = I + carry

    @property
    def plain(self) -> bool:
        return not any(self.carry.values())

    def moved(self) -> set:
        """The FAPs whose keys differ from their plain field or whose conversion is not the identity."""
        out = set()
        for j, c in self.carry.items():
            if c:
                out.add(j)
                out.update(c)
        return out

    def matrix(self, ids) -> np.ndarray:
        """(n, n) ``T`` over the FAP numbers ``ids`` (f = T u); carry entries naming FAPs outside ``ids`` are dropped."""
        ids = [int(k) for k in ids]
        pos = {k: p for p, k in enumerate(ids)}
        T = np.eye(len(ids))
        for j, c in self.carry.items():
            if j in pos:
                for i, r in c.items():
                    if i in pos:
                        T[pos[i], pos[j]] += float(r)
        return T

    def key_fields(self, ids, fields) -> np.ndarray:
        """(n, ...) fields per FAP (in ``ids`` order, per FAP unit) -> the keys' fields (per FAP unit of each key)."""
        F = np.asarray(fields, dtype=np.float64)
        if self.plain:
            return F
        T = self.matrix(ids)
        return np.tensordot(T.T, F, axes=1)

    def key_rows(self, ids) -> dict:
        """FAP j -> {FAP i: weight}: key amount ``u_j = sum_i weight * f_i`` (``T^-1``), for the keys whose row is
        not ``u_j = f_j``; every other key takes its own FAP value."""
        ids = [int(k) for k in ids]
        Ti = np.linalg.inv(self.matrix(ids))
        out = {}
        for p, j in enumerate(ids):
            row = {ids[q]: float(Ti[p, q]) for q in np.flatnonzero(np.abs(Ti[p]) > 1e-12)}
            if row != {j: 1.0}:
                out[j] = row
        return out

    def key_amounts(self, ids, values) -> np.ndarray:
        """(..., n) FAP values over ``ids`` -> (..., n) key amounts ``T^-1 f`` (FAP units of each key's FAP)."""
        return np.asarray(values, dtype=np.float64) @ np.linalg.inv(self.matrix(ids)).T

    def to_json(self) -> str:
        return json.dumps({"name": self.name, "carry": {str(j): {str(i): r for i, r in sorted(c.items())}
                                                         for j, c in sorted(self.carry.items())}})

    @classmethod
    def from_json(cls, raw) -> "KeyBasis":
        """Read :meth:`to_json`'s form; ``None``/empty = ``PLAIN``. Raises :class:`KeyBasisError`."""
        if raw is None or raw == "":
            return PLAIN
        try:
            doc = json.loads(raw) if isinstance(raw, (str, bytes)) else raw
            carry = {int(j): {int(i): float(r) for i, r in c.items()} for j, c in doc.get("carry", {}).items()}
            name = str(doc["name"])
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise KeyBasisError(f"'{PROP}' is not a key basis ({exc})") from None
        if not all(np.isfinite(r) for c in carry.values() for r in c.values()):
            raise KeyBasisError(f"'{PROP}' holds a ratio that is not finite")
        return cls(name=name, carry=carry)


PLAIN = KeyBasis("mpeg4", {})


def jaw_relative(ids=None) -> KeyBasis:
    """The ``jaw_relative`` basis (module docstring) over the FAPs ``ids`` (default all). Ratios from the MPEG-4
    table: a carried feature point moves with the carrier's, so ratio = the dot product of the two FAPs' directions
    (both in MNS)."""
    from facecore.fap.table import direction_vector, info

    have = set(int(k) for k in ids) if ids is not None else None

    def ratio(j, i):
        a, b = info(j), info(i)
        if a.unit != b.unit:
            raise ValueError(f"FAP {i} ({b.name}) is carried by FAP {j} ({a.name}) in another unit")
        return float(np.dot(direction_vector(j), direction_vector(i)))

    carry = {}
    pairs = [(JAW, i) for i in LOWER_LIP] + list(zip(LOWER_LIP_OUTER, LOWER_LIP_INNER))
    for j, i in pairs:
        if have is None or (j in have and i in have):
            carry.setdefault(j, {})[i] = ratio(j, i)
    return KeyBasis("jaw_relative", carry)

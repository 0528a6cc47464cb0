"""ARKit blendshape names and the FAP -> ARKit-52 weight mapping.

Names. ``NAMES`` holds Apple's 52 ``ARFaceAnchor.BlendShapeLocation`` names in Apple's order
(camelCase, the canonical spelling in facecore). :func:`resolve` maps the spellings avatars and tools
use to the canonical one, case- and separator-insensitively: ``eyeBlinkLeft`` (Apple, MediaPipe, VRM
"perfect sync"), ``eyeBlink_L`` (ARKit raw values, Face Cap, Meta/Unity), ``EyeBlinkLeft`` (Live
Link Face CSV), ``eye_blink_left`` (snake case), ``eyeBlink.L`` / ``eyeBlink L`` (Blender-style),
``eyeBlinkL``, with optional namespace prefixes (``blendShape1.eyeBlinkLeft``, ``head:eyeBlinkLeft``,
``ARKit_eyeBlinkLeft``). MediaPipe's extra ``_neutral`` resolves to ``None`` (it is no ARKit key) but
marks the MediaPipe scheme. :func:`detect_scheme` tells which spelling a list of shape-key names uses
and :func:`spell` writes a canonical name in a scheme.

Mapping (data-driven, table ``fdt/arkit_map.json`` built by ``fdt/arkit_build.py``; the package copy
is ``facecore/fap/data/arkit_map.json``). The head model's expression basis contains the 52 ARKit
shapes. For each one, the build script solves the FAPs that best reproduce its displacement with the
FDT (the same bounded least squares as the tracker path, at a small weight where no FAP meets its range end,
scaled back): its *FAP signature* ``A_j`` (FAP units, mean head; FAP units are normalised to the face, so
they apply to any performer). ``eyeBlink*`` are scaled so that weight 1 = the lids touching (upper + lower
lid closure = 1024 IRISD units, the neutral lid gap), not the end of the model's blink shape. At run time
the weights of a frame's FAPs ``a`` are ::

    w = argmin_{0 <= w <= 1} || D (A^T w - a) ||^2 + ridge * sum_j ||D A_j||^2 w_j^2

with ``D`` = 1 / (each FAP's range width), so that every FAP counts by its share of its own range.
A FAP at a (non-zero) end of its range is censored (the face moved at least that far): it is left out
of the frame's solve and put back at its bound only when the weights fall short of it.
On synthetic mixtures of 4 random keys at random strengths this recovers the weights better than
fitting the ARKit shapes to the FAP-implied displacement on the FDT support instead (the build records
both errors in the table's ``evaluation``; the worst keys are mouthLowerDown* and noseSneer*, whose FAP
signatures overlap others').
The head model has other expression units than the 52 keys (MakeHuman's ``mh:*``), and the tracker fits faces
with all of them; the keys alone read some of their FAP patterns as unrelated keys (``mh:mouth-corner-puller``, the
zygomatic smile, as mouthPress). So the table also holds ``extra_units``: for each such unit that the keys misread,
its FAP signature (solved like a key's) and its ARKit meaning ``M_u`` (its displacement decomposed into the fitted
keys' displacements by non-negative least squares on the face the FAPs move). They are solved together with
the keys, with an added ridge ``extra_ridge`` (so that a FAP pattern a key explains is read by the key), and each
contributes ``w_u M_u`` to the keys' weights. ``fdt/arkit_build.py`` picks which units and the ridge; its
``evaluation`` records the errors on mixtures of keys only and on mixtures of all the model's units.
Antagonist keys, whose FAP signatures point nearly opposite ways (``exclusive`` in the table: eyeBlink/eyeWide, mouthSmile/mouthFrown, ...), are never both
active in a frame: jointly they could fit FAP noise that neither explains (a lower lid a little down read as a
blink and an eyeWide at full weight); of a pair that comes out both non-zero the one the pair's net FAP motion
projects less onto is held at 0 and the frame re-solved. Keys whose skin motion is only an eyelid side
effect (the eight ``eyeLook*``) and ``tongueOut`` are not fitted: they come from the eyeball
rotation FAPs 23-26 and thrust_tongue_tip 45 by the rules of mpeg4_facts §6.2 (``c = clamp(s v /
V_full, 0, 1)``, V_full = the FDT range end), and are 0 when a clip has no such FAPs.
Left/Right: ARKit Left is taken as the face's anatomical left = MPEG-4 left (mpeg4_facts §6.1, to
be verified with a one-eye wink on a device; :func:`mirror_names` swaps them).
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facecore.fap import table
from facecore.fap.clip import N_FAPS, FapClip

NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose",
    "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)
assert len(NAMES) == 52 and len(set(NAMES)) == 52

MAP_FILE = Path(__file__).resolve().parent / "data" / "arkit_map.json"
MAP_FORMAT = "facecore-arkit-map"

# "jawLeft"/"mouthLeft" are keys whose side is part of the name but that have no Right-less base.
_NORM = {re.sub(r"[^a-z0-9]", "", n.lower()): n for n in NAMES}
_SEP = r"[\s_.\-]"
_PREFIX = re.compile(r"^(?:arkit|blendshapes?|bs|shapes?)(?:\d*)" + _SEP + "+", re.IGNORECASE)

SCHEMES = ("apple", "arkit_raw", "livelink", "snake", "mediapipe", "blender")


class ArkitMapError(RuntimeError):
    """The ARKit mapping table is missing or inconsistent (rebuild with ``python -m fdt.arkit_build``)."""


def _norm(s: str) -> str:
    return re.sub(r"[^a-z0-9]", "", s.lower())


def resolve(name: str) -> str | None:
    """Canonical ARKit name for a shape-key/blendshape name in any common spelling, else ``None``.

    >>> resolve("eyeBlink_L"), resolve("EyeBlinkLeft"), resolve("eye_blink_left"), resolve("_neutral")
    ('eyeBlinkLeft', 'eyeBlinkLeft', 'eyeBlinkLeft', None)
    """
    if not isinstance(name, str):
        return None
    s = name.strip()
    s = s.rsplit(":", 1)[-1]  # namespaces (Maya "head:eyeBlinkLeft")
    m = re.match(r"^(.*)\.((?:l|r|left|right))$", s, re.IGNORECASE)
    if "." in s and not m:
        s = s.rsplit(".", 1)[-1]  # "blendShape1.eyeBlinkLeft"
    for cand in (s, _PREFIX.sub("", s)):
        got = _resolve_one(cand)
        if got:
            return got
    return None


def _resolve_one(s: str) -> str | None:
    n = _norm(s)
    if not n:
        return None
    if n in _NORM:
        return _NORM[n]
    # a one-letter side suffix: eyeBlink_L, eyeBlink.R, eyeBlinkL
    m = re.match(r"^(.*?)(?:" + _SEP + r")?([LRlr])$", s)
    if m:
        side = "left" if m.group(2).lower() == "l" else "right"
        base = _norm(m.group(1))
        if base + side in _NORM:
            return _NORM[base + side]
    # side first: left_eyeBlink / LeftEyeBlink
    m = re.match(r"^(left|right|l|r)" + _SEP + r"*(.+)$", s, re.IGNORECASE)
    if m:
        side = {"l": "left", "r": "right"}.get(m.group(1).lower(), m.group(1).lower())
        if _norm(m.group(2)) + side in _NORM:
            return _NORM[_norm(m.group(2)) + side]
    return None


def _scheme_of(name: str) -> str | None:
    """The spelling scheme of one name (None when it does not resolve)."""
    canon = resolve(name)
    if canon is None:
        return "mediapipe" if _norm(name) == "neutral" and name.strip().startswith("_") else None
    s = name.strip()
    if s == canon:
        return "apple"
    if s == canon[0].upper() + canon[1:]:
        return "livelink"
    if s == spell(canon, "arkit_raw"):
        return "arkit_raw"
    if s == spell(canon, "snake"):
        return "snake"
    if s == spell(canon, "blender"):
        return "blender"
    return "other"


@dataclass
class SchemeReport:
    """What :func:`detect_scheme` found in a list of names."""

    scheme: str  # one of SCHEMES, "mixed" or "none"
    matched: dict = field(default_factory=dict)  # canonical -> the name as found
    unmatched: list = field(default_factory=list)  # names that are no ARKit key
    missing: list = field(default_factory=list)  # canonical keys not present
    counts: dict = field(default_factory=dict)  # scheme -> number of names in it


def detect_scheme(names) -> SchemeReport:
    """Which ARKit spelling ``names`` (e.g. a mesh's shape-key names) use, and the name of each key.

    A scheme is reported when at least 80 % of the resolved names are spelled in it (names that are
    the same in several schemes, like ``jawOpen``, count for every scheme that spells them so).
    MediaPipe is the Apple spelling plus ``_neutral``.
    """
    rep = SchemeReport(scheme="none")
    counts: dict = {}
    n_resolved = 0
    has_neutral = False
    for nm in names:
        sch = _scheme_of(nm)
        canon = resolve(nm)
        if canon is None:
            if sch == "mediapipe":
                has_neutral = True
            else:
                rep.unmatched.append(nm)
            continue
        rep.matched.setdefault(canon, nm)
        n_resolved += 1
        for s in SCHEMES:
            if s != "mediapipe" and nm.strip() == spell(canon, s):
                counts[s] = counts.get(s, 0) + 1
        if sch == "other":
            counts["other"] = counts.get("other", 0) + 1
    rep.missing = [n for n in NAMES if n not in rep.matched]
    rep.counts = counts
    if n_resolved:
        best = max(counts, key=lambda k: (counts[k], k == "apple"))
        rep.scheme = best if counts[best] >= 0.8 * n_resolved else "mixed"
        if rep.scheme == "apple" and has_neutral:
            rep.scheme = "mediapipe"
    return rep


def spell(canonical: str, scheme: str) -> str:
    """``canonical`` (an entry of NAMES) written in ``scheme``."""
    if canonical not in NAMES:
        raise KeyError(f"{canonical!r} is not a canonical ARKit name")
    if scheme in ("apple", "mediapipe"):
        return canonical
    if scheme == "livelink":
        return canonical[0].upper() + canonical[1:]
    m = re.match(r"^(.*?)(Left|Right)$", canonical)
    base, side = (m.group(1), m.group(2)) if m and canonical not in ("jawLeft", "jawRight", "mouthLeft",
                                                                      "mouthRight") else (canonical, "")
    if scheme == "arkit_raw":
        return f"{base}_{side[0]}" if side else base
    if scheme == "blender":
        return f"{base}.{side[0]}" if side else base
    if scheme == "snake":
        return re.sub(r"(?<!^)([A-Z])", r"_\1", canonical).lower()
    raise ValueError(f"unknown naming scheme {scheme!r} (one of {', '.join(SCHEMES)})")


def mirror_names(names) -> list[str]:
    """Swap Left and Right in canonical names (for rigs whose L/R follow the image, not the face)."""
    out = []
    for n in names:
        if n.endswith("Left"):
            out.append(n[:-4] + "Right")
        elif n.endswith("Right"):
            out.append(n[:-5] + "Left")
        else:
            out.append(n)
    return out


# ------------------------------------------------------------------------------------------ mapping


@functools.lru_cache(maxsize=2)
def load_map(path: str | None = None) -> dict:
    """The mapping table (see the module docstring)."""
    p = Path(path) if path else MAP_FILE
    if not p.is_file():
        raise ArkitMapError(f"{p}: ARKit mapping table missing; build it with `python -m fdt.arkit_build`")
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ArkitMapError(f"{p}: unreadable ARKit mapping table ({exc})") from None
    if doc.get("format") != MAP_FORMAT or tuple(doc.get("names", ())) != NAMES:
        raise ArkitMapError(f"{p}: not a {MAP_FORMAT} table for the 52 ARKit names")
    return doc


class ArkitMapper:
    """FAP values -> 52 ARKit weights, from a mapping table (``load_map()``)."""

    def __init__(self, doc: dict | None = None):
        from facecore.fap.solver import BoxLSQ

        self.doc = doc or load_map()
        self.fap_ids = [int(x) for x in self.doc["fap_ids"]]
        self.span = np.asarray(self.doc["fap_span"], dtype=np.float64)
        rng = np.asarray(self.doc.get("fap_range", [[-np.inf, np.inf]] * len(self.fap_ids)), dtype=np.float64)
        self.lo, self.hi = rng[:, 0], rng[:, 1]
        self.fitted = [n for n in NAMES if n in self.doc["signatures"]]
        # the solved units: the fitted ARKit keys, then the model's other expression units (``extra_units``), each
        # read as ARKit weights through its decomposition into the keys (row of ``M``; the identity for a key)
        extra = self.doc.get("extra_units", {})
        self.units = self.fitted + list(extra)
        self.A = np.array([self.doc["signatures"][n] for n in self.fitted]
                          + [extra[n]["signature"] for n in extra], dtype=np.float64)  # (units, n)
        pos_f = {n: j for j, n in enumerate(self.fitted)}
        self.M = np.zeros((len(self.units), len(self.fitted)))
        self.M[:len(self.fitted)] = np.eye(len(self.fitted))
        for i, n in enumerate(extra, start=len(self.fitted)):
            for key, x in extra[n]["arkit"].items():
                self.M[i, pos_f[key]] = float(x)
        self.ridge = float(self.doc.get("ridge", 1e-3))
        # added ridge of the extra units (relative, as ``ridge``): a FAP pattern an ARKit key explains is read by it
        self.extra_ridge = float(self.doc.get("extra_ridge", 0.0))
        self.is_extra = np.arange(len(self.units)) >= len(self.fitted)
        self.rules = self.doc.get("rules", {})
        pos = {n: j for j, n in enumerate(self.units)}
        self.exclusive = [(pos[a], pos[b]) for a, b in self.doc.get("exclusive", ()) if a in pos and b in pos]
        self._BoxLSQ = BoxLSQ
        self._solvers: dict = {}

    def _solver(self, present: np.ndarray):
        key = present.tobytes()
        if key not in self._solvers:
            M = (self.A / self.span)[:, present].T  # (n_present, k)
            use = np.abs(M).max(axis=0) > 1e-9 if M.size else np.zeros(len(self.units), bool)
            ridge = self.ridge + self.extra_ridge * self.is_extra[use] if self.extra_ridge else self.ridge
            s = self._BoxLSQ(M[:, use], np.zeros(int(use.sum())), np.ones(int(use.sum())), ridge=ridge) \
                if use.any() else None
            self._solvers[key] = (s, use)
        return self._solvers[key]

    def weights(self, values: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """(F, 52) weights in NAMES order for FAP ``values`` (F, 68) in FAP units (``mask`` (F, 68))."""
        values = np.asarray(values, dtype=np.float64)
        F = len(values)
        mask = np.ones(values.shape, bool) if mask is None else np.asarray(mask, bool)
        v = fill_inner_outer(values, mask)
        present_all = mask.copy()
        for i, o in table.INNER_OUTER_LIP:
            present_all[:, i - 1] |= mask[:, o - 1]
            present_all[:, o - 1] |= mask[:, i - 1]
        out = np.zeros((F, len(NAMES)))
        cols = np.asarray([k - 1 for k in self.fap_ids])
        idx = {n: j for j, n in enumerate(NAMES)}
        fitted_idx = np.asarray([idx[n] for n in self.fitted])
        for f in range(F):
            vf = v[f, cols]
            valid = present_all[f, cols] & np.isfinite(vf)
            w, use = self._units(np.where(valid, vf, 0.0), valid)
            if len(w):
                out[f, fitted_idx] = np.clip(w @ self.M[use], 0.0, 1.0)
        for name, rule in self.rules.items():
            k = int(rule["fap"]) - 1
            ok = mask[:, k] & np.isfinite(values[:, k])
            out[ok, idx[name]] = np.clip(float(rule["sign"]) * values[ok, k] / float(rule["full"]), 0.0, 1.0)
        return out

    def _units(self, vf: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One frame's unit weights ``w`` and the mask ``use`` of the units they belong to (``units`` order), for
        its FAPs ``vf`` (``fap_ids`` order, FAP units; ``valid`` marks the FAPs present)."""
        # a FAP at a (non-zero) range end is censored: the face moved at least that far. It is left out, and
        # put back at its bound when the weights solved without it fall short of that bound.
        up = valid & (vf >= self.hi) & (self.hi != 0)
        down = valid & (vf <= self.lo) & (self.lo != 0)
        present = valid & ~up & ~down
        for _ in range(2):
            s, use = self._solver(present)
            w = np.zeros(0)
            if s is not None:
                b = s.CtW @ (vf[present] / self.span[present])
                w = self._exclusive(s, use, b, s.solve_rhs(b))
            pred = w @ self.A[use] if len(w) else np.zeros(len(vf))
            short = ((up & (pred < self.hi)) | (down & (pred > self.lo))) & ~present
            if not short.any():
                break
            present = present | short
        return w, use

    def _exclusive(self, s, use, b, w):
        """Antagonist keys (``exclusive`` pairs) never both active: of a pair that came out both non-zero, the
        key the pair's net FAP motion projects less onto is held at 0 and the frame re-solved (until no pair is
        both active). ``s``/``b``: the frame's solver and right-hand side, ``use``: its units."""
        if not self.exclusive:
            return w
        from facecore.fap.solver import solve_box_qp

        col = np.full(len(self.units), -1)
        col[use] = np.arange(int(use.sum()))
        hi = np.ones(len(w))
        for _ in range(len(self.exclusive)):
            both = [(i, j) for i, j in ((col[a], col[c]) for a, c in self.exclusive)
                    if i >= 0 and j >= 0 and w[i] > 0 and w[j] > 0]
            if not both:
                break
            for i, j in both:
                net = w[i] * s.C[:, i] + w[j] * s.C[:, j]
                keep_i = net @ s.C[:, i] / (s.C[:, i] @ s.C[:, i]) >= net @ s.C[:, j] / (s.C[:, j] @ s.C[:, j])
                hi[j if keep_i else i] = 0.0
            w, _ = solve_box_qp(s.G, b, np.zeros(len(w)), hi, x0=np.minimum(w, hi))
        return w


def fill_inner_outer(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Copy an inner-lip FAP into its missing outer twin and vice versa (as Xface's adjustFAPs)."""
    v = np.where(mask, values, np.nan)
    for i, o in table.INNER_OUTER_LIP:
        vi, vo = v[:, i - 1].copy(), v[:, o - 1].copy()
        v[:, i - 1] = np.where(np.isnan(vi), vo, vi)
        v[:, o - 1] = np.where(np.isnan(vo), vi, vo)
    return v


@functools.lru_cache(maxsize=1)
def _default_mapper() -> ArkitMapper:
    return ArkitMapper()


def from_faps(clip: FapClip, mapper: ArkitMapper | None = None) -> np.ndarray:
    """(F, 52) ARKit weights 0..1 (NAMES order) for a FAP clip."""
    if clip.values.shape[1] != N_FAPS:
        raise ValueError("clip values must be (F, 68)")
    return (mapper or _default_mapper()).weights(clip.values, clip.mask)


def with_arkit(clip: FapClip, mapper: ArkitMapper | None = None) -> FapClip:
    """``clip`` with ``arkit``/``arkit_names`` filled in (in place; returned for chaining)."""
    clip.arkit = from_faps(clip, mapper)
    clip.arkit_names = list(NAMES)
    return clip


def to_json_dict(clip: FapClip, scheme: str = "apple") -> dict:
    """The ``--arkit OUT.json`` document: per-frame weights keyed by name in ``scheme``."""
    if clip.arkit is None:
        raise ValueError("clip has no ARKit weights (use with_arkit first)")
    names = [spell(n, scheme) for n in clip.arkit_names]
    return {
        "format": "facecore-arkit", "version": 1, "name": clip.name, "fps": clip.fps, "scheme": scheme,
        "names": names, "frames": [int(f) for f in clip.frames],
        "confidence": [round(float(c), 6) for c in clip.confidence],
        "weights": [[round(float(x), 5) for x in row] for row in clip.arkit],
    }

"""The channel mapping model: which input channel drives which avatar control, and how.

A ``Mapping`` is a list of ``Channel`` s plus a ``HeadSpec``. Each channel computes one *target*
value per frame from a weighted sum of *sources*::

    value = clamp(global_gain * gain * sum_i(weight_i * source_i) + offset, lo, hi)

Sources (per frame, from a ``facecore.fap.clip.FapClip``):

=======================  ==========================================================================
``fap.<name|number>``    the FAP normalised by the upper bound of its FDT range (1.0 = upper bound;
                         DEVELOPERS.md "FAP-named shape keys"), e.g. ``fap.open_jaw``, ``fap.3``
``fap_units.<name>``     the raw FAP value in FAP units (FAPU = FAPU0/1024, or AU = 1e-5 rad)
``arkit.<name>``         an ARKit weight 0..1 (any spelling: ``eyeBlinkLeft``, ``eyeBlink_L``, ...)
``head.pitch|yaw|roll``  head angles relative to frontal, radians (MPEG-4 signs)
=======================  ==========================================================================

Targets (strings, the keys of ``Evaluation.channels``):

* ``key:<shape key name>``: a shape key value (on every target mesh);
* ``bone:<bone name>:<x|y|z>``: a pose bone's local Euler XYZ rotation angle, radians.

The head rotation (``HeadSpec``) is a quaternion stream in the head frame (see ``rotation``), taken
from the track's quaternions when given, else from FAPs 48-50; the Blender side converts it into the
chosen bone's local space (``target="bone"``) or the object's rotation (``target="object"``).

Presets: ``fap`` (every FAP with an FDT range except 48-50 -> the same-named shape key, clamped to
``[lower/upper, 1]``; on an avatar whose keys have another basis (``facecore.retarget.keybasis``, e.g. the demo
avatar's ``jaw_relative``) the keys whose FAP values it converts take ``T^-1 f`` as a weighted sum of
``fap_units`` sources; head -> bone ``head``) and ``arkit`` (the 52 ARKit weights -> ARKit-named keys,
clamped to [0, 1]; head -> bone ``head``). A custom JSON file (``load_json``) may ``extend`` a preset.

JSON format (``"facecore_mapping": 1``)::

    {"facecore_mapping": 1,
     "extends": "fap",                                   # optional: start from a preset
     "head": {"target": "bone", "bone": "DEF-spine.006", "gain": 1.0},   # or "object" / "none"
     "channels": [
        {"source": "fap.open_jaw", "key": "jawOpen", "gain": 1.2, "clamp": [0, 1]},
        {"sources": {"fap.raise_l_i_eyebrow": 0.5, "fap.raise_r_i_eyebrow": 0.5}, "key": "browInnerUp"},
        {"source": "fap.open_jaw", "bone": "jaw", "axis": "x", "gain": 0.35, "offset": 0.0}
     ]}

A channel in the file replaces a preset channel with the same target; ``"drop": true`` removes it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

# Apple's 52 blendshape names, canonical camelCase, in documentation order (the table lives in facecore.fap.arkit).
from facecore.fap.arkit import NAMES as ARKIT_NAMES
from facecore.fap.table import HEAD_ROTATION as HEAD_FAPS  # head_pitch, head_yaw, head_roll (AU)

from . import rotation as rot
from .names import canonical

HEAD_TARGETS = ("bone", "object", "none")
AXES = ("x", "y", "z")

PRESETS = ("fap", "arkit")


class MappingError(ValueError):
    """An invalid mapping (file, key or value named in the message) or one that cannot be evaluated."""


class SourceUnavailable(MappingError):
    """The clip lacks a source a channel asks for (e.g. one ARKit weight); that channel gets NaN."""


def _fap_table():
    from facecore.fap import table

    return table


def fap_number(token: str) -> int:
    """``"open_jaw"`` or ``"3"`` -> 3. Raises KeyError for unknown FAPs."""
    return _fap_table().info(token).number


def fap_name(number: int) -> str:
    return _fap_table().info(number).name


@dataclass(frozen=True)
class Channel:
    """One target driven by a weighted sum of sources (see the module docstring)."""

    target: str  # "key:<name>" or "bone:<bone>:<axis>"
    sources: tuple[tuple[str, float], ...]  # ((source id, weight), ...)
    gain: float = 1.0
    offset: float = 0.0
    clamp: tuple[float | None, float | None] = (None, None)

    @property
    def kind(self) -> str:
        return self.target.split(":", 1)[0]

    @property
    def key_name(self) -> str:
        return self.target[len("key:"):]

    @property
    def bone_axis(self) -> tuple[str, str]:
        bone, axis = self.target[len("bone:"):].rsplit(":", 1)
        return bone, axis


@dataclass(frozen=True)
class HeadSpec:
    """Where the head rotation goes: ``target`` "bone" (pose bone ``bone``), "object" or "none";
    ``gain`` scales the rotation angle (1 = as tracked)."""

    target: str = "bone"
    bone: str = "head"
    gain: float = 1.0


@dataclass
class Options:
    """Global settings applied by ``Mapping.evaluate``.

    * ``gain``: multiplies every scalar channel (before its offset and clamp); not the head rotation.
    * ``smoothing`` 0..1: zero-phase Gaussian smoothing of every source and the head rotation,
      sigma = ``4 * smoothing`` frames (0 = raw).
    * ``neutral``: ``(first, last)`` clip frame numbers (inclusive) of a neutral expression; their
      per-source mean is subtracted, and the head rotation is taken relative to their mean rotation
      ``Hn``: ``W = Hn^T H``, which removes a fixed camera offset (a camera below or beside the face:
      ``H = Hn W`` when the performer's neutral pose is seen as ``Hn``), as ``facecore.fap.estimate`` does.
    * ``frame_range``: ``(first, last)`` clip frame numbers (inclusive) to evaluate; None = all.
    * ``translation``: scale of the head *translation* (0 = off, 1 = the performer's motion 1:1), taken
      from the track relative to the neutral frames' mean (else the first tracked frame).
    * ``head_frame``: for track quaternions without a ``neutral`` range, ``"neutral"`` (default) takes the
      head rotation relative to the performer's neutral head pose ``head_reference`` given to ``evaluate``
      (the FAP estimator's neutral: the avatar rests where the performer rests, as FAPs 48-50 do);
      ``"camera"`` keeps the rotation to the camera.
    """

    gain: float = 1.0
    smoothing: float = 0.0
    neutral: tuple[int, int] | None = None
    frame_range: tuple[int, int] | None = None
    translation: float = 0.0
    head_frame: str = "neutral"


@dataclass
class Evaluation:
    """Per-frame target values. ``frames`` are clip frame numbers; NaN = no value (no key written)."""

    frames: np.ndarray  # (F,) int64
    fps: float
    channels: dict[str, np.ndarray]  # target -> (F,) float64
    head: np.ndarray | None  # (F, 4) head-frame quaternions [w, x, y, z] (continuous signs) or None
    head_spec: HeadSpec
    clamps: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    missing_sources: list[str] = field(default_factory=list)  # sources the clip lacks (channels all NaN)
    head_offset: np.ndarray | None = None  # (F, 3) head translation, metres, Blender avatar frame, or None

    def shape_keys(self) -> dict[str, np.ndarray]:
        return {t[4:]: v for t, v in self.channels.items() if t.startswith("key:")}

    def bone_axes(self) -> dict[tuple[str, str], np.ndarray]:
        out = {}
        for t, v in self.channels.items():
            if t.startswith("bone:"):
                bone, axis = t[5:].rsplit(":", 1)
                out[(bone, axis)] = v
        return out


@dataclass
class Mapping:
    name: str
    channels: list[Channel]
    head: HeadSpec = field(default_factory=HeadSpec)
    source_file: str = ""

    def targets(self) -> list[str]:
        return [c.target for c in self.channels]

    def key_names(self) -> list[str]:
        return [c.key_name for c in self.channels if c.kind == "key"]

    def with_head(self, **kw) -> "Mapping":
        return replace(self, head=replace(self.head, **kw))

    # -- evaluation -------------------------------------------------------------------------------

    def evaluate(self, clip, ranges: dict[int, tuple[float, float]] | None = None,
                 head_quaternion: np.ndarray | None = None, options: Options | None = None,
                 head_translation: np.ndarray | None = None,
                 head_reference: np.ndarray | None = None) -> Evaluation:
        """Evaluate every channel on ``clip`` (a ``FapClip``).

        ``ranges``: FAP number -> (lower, upper) FDT range in FAP units, needed by ``fap.*`` sources.
        ``head_quaternion``: optional (F, 4) track quaternions (camera frame, ``X_cam = R X_head + T``),
        aligned with ``clip.frames``; used for the head rotation instead of FAPs 48-50 when given.
        ``head_reference``: optional (4,) camera-frame quaternion of the performer's neutral head pose; the
        head rotation is taken relative to it (``W = Hn^T H``) when ``options.head_frame`` is ``"neutral"``
        and no ``options.neutral`` range is given.
        ``head_translation``: optional (F, 3) track translations T (mm, camera frame), used when
        ``options.translation > 0``: ``Evaluation.head_offset`` = the displacement from the neutral (or
        first tracked) position in the avatar frame, metres: camera (x right, y down, z away) ->
        avatar (+X = its left = the camera's right, +Z up, +Y backwards = away from the camera).
        """
        opts = options or Options()
        if opts.head_frame not in ("neutral", "camera"):
            raise MappingError(f"{self._label()}: head frame {opts.head_frame!r} is not 'neutral' or 'camera'")
        n = clip.n_frames
        sel = np.ones(n, dtype=bool)
        if opts.frame_range is not None:
            a, b = opts.frame_range
            sel = (clip.frames >= a) & (clip.frames <= b)
            if not sel.any():
                raise MappingError(f"{self._label()}: frame range {a}..{b} selects none of the clip's frames "
                                   f"{int(clip.frames[0]) if n else '-'}..{int(clip.frames[-1]) if n else '-'}")
        neutral = None
        if opts.neutral is not None:
            a, b = opts.neutral
            neutral = (clip.frames >= a) & (clip.frames <= b)
            if not neutral.any():
                raise MappingError(f"{self._label()}: neutral range {a}..{b} holds no clip frame")
        sigma = 4.0 * float(opts.smoothing)

        cache: dict[str, np.ndarray] = {}
        unavailable: dict[str, str] = {}

        def source(sid: str) -> np.ndarray:
            if sid not in cache:
                try:
                    v = _source_values(clip, sid, ranges, self._label())
                except SourceUnavailable as exc:
                    unavailable[sid] = str(exc)
                    v = np.full(n, np.nan)
                if sigma > 0:
                    v = _smooth(v, sigma)
                if neutral is not None and not sid.startswith("head."):
                    v = v - _nanmean(v[neutral])
                cache[sid] = v
            return cache[sid]

        channels, clamps = {}, {}
        for ch in self.channels:
            acc = np.zeros(n)
            for sid, w in ch.sources:
                acc = acc + w * source(sid)
            with np.errstate(over="ignore", invalid="ignore"):
                val = opts.gain * ch.gain * acc + ch.offset
            lo, hi = ch.clamp
            if lo is not None or hi is not None:
                val = np.clip(val, -np.inf if lo is None else lo, np.inf if hi is None else hi)
            if np.isinf(val).any():
                i = int(np.flatnonzero(np.isinf(val))[0])
                raise MappingError(f"{self._label()}: '{ch.target}' is not finite at clip frame {int(clip.frames[i])} "
                                   f"(gain {opts.gain:g} x {ch.gain:g} too large for the source values)")
            channels[ch.target] = val[sel]
            clamps[ch.target] = ch.clamp

        if self.channels and len(unavailable) == len(cache) and unavailable:
            raise MappingError(next(iter(unavailable.values())))
        head = None
        if self.head.target != "none":
            ref = head_reference if opts.head_frame == "neutral" and neutral is None else None
            h = self._head_rotation(clip, head_quaternion, sigma, neutral, ref)
            if h is not None:
                head = rot.make_continuous(h[sel])
        offset = None
        if opts.translation and head_translation is not None and self.head.target != "none":
            offset = _head_offset(np.asarray(head_translation, dtype=np.float64), neutral, sigma,
                                  float(opts.translation), clip.n_frames, self._label())[sel]
        return Evaluation(frames=clip.frames[sel].copy(), fps=float(clip.fps), channels=channels, head=head,
                          head_spec=self.head, clamps=clamps, missing_sources=sorted(unavailable),
                          head_offset=offset)

    def _head_rotation(self, clip, head_quaternion, sigma, neutral, reference=None):
        """(F, 4) head-frame quaternions, or None when the clip has no head rotation at all. ``reference``:
        (4,) camera-frame quaternion the track's rotations are taken relative to (``Hn^T H``), or None."""
        if head_quaternion is not None:
            hq = np.asarray(head_quaternion, dtype=np.float64)
            if hq.shape != (clip.n_frames, 4):
                raise MappingError(f"{self._label()}: head quaternions {hq.shape} do not match the clip's "
                                   f"{clip.n_frames} frames")
            mats = rot.camera_to_head_rotation(hq)
            if reference is not None:
                hn = rot.camera_to_head_rotation(np.asarray(reference, dtype=np.float64)[None])[0]
                if np.isfinite(hn).all():
                    mats = hn.T @ mats
        else:
            idx = [k - 1 for k in HEAD_FAPS]
            present = clip.mask[:, idx]
            if not present.any():
                return None
            ang = np.where(present, clip.values[:, idx], np.nan) * rot.AU_RAD
            ok = np.isfinite(ang).all(axis=1)
            mats = np.full((clip.n_frames, 3, 3), np.nan)
            mats[ok] = rot.euler_to_head_rotation(ang[ok, 0], ang[ok, 1], ang[ok, 2])
        ok = np.isfinite(mats).all(axis=(1, 2))
        q = np.full((clip.n_frames, 4), np.nan)
        if ok.any():
            q[ok] = rot.matrix_to_quat(mats[ok])
        q = rot.make_continuous(q)
        if sigma > 0:
            q = _smooth(q, sigma)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
        if neutral is not None and np.isfinite(q[neutral]).all(axis=1).any():
            qn = _nanmean(q[neutral])
            qn /= np.linalg.norm(qn)
            q = rot.quat_mul(rot.quat_conj(qn), q)  # W = Hn^T H: the camera's offset removed
        if self.head.gain != 1.0:
            q = _scale_rotation(q, self.head.gain)
        return q

    def _label(self) -> str:
        return self.source_file or f"mapping '{self.name}'"


def _head_offset(t_cam, neutral, sigma, scale, n, label):
    """(F, 3) camera-frame mm translations -> (F, 3) avatar-frame metres relative to the reference."""
    if t_cam.shape != (n, 3):
        raise MappingError(f"{label}: head translations {t_cam.shape} do not match the clip's {n} frames")
    ok = np.isfinite(t_cam).all(axis=1)
    if not ok.any():
        return np.full((n, 3), np.nan)
    if sigma > 0:
        t_cam = _smooth(t_cam, sigma)
    if neutral is not None and (neutral & ok).any():
        ref = t_cam[neutral & ok].mean(axis=0)
    else:
        ref = t_cam[np.flatnonzero(ok)[0]]
    d = t_cam - ref
    return np.column_stack([d[:, 0], d[:, 2], -d[:, 1]]) * 1e-3 * scale


# -- sources ----------------------------------------------------------------------------------------

def _source_values(clip, sid: str, ranges, label: str) -> np.ndarray:
    kind, _, token = sid.partition(".")
    if kind in ("fap", "fap_units"):
        k = fap_number(token)
        v = clip.fap(k)
        if kind == "fap":
            if ranges is None or k not in ranges:
                raise MappingError(f"{label}: source '{sid}' needs the FDT range of FAP {k} ({fap_name(k)}), "
                                   "which is not available")
            hi = float(ranges[k][1])
            if hi == 0:
                raise MappingError(f"{label}: FAP {k} ({fap_name(k)}) has upper range bound 0")
            v = v / hi
        return v
    if kind == "arkit":
        if clip.arkit is None:
            raise SourceUnavailable(f"{label}: source '{sid}' needs ARKit weights, and clip '{clip.name}' has none")
        want = canonical(token)
        for i, nm in enumerate(clip.arkit_names):
            if canonical(nm) == want:
                return np.asarray(clip.arkit[:, i], dtype=np.float64)
        raise SourceUnavailable(f"{label}: clip '{clip.name}' has no ARKit weight '{token}'")
    if kind == "head":
        axis = {"pitch": 0, "yaw": 1, "roll": 2}[token]
        return clip.fap(HEAD_FAPS[axis]) * rot.AU_RAD
    raise MappingError(f"{label}: unknown source '{sid}'")


def _nanmean(a: np.ndarray):
    a = np.asarray(a, dtype=np.float64)
    ok = np.isfinite(a)
    cnt = ok.sum(axis=0)
    s = np.where(ok, a, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, s / np.maximum(cnt, 1), 0.0)


def _smooth(v: np.ndarray, sigma: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing along axis 0 that ignores (and keeps) NaN frames."""
    v = np.asarray(v, dtype=np.float64)
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    flat = v.reshape(len(v), -1)
    ok = np.isfinite(flat)
    out = np.empty_like(flat)
    for j in range(flat.shape[1]):
        x = np.where(ok[:, j], flat[:, j], 0.0)
        # "full" then the centre: mode="same" returns len(k) values for a clip shorter than the kernel
        num = np.convolve(x, k)[r:r + len(x)]
        den = np.convolve(ok[:, j].astype(np.float64), k)[r:r + len(x)]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, j] = np.where(ok[:, j], num / den, np.nan)
    return out.reshape(v.shape)


def _scale_rotation(q: np.ndarray, gain: float) -> np.ndarray:
    """Scale each rotation's angle by ``gain`` (same axis)."""
    q = np.array(q, dtype=np.float64)
    ok = np.isfinite(q).all(axis=1)
    w = np.clip(q[ok, 0], -1.0, 1.0)
    ang = 2 * np.arccos(np.abs(w))
    sgn = np.where(w < 0, -1.0, 1.0)
    axis = q[ok, 1:] * sgn[:, None]
    nrm = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = np.where(nrm > 1e-12, axis / np.maximum(nrm, 1e-12), 0.0)
    half = 0.5 * gain * ang
    q[ok] = np.column_stack([np.cos(half), axis * np.sin(half)[:, None]])
    return q


# -- presets ----------------------------------------------------------------------------------------

def fap_preset(ranges: dict[int, tuple[float, float]], basis=None) -> Mapping:
    """FAP name -> same-named shape key, value FAP / upper bound, clamped to [lower/upper, 1]. ``basis``: the
    avatar's ``facecore.retarget.keybasis.KeyBasis`` (None = plain): a key whose amount is not its own FAP's gets
    ``sum_i w_i * fap_units.i / upper bound`` with the weights of ``basis.key_rows``."""
    rows = basis.key_rows(sorted(ranges)) if basis is not None and not basis.plain else {}
    channels = []
    for k in sorted(ranges):
        if k in HEAD_FAPS or k < 3:
            continue
        lo, hi = (float(x) for x in ranges[k])
        if hi <= 0:
            continue
        name = fap_name(k)
        if k in rows:
            sources = tuple((f"fap_units.{fap_name(i)}", w / hi) for i, w in sorted(rows[k].items()))
        else:
            sources = ((f"fap.{name}", 1.0),)
        channels.append(Channel(target=f"key:{name}", sources=sources, clamp=(min(0.0, lo / hi), 1.0)))
    return Mapping(name="fap", channels=channels, head=HeadSpec("bone", "head"))


def arkit_preset() -> Mapping:
    """The 52 ARKit weights -> ARKit-named shape keys (spelling resolved on the avatar), clamped to [0, 1]."""
    channels = [Channel(target=f"key:{n}", sources=((f"arkit.{n}", 1.0),), clamp=(0.0, 1.0)) for n in ARKIT_NAMES]
    return Mapping(name="arkit", channels=channels, head=HeadSpec("bone", "head"))


def preset(name: str, ranges: dict[int, tuple[float, float]] | None = None, basis=None) -> Mapping:
    """A preset mapping; ``basis``: the avatar's key basis for ``fap`` (see :func:`fap_preset`)."""
    if name == "fap":
        if ranges is None:
            raise MappingError("the 'fap' mapping needs the FDT ranges (facecore.fdt)")
        return fap_preset(ranges, basis)
    if name == "arkit":
        return arkit_preset()
    raise MappingError(f"unknown mapping preset '{name}' (choose {', '.join(PRESETS)} or a JSON file)")


def resolve(spec: str, ranges: dict[int, tuple[float, float]] | None = None, basis=None) -> Mapping:
    """``"fap"``, ``"arkit"`` or a path to a JSON mapping file (``basis``: the avatar's key basis, for ``fap`` and
    a file that extends it)."""
    if spec in PRESETS:
        return preset(spec, ranges, basis)
    return load_json(spec, ranges, basis)


# -- JSON -------------------------------------------------------------------------------------------

# Largest |gain|, |weight|, |offset| or |clamp bound| a mapping file may give: beyond it the products of gains
# reach infinity (1e308 wrote non-finite keys) and no rig control means anything.
MAX_FACTOR = 1e6


def _num(label, where, v):
    try:
        f = float(v) if not isinstance(v, bool) and isinstance(v, (int, float)) else None
    except OverflowError:
        f = float("inf")
    if f is None or not np.isfinite(f):
        raise MappingError(f"{label}: {where}: expected a number, got {str(v)[:40]!r}")
    if abs(f) > MAX_FACTOR:
        raise MappingError(f"{label}: {where}: {f:g} is out of range (at most {MAX_FACTOR:g} in magnitude)")
    return f


def _check_source(label, where, sid, ranges):
    if not isinstance(sid, str):
        raise MappingError(f"{label}: {where}: a source must be a string like 'fap.open_jaw', got {sid!r}")
    kind, dot, token = sid.partition(".")
    if not dot or not token:
        raise MappingError(f"{label}: {where}: source '{sid}' must look like 'fap.open_jaw', 'arkit.jawOpen' "
                           "or 'head.yaw'")
    if kind in ("fap", "fap_units"):
        try:
            k = fap_number(token)
        except KeyError:
            raise MappingError(f"{label}: {where}: '{token}' is not an MPEG-4 FAP name or number") from None
        if k < 3:
            raise MappingError(f"{label}: {where}: FAP {k} is a high-level FAP and cannot drive a channel")
        if kind == "fap" and ranges is not None and k not in ranges:
            raise MappingError(f"{label}: {where}: FAP {k} ({fap_name(k)}) has no FDT range; use "
                               f"'fap_units.{fap_name(k)}'")
        return f"{kind}.{fap_name(k)}"
    if kind == "arkit":
        canon = {canonical(n): n for n in ARKIT_NAMES}
        c = canonical(token)
        if c not in canon:
            raise MappingError(f"{label}: {where}: '{token}' is not one of the 52 ARKit names")
        return f"arkit.{canon[c]}"
    if kind == "head":
        if token not in ("pitch", "yaw", "roll"):
            raise MappingError(f"{label}: {where}: head source must be head.pitch, head.yaw or head.roll")
        return sid
    raise MappingError(f"{label}: {where}: unknown source kind '{kind}' (fap, fap_units, arkit, head)")


def parse(doc, label: str = "<mapping>", ranges: dict[int, tuple[float, float]] | None = None,
          basis=None) -> Mapping:
    """Build a ``Mapping`` from a decoded JSON document; errors name ``label`` and the offending key."""
    if not isinstance(doc, dict):
        raise MappingError(f"{label}: the top level must be a JSON object")
    version = doc.get("facecore_mapping")
    if version != 1:
        raise MappingError(f"{label}: 'facecore_mapping': expected 1, got {version!r}")
    unknown = sorted(set(doc) - {"facecore_mapping", "extends", "head", "channels", "name", "comment"})
    if unknown:
        raise MappingError(f"{label}: unknown top-level key(s) {unknown}")
    base = None
    if doc.get("extends") is not None:
        ext = doc["extends"]
        if ext not in PRESETS:
            raise MappingError(f"{label}: 'extends': expected one of {list(PRESETS)}, got {ext!r}")
        try:
            base = preset(ext, ranges, basis)
        except MappingError as exc:
            raise MappingError(f"{label}: 'extends': {exc}") from None
    channels: dict[str, Channel] = {c.target: c for c in (base.channels if base else [])}
    head = base.head if base else HeadSpec()

    if "head" in doc:
        h = doc["head"]
        if h is None:
            head = HeadSpec(target="none")
        elif not isinstance(h, dict):
            raise MappingError(f"{label}: 'head': expected an object or null")
        else:
            bad = sorted(set(h) - {"target", "bone", "gain"})
            if bad:
                raise MappingError(f"{label}: 'head': unknown key(s) {bad}")
            tgt = h.get("target", "bone")
            if tgt not in HEAD_TARGETS:
                raise MappingError(f"{label}: 'head.target': expected one of {list(HEAD_TARGETS)}, got {tgt!r}")
            bone = h.get("bone", head.bone)
            if not isinstance(bone, str) or not bone:
                raise MappingError(f"{label}: 'head.bone': expected a bone name")
            head = HeadSpec(target=tgt, bone=bone, gain=_num(label, "head.gain", h.get("gain", 1.0)))

    items = doc.get("channels", [])
    if not isinstance(items, list):
        raise MappingError(f"{label}: 'channels': expected a list")
    seen = set()
    for i, c in enumerate(items):
        where = f"channels[{i}]"
        if not isinstance(c, dict):
            raise MappingError(f"{label}: {where}: expected an object")
        bad = sorted(set(c) - {"source", "sources", "key", "bone", "axis", "gain", "offset", "clamp", "drop",
                               "comment"})
        if bad:
            raise MappingError(f"{label}: {where}: unknown key(s) {bad}")
        if ("key" in c) == ("bone" in c):
            raise MappingError(f"{label}: {where}: give exactly one target, 'key' or 'bone' (+ 'axis')")
        if "key" in c:
            if not isinstance(c["key"], str) or not c["key"]:
                raise MappingError(f"{label}: {where}.key: expected a shape key name")
            target = f"key:{c['key']}"
        else:
            if not isinstance(c["bone"], str) or not c["bone"]:
                raise MappingError(f"{label}: {where}.bone: expected a bone name")
            axis = c.get("axis")
            if axis not in AXES:
                raise MappingError(f"{label}: {where}.axis: expected 'x', 'y' or 'z', got {axis!r}")
            if head.target == "bone" and c["bone"] == head.bone:
                raise MappingError(f"{label}: {where}: bone '{c['bone']}' already receives the head rotation")
            target = f"bone:{c['bone']}:{axis}"
        if target in seen:
            raise MappingError(f"{label}: {where}: target '{target}' is mapped twice (use 'sources' to combine)")
        seen.add(target)
        if c.get("drop"):
            channels.pop(target, None)
            continue
        if ("source" in c) == ("sources" in c):
            raise MappingError(f"{label}: {where}: give exactly one of 'source' or 'sources'")
        if "source" in c:
            srcs = ((_check_source(label, f"{where}.source", c["source"], ranges), 1.0),)
        else:
            if not isinstance(c["sources"], dict) or not c["sources"]:
                raise MappingError(f"{label}: {where}.sources: expected an object {{source: weight}}")
            srcs = tuple((_check_source(label, f"{where}.sources", s, ranges),
                          _num(label, f"{where}.sources['{s}']", w)) for s, w in c["sources"].items())
        clamp = (None, None)
        if c.get("clamp") is not None:
            cl = c["clamp"]
            if not isinstance(cl, list) or len(cl) != 2:
                raise MappingError(f"{label}: {where}.clamp: expected [low, high] (null for open)")
            lo = None if cl[0] is None else _num(label, f"{where}.clamp[0]", cl[0])
            hi = None if cl[1] is None else _num(label, f"{where}.clamp[1]", cl[1])
            if lo is not None and hi is not None and lo > hi:
                raise MappingError(f"{label}: {where}.clamp: low {lo} > high {hi}")
            clamp = (lo, hi)
        channels.pop(target, None)
        channels[target] = Channel(target=target, sources=srcs, gain=_num(label, f"{where}.gain", c.get("gain", 1.0)),
                                   offset=_num(label, f"{where}.offset", c.get("offset", 0.0)), clamp=clamp)
    name = doc.get("name") or Path(label).stem
    if head.target == "bone":
        for t in channels:
            if t.startswith(f"bone:{head.bone}:"):
                raise MappingError(f"{label}: bone '{head.bone}' receives both the head rotation and '{t}'")
    return Mapping(name=str(name), channels=list(channels.values()), head=head, source_file=label)


def load_json(path, ranges: dict[int, tuple[float, float]] | None = None, basis=None) -> Mapping:
    """Read a JSON mapping file; every error names the file (and the key)."""
    p = Path(path)
    if not p.is_file():
        raise MappingError(f"{p}: no such mapping file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MappingError(f"{p}: not valid JSON ({exc})") from exc
    except RecursionError:
        raise MappingError(f"{p}: not valid JSON (nested too deeply)") from None
    except OSError as exc:
        raise MappingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    return parse(doc, str(p), ranges, basis)


def to_json(m: Mapping) -> dict:
    """The JSON form of ``m`` (round-trips through ``parse``)."""
    chans = []
    for c in m.channels:
        d = {}
        if c.kind == "key":
            d["key"] = c.key_name
        else:
            d["bone"], d["axis"] = c.bone_axis
        if len(c.sources) == 1 and c.sources[0][1] == 1.0:
            d["source"] = c.sources[0][0]
        else:
            d["sources"] = {s: w for s, w in c.sources}
        if c.gain != 1.0:
            d["gain"] = c.gain
        if c.offset != 0.0:
            d["offset"] = c.offset
        if c.clamp != (None, None):
            d["clamp"] = list(c.clamp)
        chans.append(d)
    head = None if m.head.target == "none" else {"target": m.head.target, "bone": m.head.bone, "gain": m.head.gain}
    return {"facecore_mapping": 1, "name": m.name, "head": head, "channels": chans}


def fdt_ranges(fdt=None) -> dict[int, tuple[float, float]]:
    """FAP number -> (lower, upper) range in FAP units from the FDT (``facecore.fdt.load()`` by default)."""
    if fdt is None:
        try:
            from facecore import fdt as _fdt
        except ImportError as exc:  # the FDT module is part of the model stage
            raise MappingError(f"the FDT tables are not available ({exc})") from exc
        fdt = _fdt.load()
    ids = [int(k) for k in np.asarray(fdt.fap_ids).ravel()]
    rng = np.asarray(fdt.ranges, dtype=np.float64).reshape(len(ids), 2)
    return {k: (float(lo), float(hi)) for k, (lo, hi) in zip(ids, rng)}

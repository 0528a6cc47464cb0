"""Load what ``facecore retarget`` / the add-on's Apply consume: a FAP clip and, when the input is a
track, its head quaternions.

* ``CLIP.fap`` / ``.csv`` / ``.json``: read with ``facecore.fap.fapfile.read``; head rotation from FAPs 48-50.
* ``TRACK.npz``: ``facecore.track.trackfile.Track``. Its head rotation is the track's quaternion (camera
  frame, converted by ``mapping``, by default relative to the neutral head pose the FAP estimator measured,
  ``InputInfo.head_reference``); FAPs 48-50 come from ``rotation_deg``. The low-level FAPs come from
  the FAP stage's estimator (``facecore.fap.estimate.estimate``, which needs ``facecore.fdt``) and the ARKit
  weights from those FAPs (``facecore.fap.arkit``), as ``facecore fap --arkit`` writes them. Without the
  estimator the clip carries only head FAPs and the track's own expression coefficients of the ARKit units
  (``expression_names``) as ARKit weights, without a neutral (``InputInfo.notes`` says so).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mapping import ARKIT_NAMES
from .names import canonical

CLIP_SUFFIXES = (".fap", ".csv", ".json")
TRACK_SUFFIXES = (".npz",)
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")


class InputError(ValueError):
    """An input file that cannot be used; the message names the file."""


@dataclass
class InputInfo:
    path: str
    kind: str  # "clip", "track", "video"
    clip: object  # FapClip
    head_quaternion: np.ndarray | None = None  # (F, 4) camera-frame track quaternions, or None
    head_reference: np.ndarray | None = None  # (4,) camera-frame quaternion of the neutral head pose, or None
    track: object | None = None
    notes: list = field(default_factory=list)

    def stats(self) -> dict:
        c = self.clip
        src = self.track.confidence if self.track is not None else c.confidence  # the tracker's own
        conf = np.asarray(src, dtype=np.float64)
        if self.track is not None:
            tracked = float(np.mean(self.track.usable())) if self.track.n_frames else 0.0
        else:
            tracked = float(np.mean(c.mask.any(axis=1))) if c.n_frames else 0.0
        out = {"frames": int(c.n_frames), "fps": float(c.fps), "tracked_fraction": round(tracked, 4),
               "mean_confidence": round(float(np.nanmean(conf)), 4) if len(conf) else None}
        faces = self.track.meta.get("faces") if self.track is not None else None
        if isinstance(faces, dict):  # the detector saw several faces (Track.faces_warning)
            out["faces_in_view"] = faces
        return out


def kind_of(path) -> str:
    s = Path(path).suffix.lower()
    if s in CLIP_SUFFIXES:
        return "clip"
    if s in TRACK_SUFFIXES:
        return "track"
    if s in VIDEO_SUFFIXES:
        return "video"
    raise InputError(f"{path}: unknown input type '{s}' (expected a video, TRACK.npz or a .fap/.csv/.json clip)")


def clip_from_track_basic(track, name: str = ""):
    """A ``FapClip`` from a ``Track`` without the FAP estimator: FAPs 48-50 from ``rotation_deg`` (AU) and
    the ARKit weights from the expression coefficients named like ARKit units."""
    from facecore.fap.clip import N_FAPS, FapClip
    from facecore.fap.table import AU_RAD

    n = track.n_frames
    values = np.zeros((n, N_FAPS))
    mask = np.zeros((n, N_FAPS), dtype=bool)
    rd = np.asarray(track.rotation_deg, dtype=np.float64)
    ok = np.isfinite(rd).all(axis=1) & track.usable(0.0)
    values[ok, 47:50] = np.radians(rd[ok]) / AU_RAD
    mask[ok, 47:50] = True
    arkit, names = None, []
    exp_names = list(track.expression_names)
    canon = {canonical(e): i for i, e in enumerate(exp_names)}
    cols = [(a, canon[canonical(a)]) for a in ARKIT_NAMES if canonical(a) in canon]
    if cols:
        names = [a for a, _ in cols]
        arkit = np.asarray(track.expression, dtype=np.float64)[:, [i for _, i in cols]]
        arkit = np.where(ok[:, None], np.clip(arkit, 0.0, 1.0), np.nan)
    return FapClip(name=name or Path(track.video).stem or "track", fps=float(track.fps),
                   frames=np.asarray(track.frame), values=values, mask=mask,
                   confidence=np.nan_to_num(np.asarray(track.confidence, dtype=np.float64)),
                   arkit=arkit, arkit_names=names)


def from_track(track, path: str = "", notes: list | None = None, neutral: tuple[int, int] | None = None):
    """``(FapClip, head reference)`` for a ``Track``: the FAP estimator's clip with ARKit weights from its FAPs
    (what ``facecore fap --arkit`` writes) and the (4,) camera-frame quaternion of the neutral it measured, when
    available; else ``(clip_from_track_basic, None)``. ``neutral``: input frame range (inclusive) the estimator
    measures the neutral face on (default: its own choice)."""
    notes = notes if notes is not None else []
    basic = clip_from_track_basic(track, name=Path(path).stem if path else "")
    try:
        from facecore.fap import estimate as est
    except ImportError as exc:
        notes.append(f"FAP estimation is not available ({exc}); the clip carries head rotation and ARKit "
                     "weights only")
        return basic, None
    try:
        opts = est.EstimateOptions(arkit=True)
        if neutral is not None:
            opts.neutral = tuple(neutral)
        clip, report = est.estimate(track, options=opts, name=str(path) or None)
    except (ValueError, RuntimeError, ImportError, OSError) as exc:
        notes.append(f"FAP estimation failed ({exc}); the clip carries head rotation and the track's ARKit "
                     "coefficients only")
        return basic, None
    q = np.asarray(report.neutral.quaternion, dtype=np.float64)
    f = np.asarray(track.frame)[report.neutral.frames]
    notes.append(f"head rotation relative to the performer's neutral pose (frames {int(f.min())}..{int(f.max())}; "
                 "head frame 'camera' keeps the rotation to the camera)")
    return clip, (q if np.isfinite(q).all() else None)


def load(path, track_video=None, neutral: tuple[int, int] | None = None) -> InputInfo:
    """Load ``path`` (clip or TRACK.npz). A video needs ``track_video(path) -> Track`` (the tracker).
    ``neutral``: frame range of a neutral expression, used by the FAP estimator for tracks."""
    p = Path(path)
    kind = kind_of(p)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    notes: list = []
    if kind == "clip":
        from facecore.fap import fapfile

        try:
            clip = fapfile.read(p)
        except (ValueError, OSError) as exc:
            raise InputError(str(exc) if str(p) in str(exc) else f"{p}: {exc}") from exc
        if clip.n_frames == 0:
            raise InputError(f"{p}: the clip has no frames")
        if clip.arkit is None:
            try:
                from facecore.fap import arkit

                arkit.with_arkit(clip)
                notes.append("ARKit weights derived from the FAPs (facecore.fap.arkit)")
            except (ImportError, ValueError, OSError) as exc:
                notes.append(f"no ARKit weights ({exc})")
        return InputInfo(str(p), kind, clip, notes=notes)
    if kind == "track":
        from facecore.track.trackfile import Track

        try:
            track = Track.load(p)
        except ValueError as exc:
            raise InputError(str(exc)) from exc
        if track.n_frames == 0:
            raise InputError(f"{p}: the track has no frames")
        if track.faces_warning():
            notes.append(track.faces_warning())
        clip, ref = from_track(track, str(p), notes, neutral)
        return InputInfo(str(p), kind, clip, head_quaternion=np.asarray(track.quaternion, dtype=np.float64),
                         head_reference=ref, track=track, notes=notes)
    if track_video is None:
        raise InputError(f"{p}: tracking a video is not available in this build (facecore.track); "
                         "give a TRACK.npz or a .fap clip")
    track = track_video(p)
    if track.faces_warning():
        notes.append(track.faces_warning())
    clip, ref = from_track(track, str(p), notes, neutral)
    return InputInfo(str(p), "video", clip, head_quaternion=np.asarray(track.quaternion, dtype=np.float64),
                     head_reference=ref, track=track, notes=notes)

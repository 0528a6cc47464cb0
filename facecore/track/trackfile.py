"""The tracking result of one clip (``TRACK.npz``): what the tracker writes and the FAP stage reads.

Arrays are per *input* frame, in frame order; lost frames are included (their pose, coefficients and
landmarks are NaN). Units and frames (see DEVELOPERS.md):

* ``quaternion`` (F, 4) ``[w, x, y, z]`` and ``rotation_deg`` (F, 3) ``[pitch, yaw, roll]`` degrees: the head
  rotation R in ``X_cam = R @ X_head + T``; Euler angles relative to the frontal pose as defined in
  ``facecore.track.pose`` / DEVELOPERS.md.
* ``translation`` (F, 3): T in millimetres, camera frame (OpenCV: x right, y down, z forward).
* ``expression`` (F, K_exp): expression coefficients of the head model (``model.exp_names``).
* ``identity`` (K_id,): identity coefficients, fitted at initialisation, refined over the next good frames, then held.
* ``landmarks`` (F, 68, 2): the reported 68 landmarks, pixels: the model's points projected at the reported pose
  plus the performer's landmark offsets (``facecore.track.tracker``, step 7).
* ``confidence`` (F,) in [0, 1]; ``status`` (F,) int codes, see ``STATUS_NAMES``.
* ``focal_px``: the pinhole focal length used, pixels; principal point at ``(cx, cy)``, pixels.
* ``gaze`` (F, 2, 2) ``[yaw, pitch]`` radians per eye ``[left, right]`` (MPEG-4 sides: left = the face's own left,
  dlib 42-47): the eyeball rotation in the head frame, yaw > 0 towards the face's left, pitch > 0 down, 0 = along
  the face's forward axis (``facecore.track.gaze``); NaN where the eye was not measured (closed, too small, lost
  frame). ``gaze_confidence`` (F, 2) in [0, 1], 0 where NaN. Both are None in tracks written before gaze was
  estimated (such files load without them).
"""

from __future__ import annotations

import json
import shutil
import tempfile
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from facecore.paths import atomic_output, check_output

FORMAT_VERSION = 1
# frames below this tracker confidence (facecore.track.confidence) are flagged: the thesis' threshold; defined
# here, in the light track-file module, so that readers of tracks do not import OpenCV and SciPy for it
LOW_CONFIDENCE = 0.35
MAX_IMAGE_SIDE = 1 << 16  # pixels
# Model coefficients are in units of the model's basis (a unit = one basis step); values this large are corrupt data
MAX_COEFFICIENT = 1e3
STATUS_NAMES = ("ok", "low_confidence", "lost", "reinit")
STATUS_CODES = {name: i for i, name in enumerate(STATUS_NAMES)}
# which face the tracker follows when the detector sees several (facecore.track.tracker.Tracker._initialise)
FOLLOWED_FACE = ("the largest face the detector finds when the tracker (re)initialises; while tracking, the face "
                 "it started on")




def columns(k_exp: int) -> dict:
    """The per-frame arrays of a track: name -> (shape after the frame axis, dtype), as ``Track`` holds them."""
    return {"frame": ((), np.int64), "time": ((), np.float64), "status": ((), np.int8),
            "confidence": ((), np.float32), "quaternion": ((4,), np.float64), "rotation_deg": ((3,), np.float64),
            "translation": ((3,), np.float64), "expression": ((int(k_exp),), np.float32),
            "landmarks": ((68, 2), np.float32), "n_semantic": ((), np.int32), "n_silhouette": ((), np.int32),
            "n_interest": ((), np.int32), "gaze": ((2, 2), np.float32), "gaze_confidence": ((2,), np.float32)}


def faces_warning(meta) -> str | None:
    """A one-line warning when a track header's ``meta["faces"]`` (written by ``facecore.track.driver``) says the
    detector saw several faces, else None."""
    f = meta.get("faces") if isinstance(meta, dict) else None
    if not isinstance(f, dict):
        return None
    return (f"{f.get('max_in_view', 2)} faces in view (first at frame {f.get('first_frame', '?')}, "
            f"{f.get('frames_with_several', '?')} detection(s) with several): following {FOLLOWED_FACE}")


def _header_json(scalars: dict) -> np.ndarray:
    blob = json.dumps({**scalars, "format_version": FORMAT_VERSION, "status_names": list(STATUS_NAMES)})
    return np.frombuffer(blob.encode("utf-8"), dtype=np.uint8)


class TrackFileError(ValueError):
    """A TRACK.npz that is missing, unreadable or inconsistent; the message names the file."""


@dataclass
class Track:
    video: str
    fps: float
    width: int
    height: int
    focal_px: float
    frame: np.ndarray  # (F,) int64 input frame index
    time: np.ndarray  # (F,) float64 seconds
    status: np.ndarray  # (F,) int8 codes into STATUS_NAMES
    confidence: np.ndarray  # (F,) float32
    quaternion: np.ndarray  # (F, 4) float64 [w, x, y, z]
    rotation_deg: np.ndarray  # (F, 3) float64 [pitch, yaw, roll]
    translation: np.ndarray  # (F, 3) float64 mm, camera frame
    expression: np.ndarray  # (F, K_exp) float32
    identity: np.ndarray  # (K_id,) float32
    landmarks: np.ndarray  # (F, 68, 2) float32 px
    expression_names: list[str] = field(default_factory=list)
    principal_point: tuple[float, float] | None = None  # (cx, cy) px; None = image centre
    n_semantic: np.ndarray | None = None  # (F,) int32 correspondences kept per kind
    n_silhouette: np.ndarray | None = None
    n_interest: np.ndarray | None = None
    gaze: np.ndarray | None = None  # (F, 2, 2) float32 [yaw, pitch] rad per eye [left, right]; None in older tracks
    gaze_confidence: np.ndarray | None = None  # (F, 2) float32 in [0, 1]
    model_version: str = ""
    meta: dict = field(default_factory=dict)  # free-form, JSON-serialisable (settings, timings)

    @property
    def n_frames(self) -> int:
        return int(len(self.frame))

    @property
    def status_names(self) -> list[str]:
        return [STATUS_NAMES[int(s)] for s in self.status]

    def usable(self, min_confidence: float = LOW_CONFIDENCE) -> np.ndarray:
        """(F,) bool: frames with a pose and confidence >= ``min_confidence`` (default: the tracker's flag
        threshold, :data:`LOW_CONFIDENCE`)."""
        ok = np.isin(self.status, (STATUS_CODES["ok"], STATUS_CODES["reinit"]))
        return ok & (self.confidence >= min_confidence) & np.isfinite(self.quaternion).all(axis=1)

    def is_current(self) -> bool:
        """True when this track was made by this facecore version with the packaged head model, so a cached
        track may be reused instead of re-tracking."""
        import facecore
        from facecore import model

        return (self.meta.get("facecore_version") == facecore.__version__
                and self.model_version == model.load("tracking").version)

    def faces_warning(self) -> str | None:
        """A one-line warning when the header says the detector saw several faces (``faces_warning``)."""
        return faces_warning(self.meta)

    def made_from(self, video_sha256: str, settings: dict) -> bool:
        """True when this track is current (``is_current``) and its header says it was made from a video with
        these bytes (``meta["video_sha256"]``) with these tracker settings (``meta["settings"]``, see
        ``facecore.track.driver.tracker_settings``): the check before a cached track is reused."""
        return (self.is_current() and isinstance(self.meta, dict)
                and self.meta.get("video_sha256") == video_sha256 and self.meta.get("settings") == settings)

    def validate(self, path: str | Path = "<track>") -> None:
        """Check types, shapes and value ranges; raises ``TrackFileError`` naming ``path`` (and the frame)."""
        from facecore.video import FPS_MAX, FPS_MIN

        def number(name, integer=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, np.integer)) if integer else isinstance(v, (int, float, np.integer, np.floating))
            if isinstance(v, (bool, np.bool_)) or not ok:
                kind = "an integer" if integer else "a number"
                raise TrackFileError(f"{path}: '{name}' must be {kind}, got {v!r}")
            try:
                finite = bool(np.isfinite(float(v)))
            except OverflowError:  # an integer beyond float range
                finite = False
            if not finite:
                raise TrackFileError(f"{path}: '{name}' must be finite, got {str(v)[:40]}")
            return v

        if not isinstance(self.video, str):
            raise TrackFileError(f"{path}: 'video' must be a string, got {self.video!r}")
        if not isinstance(self.model_version, str):
            raise TrackFileError(f"{path}: 'model_version' must be a string, got {self.model_version!r}")
        if not isinstance(self.meta, dict):
            raise TrackFileError(f"{path}: 'meta' must be an object, got {type(self.meta).__name__}")
        if not (isinstance(self.expression_names, list) and all(isinstance(e, str) for e in self.expression_names)):
            raise TrackFileError(f"{path}: 'expression_names' must be a list of strings")
        fps = number("fps")
        if not FPS_MIN <= fps <= FPS_MAX:
            raise TrackFileError(f"{path}: 'fps' {fps!r} is outside {FPS_MIN:g}..{FPS_MAX:g} frames per second")
        for name in ("width", "height"):
            v = number(name, integer=True)
            if not 0 < v <= MAX_IMAGE_SIDE:
                raise TrackFileError(f"{path}: '{name}' {v} is outside 1..{MAX_IMAGE_SIDE} pixels")
        if not 0 < number("focal_px") <= 1e6:
            raise TrackFileError(f"{path}: 'focal_px' {self.focal_px!r} must be positive (pixels, at most 1e6)")
        if self.principal_point is not None:
            pp = self.principal_point
            if (not isinstance(pp, (tuple, list)) or len(pp) != 2 or any(
                    isinstance(c, bool) or not isinstance(c, (int, float)) or not np.isfinite(c) for c in pp)):
                raise TrackFileError(f"{path}: 'principal_point' must be two finite numbers (px), got {pp!r}")
        if not isinstance(self.frame, np.ndarray) or self.frame.ndim != 1:
            raise TrackFileError(f"{path}: 'frame' must be a 1-D array of frame numbers")
        n = self.n_frames
        shapes = {
            "frame": (n,), "time": (n,), "status": (n,), "confidence": (n,), "quaternion": (n, 4),
            "rotation_deg": (n, 3), "translation": (n, 3), "landmarks": (n, 68, 2),
        }
        if (self.gaze is None) != (self.gaze_confidence is None):
            raise TrackFileError(f"{path}: 'gaze' and 'gaze_confidence' must be given together")
        if self.gaze is not None:
            shapes.update({"gaze": (n, 2, 2), "gaze_confidence": (n, 2)})
        for name in ("frame", *shapes, "expression", "identity", "n_semantic", "n_silhouette", "n_interest"):
            arr = getattr(self, name)
            if arr is None and name.startswith("n_"):
                continue
            if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "iuf":
                raise TrackFileError(f"{path}: '{name}' must be a numeric array, got "
                                     f"{getattr(arr, 'dtype', type(arr).__name__)}")
            if name in shapes and arr.shape != shapes[name]:
                raise TrackFileError(f"{path}: '{name}' has shape {arr.shape}, expected {shapes[name]}")
        if self.expression.ndim != 2 or self.expression.shape[0] != n:
            raise TrackFileError(f"{path}: 'expression' has shape {self.expression.shape}, expected ({n}, K)")
        if self.identity.ndim != 1:
            raise TrackFileError(f"{path}: 'identity' has shape {self.identity.shape}, expected (K_id,)")
        if self.expression_names and len(self.expression_names) != self.expression.shape[1]:
            raise TrackFileError(f"{path}: {len(self.expression_names)} expression names for "
                                 f"{self.expression.shape[1]} coefficients")
        for name in ("frame", "status"):
            if getattr(self, name).dtype.kind not in "iu":
                raise TrackFileError(f"{path}: '{name}' must hold integers, got {getattr(self, name).dtype}")
        if n and (self.frame.min() < 0 or (np.diff(self.frame) <= 0).any()):
            i = int(np.argmax(np.diff(self.frame) <= 0)) + 1 if n > 1 and (np.diff(self.frame) <= 0).any() else 0
            raise TrackFileError(f"{path}: frame {int(self.frame[i])} (entry {i}): frame numbers must be "
                                 "non-negative and strictly increasing")
        if n and (self.status.min() < 0 or self.status.max() >= len(STATUS_NAMES)):
            raise TrackFileError(f"{path}: status codes outside 0..{len(STATUS_NAMES) - 1}")

        def finite_range(name, bound, allow_nan=True):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            a = a.reshape(1, -1) if name == "identity" else a.reshape(n, -1)
            if not a.size:
                return
            bad = np.isinf(a) | (np.abs(np.nan_to_num(a)) > bound) | (np.isnan(a) if not allow_nan else False)
            if bad.any():
                i = int(np.flatnonzero(bad.any(axis=1))[0])
                where = "" if name == "identity" else f" at frame {int(self.frame[i])}"
                raise TrackFileError(f"{path}: '{name}'{where} is out of range ({a[i][bad[i]][0]!r}; "
                                     f"expected finite, |value| <= {bound:g})")

        finite_range("time", 1e9, allow_nan=False)
        finite_range("confidence", 1.0, allow_nan=False)
        if n and np.asarray(self.confidence).min() < 0:
            raise TrackFileError(f"{path}: 'confidence' must lie within 0..1")
        finite_range("quaternion", 1.0 + 1e-6)
        finite_range("rotation_deg", 360.0)
        finite_range("translation", 1e7)
        finite_range("expression", MAX_COEFFICIENT)
        finite_range("identity", MAX_COEFFICIENT, allow_nan=False)
        finite_range("landmarks", 1e7)
        if self.gaze is not None:
            finite_range("gaze", np.pi)
            finite_range("gaze_confidence", 1.0, allow_nan=False)
            if n and np.asarray(self.gaze_confidence).min() < 0:
                raise TrackFileError(f"{path}: 'gaze_confidence' must lie within 0..1")

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz, compressed). Returns the path."""
        path = Path(path)
        self.validate(path)
        arrays = {}
        scalars = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                arrays[f.name] = v
            elif v is not None:
                scalars[f.name] = v
        arrays["header_json"] = _header_json(scalars)
        with atomic_output(path) as tmp:
            np.savez_compressed(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Track":
        path = Path(path)
        if not path.is_file():
            raise TrackFileError(f"{path}: no such track file")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError, EOFError ...
            raise TrackFileError(f"{path}: not a readable TRACK.npz ({exc})") from exc
        if "header_json" not in data:
            raise TrackFileError(f"{path}: not a facecore track file (no header)")
        try:
            header = json.loads(bytes(data.pop("header_json")).decode("utf-8"))
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise TrackFileError(f"{path}: corrupt header ({type(exc).__name__})") from exc
        if not isinstance(header, dict):
            raise TrackFileError(f"{path}: corrupt header (not a JSON object)")
        version = header.pop("format_version", None)
        if version != FORMAT_VERSION:
            raise TrackFileError(f"{path}: track format version {version}, this facecore reads {FORMAT_VERSION}")
        header.pop("status_names", None)
        names = {f.name for f in fields(cls)}
        kwargs = {k: v for k, v in {**header, **data}.items() if k in names}
        if isinstance(kwargs.get("principal_point"), list):
            kwargs["principal_point"] = tuple(kwargs["principal_point"])
        try:
            track = cls(**kwargs)
        except TypeError as exc:
            raise TrackFileError(f"{path}: missing fields ({exc})") from exc
        track.validate(path)
        return track

    def to_json_dict(self) -> dict:
        """The ``--json`` form: one entry per input frame (NaN becomes null)."""

        def clean(a):
            a = np.asarray(a, dtype=np.float64)
            return [None if not np.isfinite(x) else round(float(x), 6) for x in a.ravel()]

        frames = []
        for i in range(self.n_frames):
            lm = clean(self.landmarks[i])
            frames.append({
                "frame": int(self.frame[i]),
                "time": round(float(self.time[i]), 6),
                "status": STATUS_NAMES[int(self.status[i])],
                "confidence": round(float(self.confidence[i]), 6),
                "rotation_deg": clean(self.rotation_deg[i]),
                "quaternion": clean(self.quaternion[i]),
                "translation": clean(self.translation[i]),
                "expression": clean(self.expression[i]),
                "landmarks": [lm[j:j + 2] for j in range(0, len(lm), 2)],
            })
            if self.gaze is not None:
                g = clean(self.gaze[i])
                frames[-1]["gaze"] = [g[0:2], g[2:4]]
                frames[-1]["gaze_confidence"] = clean(self.gaze_confidence[i])
        return {
            "video": self.video, "fps": self.fps, "width": self.width, "height": self.height,
            "focal_px": self.focal_px, "expression_names": list(self.expression_names),
            "frames": frames,
        }


@dataclass
class TrackSummary:
    """What ``TrackWriter.close`` wrote: the file, its frame counts and its header (without loading the arrays)."""

    path: Path
    n_frames: int
    n_usable: int  # frames that ``Track.usable()`` (confidence >= LOW_CONFIDENCE) keeps
    focal_px: float
    meta: dict

    @property
    def usable_fraction(self) -> float:
        return self.n_usable / self.n_frames if self.n_frames else 0.0


class TrackWriter:
    """Writes a TRACK.npz frame by frame in memory that does not grow with the clip.

    ``append(values)`` takes one frame's values (a dict keyed like ``columns``); every ``chunk`` frames the
    buffer is validated (``Track.validate``, frame numbers increasing across chunks too) and appended to one raw
    spool file per array, an anonymous temporary file in ``path``'s folder (``tempfile.TemporaryFile``: no name
    in the folder, freed when closed or when the process dies, even by SIGKILL). ``close(identity, meta)``
    streams the spool into the compressed .npz (the same members ``Track.save`` writes) through
    ``atomic_output``, so nothing is at ``path`` until it is complete. Use as a context manager: an exception
    inside it aborts the file."""

    def __init__(self, path, *, video: str, fps: float, width: int, height: int, focal_px: float,
                 expression_names: list[str], model_version: str, principal_point=None, chunk: int = 256):
        self.path = check_output(path)
        self.spec = columns(len(expression_names))
        self.header = {"video": str(video), "fps": fps, "width": width, "height": height, "focal_px": focal_px,
                       "expression_names": list(expression_names), "model_version": model_version,
                       "principal_point": None if principal_point is None else tuple(principal_point)}
        self.chunk = int(chunk)  # small: the buffer and the validation's temporaries are what stays resident
        self.buf = {k: np.empty((self.chunk,) + shape, dt) for k, (shape, dt) in self.spec.items()}
        self.n = self.n_usable = self._i = 0
        self._last_frame = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._files = {k: tempfile.TemporaryFile(prefix=f".{self.path.stem}.", dir=self.path.parent)
                       for k in self.spec}

    @property
    def n_frames(self) -> int:
        """Frames appended so far."""
        return self.n + self._i

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.abort()  # after close() there is nothing left to drop

    def append(self, values: dict) -> None:
        i = self._i
        for k in self.spec:
            self.buf[k][i] = values[k]
        self._i += 1
        if self._i == self.chunk:
            self._flush()

    def _flush(self) -> None:
        m = self._i
        if not m:
            return
        part = {k: v[:m] for k, v in self.buf.items()}
        head = {k: v for k, v in self.header.items() if v is not None}
        t = Track(**head, **part, identity=np.zeros(0, np.float32))
        t.validate(self.path)
        if self._last_frame is not None and part["frame"][0] <= self._last_frame:
            raise TrackFileError(f"{self.path}: frame {int(part['frame'][0])} (entry {self.n}): frame numbers must "
                                 "be non-negative and strictly increasing")
        for k, f in self._files.items():
            f.write(np.ascontiguousarray(part[k]).tobytes())
        self.n += m
        self.n_usable += int(t.usable().sum())
        self._last_frame = int(part["frame"][-1])
        self._i = 0

    def close(self, identity, meta: dict | None = None) -> TrackSummary:
        """Write the .npz at ``path`` (``identity`` (K_id,), ``meta`` the free-form header) and return its summary."""
        self._flush()
        identity = np.asarray(identity, np.float32)
        meta = dict(meta or {})
        head = {k: v for k, v in self.header.items() if v is not None}
        if not self.n:
            raise TrackFileError(f"{self.path}: no frames to write")
        one = {k: v[:1] for k, v in self.buf.items()}  # a frame of the last chunk (validated): checks identity, meta
        Track(**head, **one, identity=identity, meta=meta).validate(self.path)
        with atomic_output(self.path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for k, (shape, dt) in self.spec.items():
                src = self._files[k]
                src.flush()
                src.seek(0)
                with z.open(f"{k}.npy", "w", force_zip64=True) as out:
                    np.lib.format.write_array_header_1_0(out, {"descr": np.lib.format.dtype_to_descr(np.dtype(dt)),
                                                               "fortran_order": False,
                                                               "shape": (self.n,) + shape})
                    shutil.copyfileobj(src, out, 1 << 20)
            for k, a in (("identity", identity), ("header_json", _header_json({**head, "meta": meta}))):
                with z.open(f"{k}.npy", "w") as out:
                    np.lib.format.write_array(out, a, allow_pickle=False)
        self.abort()
        return TrackSummary(self.path, self.n, self.n_usable, float(self.header["focal_px"]), meta)

    def abort(self) -> None:
        """Drop the spool (closing a temporary file deletes it; nothing is written at ``path``)."""
        for f in self._files.values():
            f.close()

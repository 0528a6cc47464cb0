"""The tracking result of one clip (``TRACK.npz``): what the tracker writes and the FAP stage reads.

Arrays are per *input* frame, in frame order; lost frames are included (their pose, coefficients and
landmarks are NaN). Units and frames (see DEVELOPERS.md):

* ``quaternion`` (F, 4) ``[w, x, y, z]`` and ``rotation_deg`` (F, 3) ``[pitch, yaw, roll]`` degrees: the head
  rotation R in ``X_cam = R @ X_head + T``; Euler angles relative to the frontal pose as defined in
  ``facecore.track.pose`` / DEVELOPERS.md.
* ``translation`` (F, 3): T in millimetres, camera frame (OpenCV: x right, y down, z forward).
* ``expression`` (F, K_exp): expression coefficients of the head model (``model.exp_names``).
* ``identity`` (K_id,): identity coefficients, fitted at initialisation and held.
* ``landmarks`` (F, 68, 2): the model's 68 landmarks projected into the image, pixels.
* ``confidence`` (F,) in [0, 1]; ``status`` (F,) int codes, see ``STATUS_NAMES``.
* ``focal_px``: the pinhole focal length used, pixels; principal point at ``(cx, cy)``, pixels.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
STATUS_NAMES = ("ok", "low_confidence", "lost", "reinit")
STATUS_CODES = {name: i for i, name in enumerate(STATUS_NAMES)}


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
    model_version: str = ""
    meta: dict = field(default_factory=dict)  # free-form, JSON-serialisable (settings, timings)

    @property
    def n_frames(self) -> int:
        return int(len(self.frame))

    @property
    def status_names(self) -> list[str]:
        return [STATUS_NAMES[int(s)] for s in self.status]

    def usable(self, min_confidence: float = 0.35) -> np.ndarray:
        """(F,) bool: frames with a pose and confidence >= ``min_confidence``."""
        ok = np.isin(self.status, (STATUS_CODES["ok"], STATUS_CODES["reinit"]))
        return ok & (self.confidence >= min_confidence) & np.isfinite(self.quaternion).all(axis=1)

    def is_current(self) -> bool:
        """True when this track was made by this facecore version with the packaged head model, so a cached
        track may be reused instead of re-tracking."""
        import facecore
        from facecore import model

        return (self.meta.get("facecore_version") == facecore.__version__
                and self.model_version == model.load("tracking").version)

    def validate(self, path: str | Path = "<track>") -> None:
        n = self.n_frames
        shapes = {
            "time": (n,), "status": (n,), "confidence": (n,), "quaternion": (n, 4),
            "rotation_deg": (n, 3), "translation": (n, 3), "landmarks": (n, 68, 2),
        }
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name))
            if arr.shape != shape:
                raise TrackFileError(f"{path}: '{name}' has shape {arr.shape}, expected {shape}")
        if self.expression.ndim != 2 or self.expression.shape[0] != n:
            raise TrackFileError(f"{path}: 'expression' has shape {self.expression.shape}, expected ({n}, K)")
        if self.expression_names and len(self.expression_names) != self.expression.shape[1]:
            raise TrackFileError(f"{path}: {len(self.expression_names)} expression names for "
                                 f"{self.expression.shape[1]} coefficients")
        if n and (self.status.min() < 0 or self.status.max() >= len(STATUS_NAMES)):
            raise TrackFileError(f"{path}: status codes outside 0..{len(STATUS_NAMES) - 1}")
        if not (self.fps > 0 and self.width > 0 and self.height > 0 and self.focal_px > 0):
            raise TrackFileError(f"{path}: fps, width, height and focal_px must be positive")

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
        scalars["format_version"] = FORMAT_VERSION
        scalars["status_names"] = list(STATUS_NAMES)
        arrays["header_json"] = np.frombuffer(json.dumps(scalars).encode("utf-8"), dtype=np.uint8)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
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
        except (ValueError, UnicodeDecodeError) as exc:
            raise TrackFileError(f"{path}: corrupt header ({exc})") from exc
        version = header.pop("format_version", None)
        if version != FORMAT_VERSION:
            raise TrackFileError(f"{path}: track format version {version}, this facecore reads {FORMAT_VERSION}")
        header.pop("status_names", None)
        names = {f.name for f in fields(cls)}
        kwargs = {k: v for k, v in {**header, **data}.items() if k in names}
        if kwargs.get("principal_point") is not None:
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
        return {
            "video": self.video, "fps": self.fps, "width": self.width, "height": self.height,
            "focal_px": self.focal_px, "expression_names": list(self.expression_names),
            "frames": frames,
        }

"""Pinhole camera model of the tracker.

Frames and units (DEVELOPERS.md): camera frame is OpenCV's (+x right, +y down, +z forward along the optical
axis), millimetres; image frame in pixels with the origin at the top-left pixel's centre, x right, y down.
A camera point ``X = (x, y, z)`` projects to ``u = f x / z + cx``, ``v = f y / z + cy``.

The focal length ``f`` (pixels) comes either from a horizontal field of view (default
``DEFAULT_FOV_DEG``; ``focal_source == "fov"``) or from the user (``focal_source == "user"``). The principal
point is the image centre ``((w - 1) / 2, (h - 1) / 2)`` unless overridden (``principal_source``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Horizontal field of view assumed when the focal length is unknown (typical webcam / phone front camera).
DEFAULT_FOV_DEG = 60.0


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    focal_px: float
    cx: float
    cy: float
    focal_source: str = "fov"  # "fov" (from fov_deg) or "user"
    principal_source: str = "centre"  # "centre" or "user"
    fov_deg: float | None = DEFAULT_FOV_DEG

    @classmethod
    def for_image(cls, width: int, height: int, *, focal_px: float | None = None,
                  fov_deg: float | None = None, principal_point: tuple[float, float] | None = None) -> "Camera":
        """Camera for a ``width`` x ``height`` image.

        ``focal_px`` (pixels) wins over ``fov_deg`` (horizontal field of view, degrees); with neither the
        default FOV ``DEFAULT_FOV_DEG`` is used. ``principal_point`` ``(cx, cy)`` in pixels, default image centre.
        """
        width, height = int(width), int(height)
        if width <= 0 or height <= 0:
            raise ValueError(f"camera: image size must be positive, got {width}x{height}")
        if focal_px is not None:
            if not (focal_px > 0 and math.isfinite(focal_px)):
                raise ValueError(f"camera: focal length must be a positive number of pixels, got {focal_px}")
            f, source, fov = float(focal_px), "user", None
        else:
            fov = DEFAULT_FOV_DEG if fov_deg is None else float(fov_deg)
            if not 1.0 <= fov <= 170.0:
                raise ValueError(f"camera: field of view must be within 1..170 degrees, got {fov}")
            f = (width / 2.0) / math.tan(math.radians(fov) / 2.0)
            source = "fov"
        if principal_point is None:
            cx, cy, psrc = (width - 1) / 2.0, (height - 1) / 2.0, "centre"
        else:
            cx, cy = (float(principal_point[0]), float(principal_point[1]))
            psrc = "user"
        return cls(width, height, f, cx, cy, source, psrc, fov)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (pixels)."""
        return np.array([[self.focal_px, 0.0, self.cx], [0.0, self.focal_px, self.cy], [0.0, 0.0, 1.0]])

    @property
    def principal_point(self) -> tuple[float, float]:
        return (self.cx, self.cy)

    def project(self, X_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame mm -> (N, 2) pixels. Points at z <= 0 give NaN."""
        X = np.asarray(X_cam, dtype=np.float64)
        z = X[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 1e-9, 1.0 / z, np.nan)
        out = np.empty(X.shape[:-1] + (2,))
        out[..., 0] = self.focal_px * X[..., 0] * inv + self.cx
        out[..., 1] = self.focal_px * X[..., 1] * inv + self.cy
        return out

    def project_head(self, R: np.ndarray, T: np.ndarray, X_head: np.ndarray) -> np.ndarray:
        """Project head-frame points (N, 3) mm with pose ``X_cam = R X_head + T`` to pixels (N, 2)."""
        return self.project(np.asarray(X_head) @ np.asarray(R).T + np.asarray(T))

    def normalised(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> normalised image coordinates ((u - cx) / f, (v - cy) / f)."""
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([(uv[..., 0] - self.cx) / self.focal_px, (uv[..., 1] - self.cy) / self.focal_px], axis=-1)

    def describe(self) -> dict:
        """JSON-serialisable description, including where the focal length came from."""
        return {
            "width": self.width, "height": self.height, "focal_px": self.focal_px, "cx": self.cx, "cy": self.cy,
            "focal_source": self.focal_source, "principal_source": self.principal_source, "fov_deg": self.fov_deg,
        }

"""Key-frames against drift: the first tracked frame plus a bounded pool of reliably tracked history frames.

Each key-frame keeps its grey image, its interest points (pixels) with their surface points (head frame) and its
pose. For the current frame the tracker matches the points of the first key-frame and of the most similar one
(smallest rotation from the predicted pose) into the current image, so errors do not accumulate as they do with
frame-to-frame matching alone. The pool holds at most ``capacity`` frames (memory is constant in clip length);
a frame joins when its confidence is high and its rotation differs by more than ``min_angle_deg`` from every
stored key-frame, replacing the oldest non-first key-frame when full.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .deformable import SurfacePoints
from .pose import rotation_angle_deg


@dataclass
class Keyframe:
    index: int
    gray: np.ndarray
    pts: np.ndarray  # (N, 2) px
    points: SurfacePoints
    R: np.ndarray
    T: np.ndarray
    confidence: float


class KeyframeStore:
    def __init__(self, capacity: int = 8, min_angle_deg: float = 8.0, min_confidence: float = 0.6):
        self.capacity = int(capacity)
        self.min_angle_deg = float(min_angle_deg)
        self.min_confidence = float(min_confidence)
        self.frames: list[Keyframe] = []

    def clear(self) -> None:
        self.frames.clear()

    def __len__(self) -> int:
        return len(self.frames)

    def offer(self, kf: Keyframe) -> bool:
        """Add ``kf`` if it qualifies (the first one always does). Returns True when stored."""
        if len(kf.pts) < 8:
            return False
        if not self.frames:
            self.frames.append(kf)
            return True
        if kf.confidence < self.min_confidence:
            return False
        if min(rotation_angle_deg(f.R, kf.R) for f in self.frames) < self.min_angle_deg:
            return False
        if len(self.frames) >= self.capacity:
            del self.frames[1]
        self.frames.append(kf)
        return True

    def select(self, R: np.ndarray, exclude_index: int | None = None, max_angle_deg: float = 35.0):
        """The first key-frame and the most similar other one (or None), as a list of 1-2 key-frames."""
        if not self.frames:
            return []
        out = [self.frames[0]] if rotation_angle_deg(self.frames[0].R, R) < max_angle_deg else []
        best, best_a = None, max_angle_deg
        for f in self.frames[1:]:
            if exclude_index is not None and f.index == exclude_index:
                continue
            a = rotation_angle_deg(f.R, R)
            if a < best_a:
                best, best_a = f, a
        if best is not None:
            out.append(best)
        return out

"""Aligned face samples from a video or a still image, only from frames the tracker/detector trusts.

``source="tracker"`` (default): :class:`facecore.track.tracker.Tracker` runs on every ``step``-th
frame of ``[start, stop)`` (it follows the face across a few skipped frames) and a frame is used
when the tracker fitted it (status ``"ok"``, or ``"reinit"``: the frame it (re)initialised on) with
a confidence at least ``min_confidence``; the landmarks are the tracker's 68 points, the view its
yaw (``rotation_deg[1]``, MPEG-4 sign: + = the head turns to its own left).
``bench/bench_recognize.py`` prints the time per frame.

A segment may open on any pose, so recognition starts the tracker differently from animation
(:func:`tracker_config`, :class:`RollSearch`): the first initialisation takes the first frame the
tracker can initialise at all (the re-initialisation yaw limit, no waiting for a near-frontal,
near-neutral frame: identity is refined over the following frames anyway and recognition only
needs the landmarks), and when the upright Haar cascades find no face the detector searches the
frame rotated in the image plane (a rolled head, as carphone's from frame 80 on, which the upright
cascades miss), with the landmarks located in the rotated frame and mapped back.

``source="landmarks"`` (no 3D model, yet not faster: it runs the detector on every sampled frame):
:class:`facecore.landmarks.video.VideoLandmarker` on the sampled frames; a frame is used only when
its shape passes the landmarker's loss test *and* the frontal Haar cascade finds a face on that
frame overlapping the landmarks' box (IoU >= 0.4): the landmarker alone can follow a tilted head
with a wrong shape that passes its own test, so a head the detector misses gives no sample. The view is
:func:`facecore.recognize.align.yaw_proxy`.

Still images: every face the detector finds, landmarks by the predictor from its box.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facecore.track.trackfile import LOW_CONFIDENCE

from .align import DEFAULT_SIZE, align, yaw_proxy

__all__ = ["FaceSample", "SampleSet", "RecognizeError", "RollSearch", "video_samples", "image_samples",
           "tracker_config", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp"}


class RecognizeError(RuntimeError):
    """A recognition input cannot be used (no trusted face, empty gallery, ...); names the file."""


@dataclass
class FaceSample:
    index: int          # frame index in the file (0 for an image)
    yaw: float          # degrees, MPEG-4 sign
    patch: np.ndarray   # (size, size) uint8 aligned grey face


@dataclass
class SampleSet:
    path: str
    samples: list = field(default_factory=list)
    frames_sampled: int = 0
    rejected: dict = field(default_factory=dict)  # reason -> count
    still: bool = False  # from a still image: its faces are all there is (no minimum frame count)

    def __len__(self):
        return len(self.samples)

    @property
    def patches(self) -> np.ndarray:
        return np.array([s.patch for s in self.samples])

    @property
    def yaws(self) -> np.ndarray:
        return np.array([s.yaw for s in self.samples], dtype=np.float64)

    @property
    def indices(self) -> np.ndarray:
        return np.array([s.index for s in self.samples], dtype=np.int64)

    def subset(self, start: int, stop: int) -> "SampleSet":
        """The samples whose frame index is in [start, stop)."""
        keep = [s for s in self.samples if start <= s.index < stop]
        return SampleSet(f"{self.path}[{start}:{stop}]", keep, len(keep), {}, self.still)


def _patch(image, landmarks, size):
    return np.clip(np.round(align(image, landmarks, size)), 0, 255).astype(np.uint8)


def _iou(a, b) -> float:
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0]) + 1)
    iy = max(0, min(a[3], b[3]) - max(a[1], b[1]) + 1)
    inter = ix * iy
    area = lambda r: (r[2] - r[0] + 1) * (r[3] - r[1] + 1)  # noqa: E731
    return inter / float(area(a) + area(b) - inter)


def tracker_config(**overrides):
    """The :class:`~facecore.track.tracker.TrackerConfig` recognition tracks with: the first
    initialisation accepts any pose the re-initialisation accepts (``init_max_yaw_deg =
    reinit_max_yaw_deg``) on the first frame it can fit (``init_patience = 0``: no wait for a
    near-frontal, near-neutral frame, which a short segment may never show)."""
    from facecore.track.tracker import TrackerConfig

    base = TrackerConfig()
    return TrackerConfig(**{"init_max_yaw_deg": base.reinit_max_yaw_deg, "init_patience": 0, **overrides})


class RollSearch:
    """Detector + landmark predictor for the tracker that also handle a face rolled in the image plane.

    ``detector(gray)`` returns the upright detector's boxes (frontal, then profile cascades, as the
    tracker's default); when it finds none, the frontal cascade runs on the frame rotated by each of
    ``angles_deg`` (smallest magnitude first; the first magnitude with a detection wins, best score),
    and the returned box is that face's square box turned back into the frame (pixels, dlib
    convention). ``predict(gray, box, mode)`` of a box this detector returned locates the landmarks
    in the frame rotated so that the face is upright: first at the angle the face was detected at,
    then at the roll of the eye line of those landmarks, until the roll changes by less than
    ``tol_deg`` (at most ``max_rounds`` rounds; an upright-cascade box of a rolled face gives a
    skewed shape that the next round straightens); the landmarks are mapped back into the frame.
    Any other box (the tracker's own, from its projected landmarks) goes to the predictor unchanged,
    as does every other attribute.
    """

    def __init__(self, predictor=None, detector=None, angles_deg=(15.0, 30.0, 45.0), tol_deg: float = 5.0,
                 max_rounds: int = 3):
        from facecore.landmarks import FaceDetector, ShapePredictor

        self.predictor = predictor if predictor is not None else ShapePredictor.load()
        self.upright = detector if detector is not None else FaceDetector()
        self.frontal = FaceDetector(profile_fallback=False)
        self.angles = tuple(float(a) for a in angles_deg)
        self.tol_deg = float(tol_deg)
        self.max_rounds = int(max_rounds)
        self._boxes = {}  # box key -> the angle (degrees) the face was detected at, for this frame's boxes
        self.last_angle = 0.0  # degrees: the image rotation of the last predict() of a detected box

    @staticmethod
    def _key(box):
        return tuple(np.round(np.asarray(box, float).ravel()[:4], 3))

    @staticmethod
    def _rotation(shape, angle):
        """Affine map (2x3) of the frame into a canvas (W, H) that holds the whole frame rotated by
        ``angle`` degrees (OpenCV's sense: positive = counter-clockwise on screen)."""
        import cv2

        h, w = shape[:2]
        M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle, 1.0)
        c, s = abs(M[0, 0]), abs(M[0, 1])
        W, H = int(np.ceil(h * s + w * c)), int(np.ceil(h * c + w * s))
        M[0, 2] += (W - w) / 2.0
        M[1, 2] += (H - h) / 2.0
        return M, (W, H)

    @staticmethod
    def _warp(image, M, size):
        import cv2

        return cv2.warpAffine(image, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def __call__(self, gray):
        import cv2

        self._boxes = {}
        found = [(d.score, 0.0, np.asarray(d.box, float)) for d in self.upright.detect(gray)]
        if found:
            for _, _, box in found:
                self._boxes[self._key(box)] = 0.0
            return [box for _, _, box in found]
        for mag in self.angles:
            for angle in (mag, -mag):
                M, size = self._rotation(gray.shape, angle)
                found += [(d.score, angle, M, np.asarray(d.box, float)) for d in self.frontal.detect(self._warp(gray, M, size))]
            if found:
                _, angle, M, rbox = max(found, key=lambda f: (f[0], -f[1]))
                centre = cv2.invertAffineTransform(M) @ np.array([(rbox[0] + rbox[2]) / 2.0,
                                                                  (rbox[1] + rbox[3]) / 2.0, 1.0])
                half = (rbox[2] - rbox[0]) / 2.0
                box = np.array([centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half])
                self._boxes[self._key(box)] = angle
                return [box]
        return []

    def _predict_at(self, image, angle, box=None, shape=None):
        """Landmarks (68, 2) px in the frame, located in the frame rotated by ``angle`` degrees from
        ``box`` (its centre and side carried into the rotated frame) or from the box of ``shape``
        (landmarks of an earlier round, px in the frame: recentres a box that sat off the face)."""
        import cv2

        M, size = self._rotation(image.shape, angle)
        if shape is not None and hasattr(self.predictor, "box_from_shape"):
            rbox = np.asarray(self.predictor.box_from_shape(shape @ M[:, :2].T + M[:, 2]), float)
        else:
            c = M @ np.array([(box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0, 1.0])
            half = (box[2] - box[0]) / 2.0
            rbox = np.array([c[0] - half, c[1] - half, c[0] + half, c[1] + half])
        lm = np.asarray(self.predictor.predict(self._warp(image, M, size), rbox, mode="subpixel"), float)
        inv = cv2.invertAffineTransform(M)
        return lm @ inv[:, :2].T + inv[:, 2]

    def predict(self, image, box, mode: str = "exact"):
        angle = self._boxes.get(self._key(box))
        if angle is None:
            return self.predictor.predict(image, box, mode=mode)
        box = np.asarray(box, float).ravel()[:4]
        lm = (np.asarray(self.predictor.predict(image, box, mode="subpixel"), float) if angle == 0.0
              else self._predict_at(image, angle, box=box))
        for _ in range(self.max_rounds - 1):
            d = lm[42:48].mean(axis=0) - lm[36:42].mean(axis=0)  # image-left eye -> image-right eye
            roll = float(np.degrees(np.arctan2(d[1], d[0])))
            if abs(roll - angle) < self.tol_deg:
                break
            angle = roll
            lm = self._predict_at(image, angle, shape=lm)
        self.last_angle = angle
        return np.round(lm).astype(np.int64) if mode == "exact" else lm

    def __getattr__(self, name):
        if name == "predictor":  # not set yet (e.g. while unpickling)
            raise AttributeError(name)
        return getattr(self.predictor, name)


def video_samples(path, *, start: int = 0, stop: int | None = None, step: int = 3,
                  source: str = "tracker", min_confidence: float = LOW_CONFIDENCE, size: int = DEFAULT_SIZE,
                  predictor=None, allow_empty: bool = False) -> SampleSet:
    """Aligned faces of the trusted frames among every ``step``-th frame of ``[start, stop)``.

    Raises FileNotFoundError / :class:`facecore.video.VideoError` (unreadable file, naming it) and
    :class:`RecognizeError` when no sampled frame has a trusted face (unless ``allow_empty``: then
    the empty set is returned, and recognising it answers "too few trusted frames (0)")."""
    from facecore import video

    if step < 1:
        raise ValueError("step must be >= 1")
    out = SampleSet(str(path))
    rej = out.rejected
    with video.open(path) as clip:
        n = clip.frame_count
        stop_ = n if stop is None else (min(stop, n) if n else stop)
        if start < 0 or (stop_ is not None and stop_ <= start):
            raise RecognizeError(f"{path}: empty frame range [{start}, {stop_}) (the video has {n} frames)")
        frames = clip.frames(start, stop_, step=step)
        if source == "tracker":
            from facecore.threads import opencv_threads
            from facecore.track.tracker import Tracker

            with opencv_threads(1):
                search = RollSearch(predictor)
                tr = Tracker(clip.width, clip.height, predictor=search, detector=search,
                             config=tracker_config())
                for f in frames:
                    out.frames_sampled += 1
                    r = tr.process(f)
                    if r.status not in ("ok", "reinit") or not (r.confidence >= min_confidence):
                        rej[r.status] = rej.get(r.status, 0) + 1
                        continue
                    out.samples.append(FaceSample(f.index, float(r.rotation_deg[1]),
                                                  _patch(f.image, r.landmarks, size)))
        elif source == "landmarks":
            from facecore.landmarks import FaceDetector
            from facecore.landmarks.video import VideoLandmarker, box_from_landmarks

            vl = VideoLandmarker(predictor, FaceDetector())
            frontal = FaceDetector(profile_fallback=False)
            for f in frames:
                out.frames_sampled += 1
                r = vl.process(f.image, f.index, f.time)
                if not r.found or r.reason:
                    rej["lost"] = rej.get("lost", 0) + 1
                    continue
                box = box_from_landmarks(r.subpixel)
                dets = [d for d in frontal.detect(f.image) if _iou(d.box, box) >= 0.4]
                if not dets:
                    rej["not detected"] = rej.get("not detected", 0) + 1
                    continue
                out.samples.append(FaceSample(f.index, yaw_proxy(r.subpixel), _patch(f.image, r.subpixel, size)))
        else:
            raise ValueError(f"unknown source {source!r} (use 'tracker' or 'landmarks')")
    if not out.samples and not allow_empty:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(rej.items())) or "no frames"
        raise RecognizeError(f"{path}: no trusted face in frames [{start}, {stop_}) "
                             f"({out.frames_sampled} sampled every {step}; {why})")
    return out


def image_samples(path, *, size: int = DEFAULT_SIZE, predictor=None, detector=None) -> SampleSet:
    """One sample per face the detector finds in a still image. RecognizeError if none."""
    import cv2

    from facecore.landmarks import FaceDetector, ShapePredictor

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise RecognizeError(f"{p}: cannot read as an image")
    predictor = predictor or ShapePredictor.load()
    detector = detector or FaceDetector()
    out = SampleSet(str(p), frames_sampled=1, still=True)
    for d in detector.detect(img):
        lm = predictor.predict(img, d.box, mode="subpixel")
        out.samples.append(FaceSample(0, yaw_proxy(lm), _patch(img, lm, size)))
    if not out.samples:
        raise RecognizeError(f"{p}: no face detected in the image")
    return out

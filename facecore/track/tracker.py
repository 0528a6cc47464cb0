"""The streaming face tracker: frames in, one ``FrameResult`` per frame out.

Per tracked frame (thesis method):

1. **Interest points** of the previous frame (corners on the face with surface points from back-projection onto
   the previous fitted mesh) and of up to two key-frames are matched into the frame with pyramidal LK
   (``facecore.track.interest``, ``facecore.track.keyframes``).
2. **Robust initial pose** from them: random 4-point POSIT hypotheses + the previous pose + a constant-velocity
   prediction, scored with the truncated rho, refined on the inliers (``facecore.track.ransac``,
   ``facecore.track.posit``).
3. **Semantic features**: the model's 68 landmarks projected at that pose (jaw landmarks on pose-dependent
   contour vertices) locate the ERT cascade: it runs from its mean shape in the box of the projected landmarks
   (``facecore.track.semantic``): no detector box.
4. **Silhouette features**: contour of the mesh map at that pose matched to image edges along its normals
   (``facecore.track.silhouette``, ``facecore.track.meshmap``).
5. **Hierarchical fit** of pose and expression on all correspondences (``facecore.track.fit``); identity is
   fitted at initialisation and refined over the next good frames, then held.
   The reported expression then has each eye's blink/wide units re-solved to the gap of its own lid landmarks
   (``facecore.track.lids``; the tracking state keeps the fit's).
6. **Confidence** ``w = exp(-mean rho)``, scaled down by a poor interest/silhouette match rate and zero on a
   blank picture or a flip (``facecore.track.confidence``); new corners are detected on the face for the next frame.
7. **Landmark offsets** of the performer (``facecore.track.lmoffset``), over the ``offset_frames`` good frames
   after the identity is fixed, then held: the reported 68 landmarks are the model's points plus these offsets
   (the model's landmark table cannot reproduce every performer's landmark layout).
   The fit does not use them; the reported rotation does (step 8), relative to the pose they were estimated at.
8. **Reported head rotation** (once ``RIGID_POSE_FRAMES`` frames of landmark offsets are in, with the offsets
   accumulated so far: estimated at the fitted pose, they take over from it without a jump): the fitted
   pose refined on the located landmarks alone, at the fitted shape plus the offsets, each landmark weighted by
   how little the expression can move it (``_rigid_pose``, ``fit.rigid_weight``: the weight halves at a
   displacement of one residual unit, ``FitConfig.unit_mm``): the rigid pose from the stable points. The fit on
   every cue trades a head pitch for a deformation (brows, nose base, mouth units) and carries the previous
   frame's pose in its interest points; its translation of the face centre is kept. The tracking state keeps
   the fit's pose.
9. **Reported values** are smoothed causally (``facecore.track.smoothing``, One-Euro on the pose about the face
   centre and on the expression by face region; ``output_min_cutoff_hz``, ``output_lag_mm``): the
   ``FrameResult`` carries the filtered pose and expression and the landmarks projected from them, while the fit
   of the next frame starts from the unfiltered state. The filter restarts at every (re)initialisation and loss.

Initialisation (and re-initialisation after a loss) detects the face, locates the landmarks from the box,
solves PnP on the fixed inner landmarks and fits the shape. The first initialisation waits for a near-frontal,
near-neutral frame (at most ``init_patience`` frames, then it takes the best it gets).

Memory is constant in clip length: the previous grey frame, its interest points and a bounded key-frame pool.
Units: pixels, millimetres, camera frame OpenCV, head frame MPEG-4, ``X_cam = R X_head + T`` (DEVELOPERS.md).
"""

from __future__ import annotations

import copy
import time as _time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..threads import single_threaded
from .priors import observable_exp_sigma
from .camera import Camera
from .confidence import confidence, has_texture, image_support, is_flip
from .deformable import DeformableModel, SurfacePoints
from .fit import KIND_INTEREST, KIND_SILHOUETTE, Correspondences, FitConfig, fit_frame, rigid_weight
from .gaze import EYE_ROWS, GazeStage
from .identity import IdentityAccumulator
from .interest import face_corners, match_lk
from .keyframes import Keyframe, KeyframeStore
from .lids import LidStage
from .lmoffset import LandmarkOffsets
from .meshmap import render
from .pose import matrix_to_euler, matrix_to_quat, quat_to_matrix, refine_pose
from .posit import solve_pnp
from .ransac import ransac_pose
from . import semantic
from .robust import unit_px
from .silhouette import match_silhouette
from .smoothing import PoseSmoother
from .trackfile import LOW_CONFIDENCE


class TrackerError(RuntimeError):
    """Bad input to the tracker (wrong image size or type); the message names the frame."""


# Fixed tracker constants: nothing outside this module sets them (what a caller may change is in TrackerConfig).
MAX_CORNERS = 100  # at most this many corners detected on the face for the next frame's interest points
N_HYPOTHESES = 48  # random 4-point poses per frame in the interest-point RANSAC (beside the predicted candidates)
MESHMAP_SCALE = 0.5  # mesh map rendered at half the image size: the silhouette search needs only its outline
SILHOUETTE_STEP_PX = 5.0  # pixels between silhouette samples along the rendered outline
WEIGHT_SEMANTIC = 1.0  # the detected landmarks set the scale of the correspondence weights
WEIGHT_JAW = 0.2  # extra factor on the jaw-outline landmarks 0..16 (pose-dependent contour points)
# silhouette weight: chosen on the Cycles-rendered held-out clips (rotation error) and real video (landmark jitter)
WEIGHT_SILHOUETTE = 0.4
WEIGHT_INTEREST = 1.0  # a tracked interest point counts as much as a detected landmark
INIT_MAX_PITCH_DEG = 30.0  # a first frame pitched further is a poor view for the identity (until init_patience)
INIT_MAX_EXPRESSION = 0.6  # largest expression coefficient of a first frame accepted as "near neutral"
INIT_T_SCALE = 4.0  # robust threshold factor of the first (identity) fit: the mean face is far from the performer's
EXP_OBSERVABILITY_FLOOR = 0.05  # per-unit expression priors from observability (facecore.track.priors)
MIN_MATCH_FRACTION = 0.35  # interest/silhouette match rate below which the confidence is scaled down
LOST_AFTER = 5  # consecutive low-confidence frames before declaring the face lost
OFFSET_SIGMA_MM = 3.0  # prior standard deviation of a per-performer landmark offset, mm
OFFSET_MIN_FRAMES = 3  # accumulated frames before the landmark offsets are solved
RIGID_POSE_FRAMES = 10  # accumulated offset frames before the reported rotation uses them (fewer: noisier offsets)


@dataclass
class TrackerConfig:
    fov_deg: float | None = None  # horizontal FOV for the default focal length (camera.DEFAULT_FOV_DEG)
    focal_px: float | None = None  # overrides fov_deg
    principal_point: tuple[float, float] | None = None
    fit: FitConfig = field(default_factory=lambda: FitConfig(beta_exp=4.0, beta_id=64.0, max_iters=6,
                                                                pose_iters=4, exp_temporal=2.0, shape_iters=2,
                                                                tol_deg=0.05, tol_mm=0.1,
                                                                unit_mm=5.0))
    use_silhouette: bool = True
    use_interest: bool = True
    init_max_yaw_deg: float = 25.0
    init_patience: int = 30  # frames to wait for a good first frame before accepting any
    reinit_max_yaw_deg: float = 50.0
    low_confidence: float = LOW_CONFIDENCE
    id_frames: int = 15  # good frames after initialisation that refine the identity
    landmark_offsets: bool = True  # per-performer landmark offsets after the identity (facecore.track.lmoffset)
    offset_frames: int = 30  # good frames (after the identity is fixed) that estimate them
    # causal One-Euro smoothing of the reported pose, expression and landmarks (facecore.track.smoothing); the fit
    # itself runs on the unfiltered state. Cutoff at rest (Hz), and how far (mm on the face) the reported pose may
    # trail a moving head: a larger lag smooths more
    output_min_cutoff_hz: float = 0.5
    output_lag_mm: float = 1.0
    seed: int = 0
    debug: bool = False  # keep per-frame feature positions in FrameResult (for overlays)


@dataclass
class FrameResult:
    index: int
    time: float
    status: str  # "ok" | "low_confidence" | "lost" | "reinit"
    confidence: float
    quaternion: np.ndarray  # (4,) [w, x, y, z], NaN when lost
    rotation_deg: np.ndarray  # (3,) [pitch, yaw, roll] degrees (facecore.track.pose convention)
    translation: np.ndarray  # (3,) mm, camera frame
    focal_px: float
    identity: np.ndarray  # (K_id,)
    expression: np.ndarray  # (K_exp,)
    landmarks: np.ndarray  # (68, 2) px, the model's landmarks projected, plus the performer's offsets (step 7)
    n_semantic: int = 0
    n_silhouette: int = 0
    n_interest: int = 0
    timings: dict = field(default_factory=dict)  # seconds per stage
    # with config.debug: "mesh_uv", "semantic", "silhouette", "interest" and "lids" (the lid stage's relocated 68
    # points, NaN rows for an eye it does not use)
    debug: dict = field(default_factory=dict)
    # faces the detector found in this frame when it ran ((re)initialisation, recovery; 0 = it did not run). With
    # several, the tracker takes the largest; while tracking it follows the face it started on.
    faces_detected: int = 0
    # eyeball rotation per eye [left, right] (MPEG-4 sides): [yaw, pitch] radians in the head frame, NaN where the
    # eye was not measured (closed, too small, no model eyes), and its confidence in [0, 1] (facecore.track.gaze)
    gaze: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    gaze_confidence: np.ndarray = field(default_factory=lambda: np.zeros(2))


def _default_predictor():
    from facecore.landmarks import ShapePredictor

    return ShapePredictor.load()


def _default_detector():
    """The landmark front end's Haar detector (``facecore.landmarks.detect``): grey image -> its faces' boxes, dlib
    convention ``[left, top, right, bottom]`` px."""
    from facecore.landmarks.detect import FaceDetector

    det = FaceDetector()

    def run(gray):
        return [np.asarray(d.box, float).ravel()[:4] for d in det.detect(gray)]

    return run


class Tracker:
    """Streaming tracker for one clip: ``Tracker(width, height).process(frame) -> FrameResult``."""

    def __init__(self, width: int, height: int, model: DeformableModel | None = None, predictor=None,
                 detector=None, config: TrackerConfig | None = None):
        self.cfg = config or TrackerConfig()
        if model is None:
            from facecore import model as head_model

            model = DeformableModel.from_head_model(head_model.load(resolution="tracking"))
        # per-unit expression priors (facecore.track.priors)
        model = replace(model, exp_sigma=observable_exp_sigma(model, EXP_OBSERVABILITY_FLOOR))
        self.model = model
        self.camera = Camera.for_image(width, height, focal_px=self.cfg.focal_px, fov_deg=self.cfg.fov_deg,
                                       principal_point=self.cfg.principal_point)
        self.predictor = predictor if predictor is not None else _default_predictor()
        self.detector = detector if detector is not None else _default_detector()
        self.rng = np.random.default_rng(self.cfg.seed)
        self.inner = SurfacePoints(model.lm_tri[17:], model.lm_bary[17:])
        self.lids = LidStage(model, SurfacePoints(model.lm_tri, model.lm_bary))
        head = model.extra.get("head_model")
        self.gaze = (GazeStage(head.eye_centres, head.pupils)
                     if hasattr(head, "eye_centres") and hasattr(head, "pupils") else None)
        self._eye_points = [SurfacePoints(model.lm_tri[list(r)], model.lm_bary[list(r)]) for r in EYE_ROWS]
        self._eye_mean = [pts.eval(model.mean) for pts in self._eye_points]  # the mean head's lid points, mm
        face_tri = ~model.artificial[model.triangles].any(axis=1)
        self.face_triangles = face_tri
        self.keyframes = KeyframeStore()
        self.identity = np.zeros(model.k_id)
        self.neutral = model.neutral()
        self.identity_fixed = False
        self.id_acc = IdentityAccumulator(model, self.cfg.fit.beta_id)
        self.lm_acc = LandmarkOffsets(68, sigma_mm=OFFSET_SIGMA_MM)
        self.lm_offset = np.zeros((68, 3))  # mm, head frame, the performer's landmark offsets
        self.smoother = PoseSmoother(self.inner.eval(self.neutral), self.inner.basis(model.exp_basis),
                                     np.arange(17, 68), self.cfg.output_min_cutoff_hz, self.cfg.output_lag_mm)
        self._frames_seen = 0
        self._state_shape = None
        self._reset_tracking()

    # ------------------------------------------------------------------ state
    def _reset_tracking(self):
        self.tracking = False
        self.R = self.T = None
        self.R_prev = self.T_prev = None
        self.a_exp = np.zeros(self.model.k_exp)
        self.prev_gray = None
        self.prev_pts = np.zeros((0, 2), np.float32)
        self.prev_surf = SurfacePoints.concat([])
        self.low_count = 0
        self.keyframes.clear()

    @property
    def initialised_once(self) -> bool:
        return self.identity_fixed or self.id_acc.n_frames > 0

    # ------------------------------------------------------------------ helpers
    def _gray(self, image, index):
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3):
            raise TrackerError(f"frame {index}: expected a uint8 (H, W) or (H, W, 3) image, got {img.dtype} "
                               f"{img.shape}")
        h, w = img.shape[:2]
        if (w, h) != (self.camera.width, self.camera.height):
            raise TrackerError(f"frame {index}: image is {w}x{h}, the tracker was set up for "
                               f"{self.camera.width}x{self.camera.height}")
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img

    def _shape(self, a_exp=None):
        """The shape of the current identity with ``a_exp`` (None: the tracking state's expression, whose shape is
        kept: each frame starts from the one the previous frame ended with)."""
        if a_exp is not None:
            return self.model.shape(neutral=self.neutral, a_exp=a_exp)
        last = self._state_shape
        if last is not None and last[0] is self.neutral and np.array_equal(last[1], self.a_exp):
            return last[2]
        V = self.model.shape(neutral=self.neutral, a_exp=self.a_exp)
        V.flags.writeable = False
        self._state_shape = (self.neutral, np.array(self.a_exp, float), V)
        return V

    def _landmark_points(self, V, R, T, offsets: bool = False) -> SurfacePoints:
        """The 68 semantic points at pose ``R, T`` (jaw on the outline); with the performer's landmark offsets
        when ``offsets`` (the reported landmarks; the fit uses the points without them)."""
        pts = SurfacePoints.concat([self.model.jaw_points(V, R, T), self.inner])
        return pts.with_offset(self.lm_offset) if offsets else pts

    def _project(self, pts: SurfacePoints, V, R, T):
        return self.camera.project_head(R, T, pts.eval(V))

    def _unit(self, T):
        return float(unit_px(self.camera.focal_px, T[2], self.cfg.fit.unit_mm))

    # ------------------------------------------------------------------ main entry
    def process(self, frame, index: int | None = None, time: float | None = None) -> FrameResult:
        """Track one frame: a ``facecore.video.Frame`` or a uint8 BGR/grey image (then give ``index``/``time``)."""
        if hasattr(frame, "image"):
            image, index, time = frame.image, frame.index, frame.time
        else:
            image = frame
            index = self._frames_seen if index is None else index
            time = float(index) if time is None else time
        gray = self._gray(image, index)
        self._frames_seen += 1
        t0 = _time.perf_counter()
        timings: dict = {}
        res = None
        self._faces_seen = 0
        self._lid_uv = None  # the frame's located lid landmarks (68, 2) px, set by _track
        with single_threaded():
            if self.tracking:
                res = self._track(gray, index, time, timings)
                if res is not None and res.status == "low_confidence":
                    res = self._try_recover(gray, index, time, timings, res)
            if res is None:
                res = self._initialise(gray, index, time, timings)
            if self.gaze is not None and res.status != "lost":
                # the eye outline: the reported landmarks (smooth, the model's lids); whether an eye is closed: the
                # lid landmarks located in this frame (the lid stage's), which follow a closing lid all the way
                located = None if res.status == "reinit" else self._lid_uv
                t = _time.perf_counter()
                res.gaze, res.gaze_confidence = self.gaze.estimate(
                    gray, res.landmarks, quat_to_matrix(res.quaternion), res.translation, self.camera,
                    self._eye_shift(), located)
                timings["gaze"] = _time.perf_counter() - t
        timings["total"] = _time.perf_counter() - t0
        res.timings = timings
        res.faces_detected = self._faces_seen
        return res

    def _eye_shift(self) -> np.ndarray:
        """(2, 3) mm, head frame, per eye [left, right]: how far the identity and the performer's landmark offsets
        move that eye's six lid landmarks from the mean head's, on average: the eyeball centre moves with them."""
        out = np.empty((2, 3))
        for e, (pts, mean, rows) in enumerate(zip(self._eye_points, self._eye_mean, EYE_ROWS)):
            d = pts.eval(self.neutral) - mean
            if self.cfg.landmark_offsets:
                d = d + self.lm_offset[list(rows)]
            out[e] = d.mean(axis=0)
        return out

    _STATE = ("tracking", "R", "T", "R_prev", "T_prev", "a_exp", "prev_gray", "prev_pts", "prev_surf",
              "low_count")

    def _try_recover(self, gray, index, time, timings, tracked: FrameResult) -> FrameResult:
        """On a low-confidence frame, re-initialise from a fresh detection and keep whichever is better."""
        saved = {k: getattr(self, k) for k in self._STATE}
        saved_kf = list(self.keyframes.frames)
        saved_smoother = copy.deepcopy(self.smoother)  # the tracked result already advanced it
        t_sub = {}
        alt = self._initialise(gray, index, time, t_sub)
        if alt.status != "reinit" and np.isfinite(tracked.landmarks).all() and hasattr(self.predictor, "box_from_shape"):
            # no detection (e.g. a rolled face for the frontal Haar cascade): restart the landmarks from the box
            # of the tracked landmarks, with a fresh PnP and expression
            for k, v in saved.items():
                setattr(self, k, v)
            self.smoother = copy.deepcopy(saved_smoother)
            # the box of the tracked (unfiltered) landmarks: the reported ones lag behind a fast move
            V = self._shape()
            lm = self._project(self._landmark_points(V, self.R, self.T, offsets=self.cfg.landmark_offsets), V,
                               self.R, self.T)
            box = np.asarray(self.predictor.box_from_shape(lm), float)
            alt = self._initialise(gray, index, time, t_sub, boxes=[box])
        timings["recover"] = sum(t_sub.values())
        if alt.status == "reinit" and alt.confidence > tracked.confidence:
            return alt
        for k, v in saved.items():
            setattr(self, k, v)
        self.keyframes.frames[:] = saved_kf
        self.smoother = saved_smoother
        return tracked

    # ------------------------------------------------------------------ results
    def _lost(self, index, time, timings) -> FrameResult:
        self.smoother.reset()
        nan = np.full
        return FrameResult(index, time, "lost", 0.0, nan(4, np.nan), nan(3, np.nan), nan(3, np.nan),
                           self.camera.focal_px, self.identity.copy(), nan(self.model.k_exp, np.nan),
                           nan((68, 2), np.nan), timings=timings)

    def _result(self, index, time, status, conf, V, counts, debug, a_report=None, pose_report=None) -> FrameResult:
        if status == "reinit":
            self.smoother.reset()
        # reported: the smoothed pose and expression (``a_report``: the expression to report instead of the
        # tracking state's, e.g. with the lid stage's lids) and the landmarks projected from them (the tracking
        # state self.R, self.T, self.a_exp stays unfiltered)
        R, T = (self.R, self.T) if pose_report is None else pose_report
        R, T, a_exp = self.smoother(time, R, T, self.a_exp if a_report is None else a_report)
        V = self._shape(a_exp)
        pts = self._landmark_points(V, R, T, offsets=self.cfg.landmark_offsets)
        lm = self._project(pts, V, R, T)
        r = FrameResult(index, time, status, float(conf), matrix_to_quat(R), matrix_to_euler(R),
                        T.copy(), self.camera.focal_px, self.identity.copy(), a_exp.copy(), lm,
                        counts.get("semantic", 0), counts.get("silhouette", 0), counts.get("interest", 0))
        if self.cfg.debug:
            debug["mesh_uv"] = self.camera.project_head(R, T, V)
            r.debug = debug
        return r

    # ------------------------------------------------------------------ initialisation
    def _initialise(self, gray, index, time, timings, boxes=None) -> FrameResult:
        t = _time.perf_counter()
        if boxes is None:
            boxes = self.detector(gray)
            self._faces_seen = max(getattr(self, "_faces_seen", 0), len(boxes))
        timings["detect"] = _time.perf_counter() - t
        if not boxes:
            self._reset_tracking()
            return self._lost(index, time, timings)
        box = max(boxes, key=lambda b: (b[2] - b[0]) * (b[3] - b[1]))
        t = _time.perf_counter()
        lm = np.asarray(self.predictor.predict(gray, box, mode="subpixel"), float)
        timings["landmarks"] = _time.perf_counter() - t
        t = _time.perf_counter()
        try:
            X = self.inner.eval(self.neutral)
            R, T, _, _ = solve_pnp(X, lm[17:], self.camera)
        except (ValueError, np.linalg.LinAlgError):
            return self._lost(index, time, timings)
        pitch, yaw, _ = matrix_to_euler(R)
        first = not self.initialised_once
        waited = self._frames_seen > self.cfg.init_patience
        max_yaw = self.cfg.init_max_yaw_deg if first else self.cfg.reinit_max_yaw_deg
        if R[2, 2] > 0 or abs(yaw) > max_yaw or (first and abs(pitch) > INIT_MAX_PITCH_DEG and not waited):
            timings["pose"] = _time.perf_counter() - t
            return self._lost(index, time, timings)
        a_exp = np.zeros(self.model.k_exp)
        V = self.neutral
        res = None
        for it in range(2):
            pts = self._landmark_points(V, R, T)
            lm2 = lm if it == 0 else semantic.locate(self.predictor, self.camera, gray, pts, V, R, T)
            if lm2 is None:
                return self._lost(index, time, timings)
            corr = semantic.correspondences(pts, lm2, WEIGHT_SEMANTIC, WEIGHT_JAW)
            # the first initialisation assumes a neutral face: identity and pose only (expression prior made
            # rigid); a non-neutral face then shows up as a poor fit of the inner landmarks and is waited out
            # The threshold is widened (INIT_T_SCALE) so that the jaw points of a face wider or narrower than the
            # mean still take part in the identity fit instead of being rejected as outliers.
            fcfg = (replace(self.cfg.fit, beta_exp=self.cfg.fit.beta_exp * 1e6,
                            T_rho=self.cfg.fit.T_rho * INIT_T_SCALE) if first else self.cfg.fit)
            try:
                res = fit_frame(self.model, corr, self.camera, R, T, a_exp, a_id=self.identity,
                                fit_identity=first, neutral=None if first else self.neutral, cfg=fcfg)
            except (ValueError, np.linalg.LinAlgError):
                return self._lost(index, time, timings)
            R, T, a_exp = res.R, res.T, res.a_exp
            if first:
                V = self.model.shape(a_id=res.a_id, a_exp=a_exp)
            else:
                V = self.model.shape(neutral=self.neutral, a_exp=a_exp)
        timings["fit"] = _time.perf_counter() - t
        # judged on the inner landmarks: the jaw correspondences are pose-dependent and unreliable before tracking
        conf = confidence(res.r2[17:], self.cfg.fit.T_rho)
        if first and not waited and (np.max(a_exp) > INIT_MAX_EXPRESSION or conf < self.cfg.low_confidence):
            return self._lost(index, time, timings)
        if conf < self.cfg.low_confidence * 0.5:
            return self._lost(index, time, timings)
        if first:
            self.identity = res.a_id
            self.neutral = self.model.neutral(self.identity)
            self.id_acc.add(corr, res.active, R, T, a_exp, self.camera)
        self.R, self.T, self.a_exp = R, T, a_exp
        self.R_prev, self.T_prev = R, T
        self.tracking = True
        self.low_count = 0
        V = self._shape()
        debug = {"semantic": corr.uv} if self.cfg.debug else {}
        self._new_interest(gray, V, index, res.confidence, timings)
        return self._result(index, time, "reinit", conf, V, {"semantic": int(res.active.sum())}, debug)

    # ------------------------------------------------------------------ tracking
    def _track(self, gray, index, time, timings) -> FrameResult | None:
        cfg = self.cfg
        V = self._shape()
        R, T = self.R, self.T
        parts = []
        debug = {}
        attempted = matched = 0
        # 1. interest points: previous frame + key-frames
        t = _time.perf_counter()
        if cfg.use_interest and len(self.prev_pts):
            p1, ok = match_lk(self.prev_gray, gray, self.prev_pts)
            attempted += len(ok)
            matched += int(ok.sum())
            if ok.any():
                parts.append(Correspondences.make(self.prev_surf.subset(np.flatnonzero(ok)), p1[ok], KIND_INTEREST,
                                                  WEIGHT_INTEREST))
            for kf in self.keyframes.select(R, exclude_index=None):
                init = self.camera.project_head(R, T, kf.points.eval(V))
                good = np.isfinite(init).all(axis=1)
                if good.sum() < 4:
                    continue
                q, ok2 = match_lk(kf.gray, gray, kf.pts[good], init=init[good].astype(np.float32))
                attempted += len(ok2)
                matched += int(ok2.sum())
                if ok2.any():
                    sel = np.flatnonzero(good)[ok2]
                    parts.append(Correspondences.make(kf.points.subset(sel), q[ok2], KIND_INTEREST,
                                                      WEIGHT_INTEREST))
        interest = Correspondences.concat(parts)
        timings["interest"] = _time.perf_counter() - t
        # 2. robust initial pose
        t = _time.perf_counter()
        cands = [(R, T)]
        if self.R_prev is not None:
            dR = R @ self.R_prev.T
            cands.append((dR @ R, T + (T - self.T_prev)))
        if len(interest) >= 8:
            try:
                rr = ransac_pose(interest.points.eval(V), interest.uv, self.camera, n_hypotheses=N_HYPOTHESES,
                                 candidates=cands, rng=self.rng, T_rho=cfg.fit.T_rho, unit_mm=cfg.fit.unit_mm,
                                 reference=(R, T), refine_iters=5)
                R0, T0 = rr.R, rr.T
            except (ValueError, np.linalg.LinAlgError):
                R0, T0 = R, T
        else:
            R0, T0 = R, T
        timings["ransac"] = _time.perf_counter() - t
        # the face must still be in the picture
        centre = self.camera.project(T0[None])[0]
        if not (np.isfinite(centre).all() and -0.1 * self.camera.width < centre[0] < 1.1 * self.camera.width
                and -0.1 * self.camera.height < centre[1] < 1.1 * self.camera.height):
            self._reset_tracking()
            return self._lost(index, time, timings)
        # 3. semantic features from the projected model
        t = _time.perf_counter()
        pts = self._landmark_points(V, R0, T0)
        lm = semantic.locate(self.predictor, self.camera, gray, pts, V, R0, T0)
        timings["landmarks"] = _time.perf_counter() - t
        if lm is None:
            self._reset_tracking()
            return self._lost(index, time, timings)
        inside = semantic.in_image(lm, self.camera.width, self.camera.height)
        if inside.mean() < 0.6:
            self._reset_tracking()
            return self._lost(index, time, timings)
        # 4. silhouette (mesh map at the initial pose)
        t = _time.perf_counter()
        sil = None
        mm = render(V, self.model.triangles, R0, T0, self.camera, scale=MESHMAP_SCALE, crop=True)
        if cfg.use_silhouette:
            sm = match_silhouette(gray, mm, self.model, step_px=SILHOUETTE_STEP_PX,
                                  search_px=2.0 * self._unit(T0))
            attempted += sm.n_samples
            matched += len(sm.uv)
            if len(sm.uv):
                sil = Correspondences.make(sm.points, sm.uv, KIND_SILHOUETTE, WEIGHT_SILHOUETTE)
                if cfg.debug:
                    debug["silhouette"] = sm.uv
        timings["silhouette"] = _time.perf_counter() - t
        sel = np.flatnonzero(inside)
        sem = semantic.correspondences(pts, lm, WEIGHT_SEMANTIC, WEIGHT_JAW, rows=sel)
        corr = Correspondences.concat([sem, sil, interest])
        if cfg.debug:
            debug["semantic"] = sem.uv
            debug["interest"] = interest.uv
        # 5. hierarchical fit
        t = _time.perf_counter()
        try:
            res = fit_frame(self.model, corr, self.camera, R0, T0, self.a_exp, a_id=self.identity,
                            neutral=self.neutral, cfg=cfg.fit, exp_prev=self.a_exp)
        except (ValueError, np.linalg.LinAlgError):
            self._reset_tracking()
            return self._lost(index, time, timings)
        # 5b. each eye's opening from its own lid landmarks (facecore.track.lids): reported, not fed back
        self._lid_uv = self.lids.relocate(self.predictor, gray, lm)
        a_report = self.lids.solve(res.a_exp, self.neutral, res.R, res.T, self.camera, self._lid_uv, inside)
        if cfg.debug:
            debug["lids"] = self._lid_uv
        timings["fit"] = _time.perf_counter() - t
        # 6. confidence (facecore.track.confidence): the fit's, scaled by the image support, zero on a textureless
        # picture or a flip
        conf = res.confidence * image_support(attempted, matched, MIN_MATCH_FRACTION)
        if not has_texture(gray, lm) or is_flip(res.R, R):
            conf = 0.0
        counts = res.kept_counts(corr.kind)
        if conf < cfg.low_confidence:
            self.low_count += 1
            if self.low_count >= LOST_AFTER or conf < 0.02:
                self._reset_tracking()
                r = self._lost(index, time, timings)
                r.confidence = float(conf)
                return r
            status = "low_confidence"
        else:
            self.low_count = 0
            status = "ok"
        self.R_prev, self.T_prev = self.R, self.T
        self.R, self.T, self.a_exp = res.R, res.T, res.a_exp
        V = self._shape()
        # 5a. the reported head pose: rigid, from the stable landmarks (step 8 of the module docstring)
        t = _time.perf_counter()
        pose_report = self._rigid_pose(sem, sel, res, V) if self._rigid_pose_ready() else None
        timings["fit"] += _time.perf_counter() - t
        # identity refinement over the first good frames
        if not self.identity_fixed and status == "ok":
            # interest points carry no identity information (their 3D points were back-projected onto the
            # current identity's mesh): semantic and silhouette correspondences only
            id_rows = res.active & (corr.kind != KIND_INTEREST)
            self.id_acc.add(corr, id_rows, self.R, self.T, self.a_exp, self.camera)
            if self.id_acc.n_frames >= 3:
                self.identity = self.id_acc.solve()
                self.neutral = self.model.neutral(self.identity)
                V = self._shape()
            if self.id_acc.n_frames >= cfg.id_frames:
                self.identity_fixed = True
        elif cfg.landmark_offsets and status == "ok" and self.lm_acc.n_frames < cfg.offset_frames:
            # the performer's landmark offsets over the next good frames, against the held identity
            act = res.active[:len(sem)].astype(float)
            self.lm_acc.add(sel, sem.points.eval(V), sem.uv, self.R, self.T,
                            self.camera, weight=act)
            if self.lm_acc.n_frames >= OFFSET_MIN_FRAMES:
                self.lm_offset = self.lm_acc.solve()
        # 6. new interest points for the next frame
        self._new_interest(gray, V, index, conf if status == "ok" else 0.0, timings)
        return self._result(index, time, status, conf, V, counts, debug, a_report, pose_report)

    def _rigid_pose_ready(self) -> bool:
        return self.cfg.landmark_offsets and self.lm_acc.n_frames >= RIGID_POSE_FRAMES

    def _rigid_pose(self, sem: Correspondences, rows: np.ndarray, res, V: np.ndarray):
        """``(R, T)`` (camera frame, mm): the fitted pose refined on the located landmarks ``sem`` (dlib numbers
        ``rows``) alone, at the fitted shape moved by the performer's landmark offsets, each landmark weighted by how
        little the expression moves it (``fit.rigid_weight``; half weight at one residual unit, ``unit_mm``), the
        fit's inliers only; ``V`` (V, 3) mm the fitted shape; None with fewer than six weighted landmarks. ``sem``
        are the first rows of the fit's correspondences, whose expression basis ``res.exp_pts`` holds."""
        pts = sem.points.with_offset(self.lm_offset[rows])
        w = sem.weight * res.active[:len(sem)] * rigid_weight(res.exp_pts[:len(sem)], self.model.exp_sigma,
                                                              self.cfg.fit.unit_mm)
        if np.count_nonzero(w) < 6:
            return None
        R, _, _, _ = refine_pose(res.R, res.T, pts.eval(V), sem.uv, self.camera, weights=w,
                                 T_rho=self.cfg.fit.T_rho, unit_mm=self.cfg.fit.unit_mm,
                                 iters=self.cfg.fit.pose_iters)
        # the rotation only: the face centre stays where the fit on every cue puts it
        c = self.smoother.centre
        return R, res.R @ c + res.T - R @ c

    def _new_interest(self, gray, V, index, conf, timings):
        t = _time.perf_counter()
        self.prev_gray = gray
        if not self.cfg.use_interest:
            timings["corners"] = _time.perf_counter() - t
            return
        spacing = max(3.0, 1.2 * self._unit(self.T))
        # mesh map of the face triangles over the face's box, eroded 5 px, corners, back-projection
        self.prev_pts, self.prev_surf = face_corners(gray, V, self.model.triangles, self.R, self.T, self.camera,
                                                     self.face_triangles, MAX_CORNERS, spacing)
        surf = self.prev_surf
        self.keyframes.offer(Keyframe(index, gray, self.prev_pts.copy(), surf, self.R.copy(), self.T.copy(), conf))
        timings["corners"] = _time.perf_counter() - t

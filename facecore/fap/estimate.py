"""From a tracked clip (TRACK.npz) to MPEG-4 FAPs (a :class:`FapClip`).

Per frame, in the head frame (mm): the expression displacement ``dS = S - S_id = E (e - e_n)``
(``E`` = the model's expression basis, ``e`` the tracker's expression coefficients, ``e_n`` the
neutral's, see :mod:`facecore.fap.neutral`), then the bounded least-squares fit of the FDT's FAP
displacement basis to it (:mod:`facecore.fap.solver`), warm-started from the previous frame.

FAPU scaling: the FDT basis is "mm per ONE FAP unit on the mean head". One FAP unit of the
performer is ``FAPU0_performer / 1024`` mm, so column k is scaled by ``FAPU0_perf[u_k] / FAPU0_mean[u_k]``
(FAPs in AU are not scaled). The FAP ranges (FAP units) are used as the bounds unchanged: FAP units are
already normalised to the face.

Head rotation FAPs 48-50 (pitch, yaw, roll in AU = 1e-5 rad) come from the tracked pose relative to
the neutral pose: with ``R = R_n @ R_rel`` (both head -> camera, ``R_n`` from the neutral frames),
``R_rel = Rx(pitch) Ry(yaw) Rz(roll)`` decomposed with the Euler convention of
:mod:`facecore.track.pose` (pitch > 0 head down, yaw > 0 to its own left, roll > 0 to its right).

Eyeball rotation FAPs 23-26 (yaw_l, yaw_r, pitch_l, pitch_r eyeball, AU = 1e-5 rad) are the track's ``gaze``
(``facecore.track.gaze``: per eye the eyeball's yaw, > 0 towards the face's own left, and pitch, > 0 down, in the
head frame) relative to the eye's resting gaze, as the head rotation is relative to the neutral pose: the MPEG-4
neutral face looks along its forward axis (mpeg4_facts §1.1), and where the tracker puts that axis for a real eye
(the model's eyeball centre against the performer's lids, a lash line darkening the top of the eye) differs from
performer to performer by a constant. The resting gaze is each angle's median over the frames the neutral names:
for the default "rest" neutral, every trusted frame with the eye measured (the resting face is each unit's median,
assuming a unit is active less than half of the time; so the gaze: the eyes look away from rest less than half of
the time), for "first", "auto" or a range, the neutral's frames (the performer is neutral there). An
eye the tracker did not measure in a frame (closed, too small, confidence 0) or a frame it does not trust gets
the value interpolated from the eye's measured neighbours, as an untrusted frame below; an eye's two FAPs are
present (masked in) when the track has gaze and that eye was measured in at least one frame, absent in a track
without gaze (``facecore.fap.arkit`` then gives the ``eyeLook*`` keys 0).

Frames the tracker does not trust (lost, low-confidence status, confidence below ``min_confidence``)
get confidence 0 in the clip and values interpolated from their trusted neighbours
(:mod:`facecore.fap.filter`), never solved from their coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from facecore.fap.neutral import Neutral, measure_neutral, neutral_fapu0
from facecore.fap import filter as ffilter
from facecore.fap import table
from facecore.fap.clip import N_FAPS, FapClip
from facecore.fap.solver import DEFAULT_RIDGE, BoxLSQ
from facecore.track.trackfile import LOW_CONFIDENCE

OBSERVABLE_EPS = 1e-9  # mm per FAP unit: an FDT column below this everywhere is unobservable


class EstimateError(ValueError):
    """Inputs that do not fit together (track vs model vs FDT); the message names the track."""


@dataclass
class EstimateOptions:
    neutral: object = "rest"  # "rest", "first", "auto" or (start, end) input frame numbers
    ridge: float = DEFAULT_RIDGE
    min_confidence: float = LOW_CONFIDENCE
    smooth: ffilter.SmoothSettings | None = field(default_factory=ffilter.SmoothSettings)
    vertex_weights: np.ndarray | None = None  # (V,) solver weights, see facecore.fap.solver
    arkit: bool = False  # also compute ARKit weights (facecore.fap.arkit)


@dataclass
class EstimateReport:
    neutral: Neutral
    fap_numbers: list  # FAPs solved by least squares
    unobservable: list  # FAPs of the FDT whose basis is zero on the model
    solved_frames: int
    untrusted_frames: int
    fapu0_mean: dict
    at_bound: dict = field(default_factory=dict)  # FAP -> fraction of solved frames at a range end (> 0 only)


def relative_rotation_au(quaternions: np.ndarray, q_neutral: np.ndarray) -> np.ndarray:
    """(F, 3) ``[pitch, yaw, roll]`` in AU (1e-5 rad) of each rotation relative to ``q_neutral``.

    ``quaternions`` (F, 4) ``[w, x, y, z]`` head -> camera; NaN rows give NaN. ``R_rel = R_n^T R``
    is decomposed as ``Rx(pitch) Ry(yaw) Rz(roll)`` by ``facecore.track.pose.matrix_to_euler``
    (applied to ``R0 @ R_rel``, since that function decomposes ``R0^T R``).
    """
    from facecore.track import pose

    Rn = pose.quat_to_matrix(q_neutral)
    out = np.full((len(quaternions), 3), np.nan)
    for i, q in enumerate(np.asarray(quaternions, dtype=np.float64)):
        if not np.isfinite(q).all() or np.linalg.norm(q) == 0:
            continue
        R_rel = Rn.T @ pose.quat_to_matrix(q)
        out[i] = np.radians(pose.matrix_to_euler(pose.R0 @ R_rel)) / table.AU_RAD
    return out


#: the eyeball FAPs (23-26, numbered by the FAP table) and where they sit in a track's gaze (F, 2, 2) array:
#: (eye: 0 left / 1 right, angle: 0 yaw / 1 pitch)
EYEBALL_FAPS = tuple(table.number(n) for n in ("yaw_l_eyeball", "yaw_r_eyeball", "pitch_l_eyeball",
                                               "pitch_r_eyeball"))
_GAZE_INDEX = ((0, 0), (1, 0), (0, 1), (1, 1))


def eyeball_au(track, trusted: np.ndarray, neutral_rows=None) -> tuple[list, np.ndarray]:
    """The eyeball FAPs of ``track.gaze`` (radians): ``(numbers, values (F, n))`` in AU (1e-5 rad), relative to
    each angle's median over the measured ``neutral_rows`` (row indices; all measured rows when none of them is
    measured or None), NaN where the eye was not measured (confidence 0) or ``trusted`` (F,) is False; a FAP
    whose eye was never measured (or a track without gaze) is left out."""
    gaze = getattr(track, "gaze", None)
    if gaze is None:
        return [], np.zeros((track.n_frames, 0))
    g = np.asarray(gaze, np.float64)
    c = np.asarray(track.gaze_confidence, np.float64)
    out = np.full((len(g), len(EYEBALL_FAPS)), np.nan)
    rest = np.zeros(len(g), bool)
    if neutral_rows is not None:
        rest[np.asarray(neutral_rows, int)] = True
    for j, (e, a) in enumerate(_GAZE_INDEX):
        ok = trusted & (c[:, e] > 0) & np.isfinite(g[:, e, a])
        if not ok.any():
            continue
        ref = float(np.median(g[ok & rest, e, a] if (ok & rest).any() else g[ok, e, a]))
        out[ok, j] = (g[ok, e, a] - ref) / table.AU_RAD
    keep = np.isfinite(out).any(axis=0)
    return [n for n, k in zip(EYEBALL_FAPS, keep) if k], out[:, keep]


class FapEstimator:
    """Per-clip precomputation: FAPU-scaled FDT basis, the solver's Gram matrix and the projection
    of the expression basis, so that a frame costs ``P @ (e - e_n)`` plus one small box QP."""

    def __init__(self, model, fdt, neutral: Neutral, n_exp: int, ridge: float = DEFAULT_RIDGE,
                 vertex_weights=None, name: str = "<track>"):
        basis = np.asarray(fdt.basis, dtype=np.float64)
        V = len(model.mean)
        if basis.ndim != 3 or basis.shape[1:] != (V, 3):
            raise EstimateError(f"{name}: FDT basis has shape {basis.shape}, the model has {V} vertices")
        ids = [int(x) for x in fdt.fap_ids]
        ranges = np.asarray(fdt.ranges, dtype=np.float64)
        self.fapu0 = dict(neutral.fapu0)
        # the FAPUs the FDT basis was measured with (its mean head)
        if isinstance(getattr(fdt, "fapu0", None), dict):
            self.fapu0_mean = {k: float(fdt.fapu0[k]) for k in table.FAPU_NAMES}
        else:
            self.fapu0_mean = neutral_fapu0(model, model.mean, fdt)
        keep, self.unobservable = [], []
        for j, num in enumerate(ids):
            if num in table.HEAD_ROTATION or num < 3:
                continue
            if np.abs(basis[j]).max() <= OBSERVABLE_EPS:
                self.unobservable.append(num)
                continue
            keep.append(j)
        if not keep:
            raise EstimateError(f"{name}: the FDT has no observable FAP")
        scale = np.ones(len(keep))
        for i, j in enumerate(keep):
            u = table.info(ids[j]).fapu0
            if u is not None:
                scale[i] = self.fapu0[u] / self.fapu0_mean[u]
        C = (basis[keep] * scale[:, None, None]).reshape(len(keep), -1).T
        self.fap_numbers = [ids[j] for j in keep]
        self.lo, self.hi = ranges[keep, 0], ranges[keep, 1]
        self.solver = BoxLSQ(C, self.lo, self.hi, ridge=ridge, vertex_weights=vertex_weights)
        self.P = self.solver.project(np.asarray(model.exp_basis[:n_exp], dtype=np.float64))  # (n, K)
        self.e_n = np.asarray(neutral.expression[:n_exp], dtype=np.float64)
        self.ranges = {ids[j]: (float(ranges[j, 0]), float(ranges[j, 1])) for j in range(len(ids))}

    def solve_frame(self, expression: np.ndarray) -> np.ndarray:
        """FAP values (n,) in FAP units, ``fap_numbers`` order, for one frame's coefficients."""
        return self.solver.solve_rhs(self.P @ (np.asarray(expression, dtype=np.float64) - self.e_n))


def _load_tables(model, fdt, name):
    if model is None:
        from facecore import model as hm

        try:
            model = hm.load("full")
        except (RuntimeError, OSError, KeyError, ValueError) as exc:  # ModelError is a RuntimeError
            raise EstimateError(f"{name}: cannot load the head model ({type(exc).__name__}: {exc})") from exc
    if fdt is None:
        try:
            from facecore import fdt as fdtmod
        except ImportError:
            raise EstimateError(f"{name}: the MPEG-4 face deformation table (facecore.fdt) is not available "
                                "in this build") from None
        try:
            fdt = fdtmod.load()
        except (RuntimeError, OSError, KeyError, ValueError) as exc:
            raise EstimateError(f"{name}: cannot load the FAP table ({type(exc).__name__}: {exc})") from exc
    return model, fdt


def estimate(track, model=None, fdt=None, options: EstimateOptions | None = None,
             name: str | None = None) -> tuple[FapClip, EstimateReport]:
    """FAPs of every frame of ``track`` (a :class:`facecore.track.trackfile.Track`).

    ``model``/``fdt`` default to ``facecore.model.load("full")`` / ``facecore.fdt.load()``. Returns
    the clip (frames = the track's frame numbers; smoothed unless ``options.smooth`` is None or
    disabled) and a report of what was done.
    """
    options = options or EstimateOptions()
    name = name or getattr(track, "video", "") or "<track>"
    model, fdt = _load_tables(model, fdt, name)
    K = track.expression.shape[1]
    if K > len(model.exp_basis):
        raise EstimateError(f"{name}: {K} expression coefficients, the model has {len(model.exp_basis)} units")
    names = list(getattr(track, "expression_names", []) or [])
    if names and tuple(names) != tuple(model.exp_names[:K]):
        raise EstimateError(f"{name}: the track's expression units ({names[:3]}...) are not the model's "
                            f"({list(model.exp_names[:3])}...)")
    neutral = measure_neutral(track, model, fdt, options.neutral, options.min_confidence, name)
    est = FapEstimator(model, fdt, neutral, K, options.ridge, options.vertex_weights, name)

    F = track.n_frames
    trusted = track.usable(options.min_confidence) & np.isfinite(track.expression).all(axis=1)
    values = np.zeros((F, N_FAPS))
    mask = np.zeros((F, N_FAPS), dtype=bool)
    cols = [n - 1 for n in est.fap_numbers]
    sol = np.full((F, len(cols)), np.nan)
    est.solver.reset()
    for f in np.flatnonzero(trusted):
        sol[f] = est.solve_frame(track.expression[f])
    rot = relative_rotation_au(track.quaternion, neutral.quaternion)
    rot[~trusted] = np.nan
    allcols = cols + [n - 1 for n in table.HEAD_ROTATION]
    raw = np.concatenate([sol, rot], axis=1)
    eye_faps, eyes = eyeball_au(track, trusted, None if neutral.method == "rest" else neutral.frames)
    allcols += [n - 1 for n in eye_faps]
    raw = np.concatenate([raw, eyes], axis=1)
    settings = options.smooth or ffilter.SmoothSettings(enabled=False)
    settings = ffilter.SmoothSettings(**{**settings.__dict__, "min_confidence": options.min_confidence})
    vals = ffilter.smooth_values(raw, float(track.fps), [c + 1 for c in allcols], trusted, settings, est.ranges)
    values[:, allcols] = vals
    mask[:, allcols] = True
    confidence = np.where(trusted, np.asarray(track.confidence, dtype=np.float64), 0.0)
    clip = FapClip(name=_clip_name(name), fps=float(track.fps), frames=np.asarray(track.frame), values=values,
                   mask=mask, fapu0=neutral.fapu0, confidence=confidence)
    if options.arkit:
        from facecore.fap import arkit

        clip.arkit = arkit.from_faps(clip)
        clip.arkit_names = list(arkit.NAMES)
    at_bound = {}
    if trusted.any():
        s_ok = sol[trusted]
        # a bound that is not 0 (a unidirectional FAP resting at 0 is not saturated)
        hit = ((s_ok <= est.lo) & (est.lo != 0)) | ((s_ok >= est.hi) & (est.hi != 0))
        at_bound = {n: float(fr) for n, fr in zip(est.fap_numbers, hit.mean(axis=0)) if fr > 0}
    report = EstimateReport(neutral=neutral, fap_numbers=est.fap_numbers, unobservable=est.unobservable,
                            solved_frames=int(trusted.sum()), untrusted_frames=int(F - trusted.sum()),
                            fapu0_mean=est.fapu0_mean, at_bound=at_bound)
    return clip, report


def _clip_name(name: str) -> str:
    from pathlib import Path

    stem = Path(str(name)).stem
    return stem or "facecore"

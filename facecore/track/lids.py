"""Lid stage: each eye's opening set from the located lid landmarks, after the frame's fit.

The frame's fit (``facecore.track.fit``) weighs the twelve eye landmarks against sixty other landmarks, the
silhouette, the interest points and a prior over all expression units, so a lid that closes in 2-3 frames comes
out only part closed. Here, per eye, the one quantity the landmarks measure well, the lid gap, is matched on its
own: the gap of the located landmarks (:func:`lid_gap`: mean over the two upper/lower pairs, 37-41 / 38-40 and
43-47 / 44-46, of the distance along the image normal of the eye's corner line) against the gap of the model's lid
points at the fitted pose, with the eye's ``eyeBlink*`` and ``eyeWide*`` units (antagonists: one signed closure,
blink > 0, wide < 0) re-solved and every other coefficient held. A gap is a difference of two points of one eye, so
a pose or brow error that moves the whole eye does not enter it.

The lid landmarks are the cascade's run a second time, started from its own result (:meth:`LidStage.relocate`):
started from its mean shape it leaves the lids part way towards the mean opening. The second run skips the
cascade's first ``RELOCATE_FIRST_STAGE`` stages (the coarse ones, which move a mean-shape start onto the face;
this start is on it already). On an eye it cannot see (a
closed eye: skin and one lash line) that second run can leave the eye altogether, the whole eye taken up towards
the brow with its lids apart; such a run moves the eye's corners, which a lid's travel does not, so an eye whose
corners moved more than ``MAX_CORNER_SHIFT`` of its width is not re-solved (it keeps the fit's lids, as an eye
with a point outside the picture does). The tracker reports the re-solved lids; its own state keeps the fit's,
so nothing else in the frame or the next one changes.

The model's gap is linear in each unit up to the projection, which is nearly affine over a lid's travel; it is
evaluated at 0 and 1 of each unit and interpolated. Units: pixels; model points mm, head frame.
"""

from __future__ import annotations

import numpy as np

from .deformable import DeformableModel, SurfacePoints

#: per eye (in the 68-point numbering): the corner pair and the two upper/lower lid pairs
EYES = (((36, 39), ((37, 41), (38, 40))), ((42, 45), ((43, 47), (44, 46))))
#: the closing and opening unit of each eye, in EYES' order (dlib's 36-41 is the face's right eye)
UNITS = (("eyeBlinkRight", "eyeWideRight"), ("eyeBlinkLeft", "eyeWideLeft"))
MIN_GAP_CHANGE_PX = 1e-3  # a unit that moves the projected gap less than this is not used
#: an eye's corners moved further than this fraction of its corner distance by the second cascade run: the run left
#: the eye (several times what the run moves them on real clips), so its lids are not used
MAX_CORNER_SHIFT = 0.25
#: the second cascade run starts at this stage of the cascade (bench/bench_fidelity.py's blink rows hold with it)
RELOCATE_FIRST_STAGE = 7


def corner_normal(c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """(2,) unit normal of an eye's corner line from ``c0`` to ``c1`` (px), pointing down in the image (from the
    upper lid to the lower)."""
    axis = c1 - c0
    n = np.array([-axis[1], axis[0]]) / (np.linalg.norm(axis) + 1e-12)
    return -n if n[1] < 0 else n


def lid_gap(pairs: np.ndarray, n: np.ndarray) -> float:
    """An eye's lid gap, px: the mean over its upper/lower lid pairs ``pairs`` (P, 2, 2) px (pair, (upper, lower),
    xy) of the lower point's offset from the upper along the corner line's normal ``n`` (:func:`corner_normal`)."""
    p = np.asarray(pairs, float)
    return float(np.mean((p[:, 1] - p[:, 0]) @ n))


class LidStage:
    """``LidStage(model, points)``: ``points`` are the model's 68 landmark points (SurfacePoints; only the eye
    rows are used)."""

    def __init__(self, model: DeformableModel, points: SurfacePoints):
        names = list(model.exp_names)
        self.units = [tuple(names.index(n) if n in names else -1 for n in pair) for pair in UNITS]
        self.lo = model.exp_lower
        self.hi = model.exp_upper
        rows = [np.array([i for pair in pairs for i in pair]) for _, pairs in EYES]
        self.points = [points.subset(r) for r in rows]
        self.basis = [p.basis(model.exp_basis) for p in self.points]  # (4, K, 3)

    @staticmethod
    def relocate(predictor, gray: np.ndarray, lm: np.ndarray) -> np.ndarray:
        """The lid landmarks to use: the cascade of ``predictor`` run again on ``gray``, started from its own
        result ``lm`` (68, 2) px (a cascade started from its mean shape leaves the lids part way towards the mean
        opening); ``lm`` itself when the predictor cannot start from a shape. An eye whose corners the second run
        moved more than ``MAX_CORNER_SHIFT`` of the eye's corner distance gets NaN in its six rows (the run left
        the eye; :meth:`solve` keeps that eye's fitted lids)."""
        lm = np.asarray(lm, float)
        if not hasattr(predictor, "predict_from_shape"):
            return lm
        out = np.asarray(predictor.predict_from_shape(gray, lm, mode="subpixel", first_stage=RELOCATE_FIRST_STAGE),
                         float)
        for (c0, c1), pairs in EYES:
            width = np.linalg.norm(lm[c1] - lm[c0])
            shift = max(np.linalg.norm(out[c] - lm[c]) for c in (c0, c1))
            if not shift <= MAX_CORNER_SHIFT * width:
                out[[c0, c1] + [i for p in pairs for i in p]] = np.nan
        return out

    def _bound(self, k: int, v: float) -> float:
        lo = 0.0 if self.lo is None else float(self.lo[k])
        hi = 1.0 if self.hi is None else float(self.hi[k])
        return float(np.clip(v, lo, hi))

    def solve(self, a_exp: np.ndarray, neutral: np.ndarray, R: np.ndarray, T: np.ndarray, camera,
              uv: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """``a_exp`` with each eye's blink/wide units re-solved to the gap of the located landmarks ``uv`` (68, 2)
        px; ``valid`` (68,) bool: landmarks that may be used (an eye with any of its six invalid or not finite is
        left as fitted). ``neutral`` (V, 3) mm: the identity shape; ``R, T`` the fitted pose."""
        a = np.asarray(a_exp, float).copy()
        for e, ((c0, c1), pairs) in enumerate(EYES):
            kb, kw = self.units[e]
            ids = [c0, c1] + [i for p in pairs for i in p]
            if kb < 0 or kw < 0 or not np.all(valid[ids]) or not np.isfinite(uv[ids]).all():
                continue
            n = corner_normal(uv[c0], uv[c1])
            g_obs = lid_gap(uv[[list(p) for p in pairs]], n)
            # model points of this eye with its blink and wide at zero, and each unit at 1
            a0 = a.copy()
            a0[kb] = a0[kw] = 0.0
            X0 = self.points[e].eval(neutral) + np.einsum("nkd,k->nd", self.basis[e], a0)

            def gap(X):
                return lid_gap(camera.project_head(R, T, X).reshape(2, 2, 2), n)  # pair, (upper, lower), xy

            g0 = gap(X0)
            gb = gap(X0 + self.basis[e][:, kb]) - g0  # < 0: the blink unit closes the gap
            gw = gap(X0 + self.basis[e][:, kw]) - g0  # > 0: the wide unit opens it
            d = g_obs - g0
            a[kb] = a[kw] = 0.0
            if d < 0 and gb < -MIN_GAP_CHANGE_PX:
                a[kb] = self._bound(kb, d / gb)
            elif d > 0 and gw > MIN_GAP_CHANGE_PX:
                a[kw] = self._bound(kw, d / gw)
        return a

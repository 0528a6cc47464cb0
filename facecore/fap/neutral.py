"""The performer's neutral face: which frames show it, the identity shape S_id, the neutral head pose and the
FAPUs measured on S_id (what ``facecore fap --neutral`` chooses).

MPEG-4 measures every displacement FAP relative to the *neutral face* (mpeg4_facts §1.1) and in units
of that face's own proportions (FAPUs, §1.2). The tracker reports per frame the identity coefficients
(held for the clip) and expression coefficients of the head model; its zero expression is the
*model's* neutral, which rarely matches a real performer's relaxed face exactly. So the neutral is
taken from the video:

* ``"rest"`` (default): the performer's resting face, from the frames the tracker fitted with the identity and
  landmark offsets it holds for the rest of the clip (:func:`settled_row`; the first frames of a track are fitted
  while the identity is still being refined, so their expression coefficients absorb identity error). Among the
  usable settled frames, the :data:`REST_FRACTION` (at least :data:`N_NEUTRAL`) closest to the resting face
  ``e_med`` are averaged, ``e_med`` being each expression unit's median over the settled frames (the resting face,
  assuming every unit is active less than half of the time; expressions come in bursts). "Closest" is measured as
  the FAPs read the face (:func:`fap_gram`): ``||D L (e_t - e_med)||^2`` with ``L`` the units' FAPs and ``D`` = 1 /
  each FAP's range width, so that every FAP counts by its share of its range, as in the FAP -> ARKit map. In mm^2 of
  displacement (``||E (e_t - e_med)||^2``) the units that move much skin (jaw, mouth opening) decide alone which
  frames are chosen, and the small motions (nose, cheeks, lip corners, brows) come out wherever those frames have
  them, off their resting values: read against such a neutral they show as expressions through most of the clip.
  Averaging frames, not taking each unit's median, keeps a combination of units the face actually showed: the
  units of the basis overlap, so per-unit statistics mix frames. A clip with fewer than :data:`N_NEUTRAL` usable
  settled frames uses all its usable frames.
* ``"first"`` (the thesis protocol: the performer starts neutral): the first
  :data:`N_NEUTRAL` usable frames whose confidence is at least :data:`WELL_TRACKED` (falling back to
  the first usable frames if fewer reach it).
* ``(start, end)``: a frame range the user names (input frame numbers, end exclusive); its usable
  frames are averaged.
* ``"auto"``: the most neutral stretch found automatically: among all windows of
  ``max(5, round(0.5 s * fps))`` consecutive usable frames, the one minimising
  ``mean_t ||E (e_t - e_med)||^2 + mean_t ||E (e_t - mean e)||^2`` (mm^2): closest to the clip's
  resting face plus the least motion within the window. ``e_med`` is each expression unit's median
  over the usable frames, i.e. the performer's resting face under the assumption that every unit is
  active less than half of the time (expressions come in bursts). Measuring the distance to the
  model's zero expression instead picks tracker-biased stretches (on cap12 a face close to the camera,
  whose neutral leaves larger FAPs over the clip than the median rule's or the first frames'). Both
  terms are computed in the 3-D displacement space of the expression basis ``E`` through its K x K
  Gram matrix.

The lids are the exception: the neutral's eye-closing units (``eyeBlink*``, :data:`facecore.track.lids.UNITS`) are 0
whatever the chosen frames show (every method). The tracker reports them from each eye's lid gap against the model's
open lids at the performer's identity (``facecore.track.lids``), so they already are closures from an open eye; a
resting performer's lids hang lower than that, and lower still while they look down. Against a neutral averaged over
resting frames, every frame whose lids are more open than that average reads as no blink (an ARKit weight cannot go
below 0), and the blink loses the lid motion of the resting face that it shares with a real blink
(``bench/bench_fidelity.py``'s amplitude rows). The eye-opening units (``eyeWide*``) keep the frames' value: lids
more open than the model's are the performer's eye shape, and would otherwise read as a wide eye at rest.

The neutral expression ``e_n`` is the mean of the chosen frames' expression coefficients (lids as above), so
``S_id = mean + id_basis . identity + exp_basis . e_n`` (mm, head frame) and every frame's
displacement is ``dS = S - S_id = exp_basis . (e - e_n)``. The neutral head rotation ``R_n`` is the
normalised mean of the chosen frames' quaternions (sign-aligned).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facecore.fap import table
from facecore.track.trackfile import LOW_CONFIDENCE

N_NEUTRAL = 10  # frames averaged for the "first" neutral, and the fewest the "rest" neutral averages
WELL_TRACKED = 0.6  # confidence a "well-tracked" frame needs for the "first" neutral
AUTO_WINDOW_S = 0.5
REST_FRACTION = 0.25  # share of the settled frames, closest to the resting face, averaged for the "rest" neutral


class NeutralError(ValueError):
    """No usable neutral frames (message names the track and the frames)."""


@dataclass
class Neutral:
    """The neutral calibration of one clip."""

    frames: np.ndarray  # (n,) row indices into the track's arrays
    method: str  # "rest", "first", "range", "auto"
    expression: np.ndarray  # (K,) neutral expression coefficients e_n
    quaternion: np.ndarray  # (4,) [w, x, y, z] neutral head rotation (head -> camera)
    shape: np.ndarray | None = None  # (V, 3) S_id in mm, head frame (filled by measure_neutral())
    fapu0: dict | None = None  # {"IRISD0": mm, ...} measured on S_id

    def describe(self, track_frames: np.ndarray | None = None) -> str:
        f = self.frames if track_frames is None else np.asarray(track_frames)[self.frames]
        return f"{self.method}: {len(f)} frames {int(f.min())}..{int(f.max())}"


def parse_range(spec: str) -> tuple[int, int]:
    """``"START:END"`` (input frame numbers, END exclusive) -> (start, end)."""
    try:
        a, b = spec.split(":")
        start, end = int(a), int(b)
    except ValueError:
        raise ValueError(f"neutral range must be START:END (frame numbers), got {spec!r}") from None
    if start < 0 or end <= start:
        raise ValueError(f"neutral range {spec!r} is empty or negative")
    return start, end


def mean_quaternion(q: np.ndarray) -> np.ndarray:
    """Normalised mean of unit quaternions (n, 4) after aligning their signs with the first."""
    q = np.asarray(q, dtype=np.float64)
    s = np.where((q @ q[0]) < 0, -1.0, 1.0)
    m = (q * s[:, None]).mean(axis=0)
    return m / np.linalg.norm(m)


def expression_gram(exp_basis: np.ndarray, k: int) -> np.ndarray:
    """K x K Gram matrix of the first ``k`` expression units (mm^2 per unit weight^2)."""
    E = np.asarray(exp_basis[:k], dtype=np.float64).reshape(k, -1)
    return E @ E.T


def fap_gram(model, fdt, k: int) -> np.ndarray:
    """K x K Gram matrix of the first ``k`` expression units as the FAPs read them, in (range fraction)^2 per unit
    weight^2: each unit's displacement (mm, mean head) solved for the FDT's low-level FAPs by least squares without
    bounds (with :mod:`facecore.fap.solver`'s relative ridge), each FAP divided by its range width."""
    from facecore.fap.solver import DEFAULT_RIDGE, BoxLSQ

    basis = np.asarray(fdt.basis, dtype=np.float64)
    ids = [int(x) for x in fdt.fap_ids]
    ranges = np.asarray(fdt.ranges, dtype=np.float64)
    keep = [j for j, num in enumerate(ids) if num >= 3 and num not in table.HEAD_ROTATION
            and np.abs(basis[j]).max() > 0 and ranges[j, 1] > ranges[j, 0]]
    C = basis[keep].reshape(len(keep), -1).T
    solver = BoxLSQ(C, ranges[keep, 0], ranges[keep, 1], ridge=DEFAULT_RIDGE)
    L = np.linalg.solve(solver.G, solver.project(np.asarray(model.exp_basis[:k], dtype=np.float64)))  # (n, k)
    DL = L / (ranges[keep, 1] - ranges[keep, 0])[:, None]
    return DL.T @ DL


def settled_row(track) -> int:
    """Row index from which the tracker's identity and landmark offsets were held fixed.

    The tracker (``facecore.track.tracker``) refines the identity over its first initialisation frame (status
    ``reinit``) and the next good frames (status ``ok``) up to ``id_frames`` in all, then estimates the performer's
    landmark offsets over the next ``offset_frames`` good frames (when ``landmark_offsets`` is on). Expressions
    fitted before that were fitted against a different identity or landmark model than the one the track file
    holds. The counts come from the track's ``meta["settings"]["config"]`` (the tracker's defaults when the track
    has none). Returns ``n_frames`` when the track never got there.
    """
    from facecore.track.tracker import TrackerConfig
    from facecore.track.trackfile import STATUS_CODES

    cfg = {"id_frames": TrackerConfig.id_frames, "offset_frames": TrackerConfig.offset_frames,
           "landmark_offsets": TrackerConfig.landmark_offsets}
    saved = ((track.meta or {}).get("settings") or {}).get("config") or {}
    cfg.update({k: saved[k] for k in cfg if k in saved})
    status = np.asarray(track.status)
    init = np.flatnonzero(status == STATUS_CODES["reinit"])
    first = int(init[0]) if len(init) else 0  # a track without an initialisation frame starts at row 0
    need = max(int(cfg["id_frames"]) - 1, 0) + (int(cfg["offset_frames"]) if cfg["landmark_offsets"] else 0)
    ok = first + 1 + np.flatnonzero(status[first + 1:] == STATUS_CODES["ok"])
    if need == 0:
        return first + 1
    return int(ok[need - 1]) + 1 if len(ok) >= need else len(status)


def _rest_frames(track, usable: np.ndarray, gram: np.ndarray) -> np.ndarray:
    """Rows of the "rest" neutral (see the module docstring); ``gram`` (K, K): the metric of the expression
    coefficients (:func:`fap_gram`)."""
    settled = usable & (np.arange(len(usable)) >= settled_row(track))
    if settled.sum() < N_NEUTRAL:  # too short a clip to wait for the tracker: all usable frames
        settled = usable
    rows = np.flatnonzero(settled)
    K = gram.shape[0]
    e = np.asarray(track.expression, dtype=np.float64)[rows, :K]
    d = e - np.median(e, axis=0)
    energy = np.einsum("fi,ij,fj->f", d, gram, d)  # squared distance to the resting face per frame
    n = max(N_NEUTRAL, int(np.ceil(REST_FRACTION * len(rows))))
    return np.sort(rows[np.argsort(energy, kind="stable")[:n]])


def choose_neutral_frames(track, method="rest", gram: np.ndarray | None = None,
                          min_confidence: float = LOW_CONFIDENCE, name: str = "<track>") -> tuple[np.ndarray, str]:
    """Row indices of the neutral frames and the method's name. ``method``: "rest", "first", "auto" or a
    ``(start, end)`` frame range. ``gram`` (K, K) is needed for "rest" (:func:`fap_gram`) and "auto"
    (:func:`expression_gram`)."""
    usable = track.usable(min_confidence) & np.isfinite(track.expression).all(axis=1)
    if not usable.any():
        raise NeutralError(f"{name}: no usable frame (all lost or below confidence {min_confidence})")
    if isinstance(method, (tuple, list)):
        start, end = int(method[0]), int(method[1])
        rows = np.flatnonzero(usable & (track.frame >= start) & (track.frame < end))
        if not len(rows):
            raise NeutralError(f"{name}: no usable frame in the neutral range {start}:{end} "
                                   f"(the track has frames {int(track.frame.min())}..{int(track.frame.max())})")
        return rows, "range"
    if method == "rest":
        if gram is None:
            raise ValueError("rest neutral selection needs the expression Gram matrix")
        return _rest_frames(track, usable, gram), "rest"
    if method == "first":
        good = np.flatnonzero(usable & (track.confidence >= WELL_TRACKED))
        if len(good) < N_NEUTRAL:
            good = np.flatnonzero(usable)
        return good[:N_NEUTRAL], "first"
    if method == "auto":
        if gram is None:
            raise ValueError("auto neutral selection needs the expression Gram matrix")
        return _auto_window(track, usable, gram), "auto"
    raise ValueError(f"unknown neutral method {method!r} (rest, first, auto or a (start, end) range)")


def _auto_window(track, usable: np.ndarray, gram: np.ndarray) -> np.ndarray:
    K = gram.shape[0]
    e = np.nan_to_num(np.asarray(track.expression, dtype=np.float64))[:, :K]
    rest = np.median(e[usable], axis=0)  # the resting face (see the module docstring)
    d = e - rest
    energy = np.einsum("fi,ij,fj->f", d, gram, d)  # ||E (e_t - e_med)||^2 per frame, mm^2
    W = max(5, int(round(AUTO_WINDOW_S * float(track.fps))))
    F = len(e)
    best, best_score = None, np.inf
    # sliding sums: spread = mean ||E(d_t - dbar)||^2 = mean ||E d_t||^2 - ||E dbar||^2
    csum_d = np.vstack([np.zeros(K), np.cumsum(d, axis=0)])
    csum_en = np.concatenate([[0.0], np.cumsum(energy)])
    csum_ok = np.concatenate([[0], np.cumsum(usable.astype(int))])
    for i in range(F - W + 1):
        if csum_ok[i + W] - csum_ok[i] != W:
            continue
        mean_en = (csum_en[i + W] - csum_en[i]) / W
        dbar = (csum_d[i + W] - csum_d[i]) / W
        spread = mean_en - float(dbar @ gram @ dbar)
        score = mean_en + spread
        if score < best_score:
            best, best_score = i, score
    if best is None:  # no window of consecutive usable frames: the frames closest to the resting face
        rows = np.flatnonzero(usable)
        return np.sort(rows[np.argsort(energy[rows], kind="stable")[:W]])
    return np.arange(best, best + W)


def open_lids(e_n: np.ndarray, names) -> np.ndarray:
    """A copy of the expression coefficients ``e_n`` (K,) with the eye-closing units (``eyeBlink*`` of
    :data:`facecore.track.lids.UNITS`, found by name among ``names``, the model's unit names) at 0: the neutral's lids
    (see the module docstring)."""
    from facecore.track.lids import UNITS

    out = np.array(e_n, dtype=np.float64)
    names = list(names)[:len(out)]
    for closing, _ in UNITS:
        if closing in names:
            out[names.index(closing)] = 0.0
    return out


def measure_neutral(track, model, fdt=None, method="rest", min_confidence: float = LOW_CONFIDENCE,
                    name: str = "<track>") -> Neutral:
    """Choose the neutral frames of ``track`` and compute S_id (mm, head frame) and the FAPUs on it.

    FAPUs come from ``fdt.fapu(S_id)`` when ``fdt`` provides it (the table the FDT basis was scaled
    with), else from the model's feature points (``facecore.fdt.fapu``).
    """
    K = min(track.expression.shape[1], len(model.exp_basis))
    gram = None
    if method == "auto":
        gram = expression_gram(model.exp_basis, K)
    elif method == "rest":
        if fdt is None:
            from facecore import fdt as fdtmod

            fdt = fdtmod.load()
        gram = fap_gram(model, fdt, K)
    rows, how = choose_neutral_frames(track, method, gram, min_confidence, name)
    e_n = open_lids(np.nanmean(np.asarray(track.expression[rows], dtype=np.float64), axis=0), model.exp_names)
    q_n = mean_quaternion(track.quaternion[rows])
    ident = np.asarray(track.identity, dtype=np.float64)
    S_id = model.shape(ident[: len(model.id_basis)], e_n[:K])
    fapu0 = neutral_fapu0(model, S_id, fdt)
    bad = [k for k, v in fapu0.items() if not (np.isfinite(v) and v > 0)]
    if bad:
        raise NeutralError(f"{name}: FAPU {bad} not positive on the neutral shape ({fapu0})")
    return Neutral(frames=rows, method=how, expression=e_n, quaternion=q_n, shape=S_id,
                   fapu0={k: float(v) for k, v in fapu0.items()})


def neutral_fapu0(model, shape: np.ndarray, fdt=None) -> dict:
    """FAPU0 distances (mm) of ``shape``: ``fdt.fapu(shape)`` when the table object has it (the
    synthetic one), else ``facecore.fdt.fapu(model, shape)`` (the packaged table's definition). Only the
    five distances are returned (no "AU")."""
    if fdt is not None and hasattr(fdt, "fapu"):
        out = fdt.fapu(shape)
    else:
        from facecore import fdt as fdtmod

        out = fdtmod.fapu(model, shape)
    return {k: float(out[k]) for k in table.FAPU_NAMES}

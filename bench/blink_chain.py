"""Where a blink's amplitude is lost between the eyelid landmarks and the ARKit weight (issue 12 item 3).

A diagnostic, from the cached peers (``bench/fidelity.py``)::

    .venv/bin/python bench/blink_chain.py [--clips cap12,cap13,carphone]

Tracks each clip with the defaults (``TrackerConfig(debug=True)``: no track cache), then ``facecore fap --arkit``
of that track, and follows each eye through the stages, per frame: dlib's per-frame detection (the peer), the
tracker's landmark cascade (``FrameResult.debug["semantic"]``), the lid stage's relocated lids (``debug["lids"]``,
``facecore.track.lids``), the tracked landmarks (the fitted model with the performer's offsets), the reported
``eyeBlink`` / ``eyeWide`` coefficients (the lid stage's), the eyelid FAPs 19-22 (``close_t/b_*_eyelid``, IRISD
units, from the neutral) and the ARKit ``eyeBlink``; MediaPipe's ``eyeBlink`` of the same eye beside. A landmark
set's lid gap (:func:`lid_gap`) is the mean over the eye's two upper/lower pairs of their distance along the image
normal of its corner line, in units of its corner distance (the lid stage's measure). Frames are split by
MediaPipe's blink of that eye: "peak" = at least ``PEAK_MP``, "rest" = below ``REST_MP``. Per stage it prints the
median at rest and at the peaks, the least-squares slope on MediaPipe's blink over all frames (the amplitude row's
statistic; lid gaps fall as the eye closes) and Pearson r; then how the ARKit slope splits between the peak
frames and the rest (their shares of the covariance with MediaPipe and of MediaPipe's variance), how often the ARKit
blink is 0, and the neutral's lid coefficients. dlib's 36-41 is the face's right eye (MediaPipe's and facecore's
``eyeBlinkRight``). Frames: the tracker usable (confidence >= ``fidelity.MIN_CONFIDENCE``) with a FAP frame, its
cascade saw all 68 points, the lid stage used the eye, and both peers found the face. Peers are measured against,
never fitted to.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fidelity  # noqa: E402

from facecore.fap import table  # noqa: E402
from facecore.track import lids  # noqa: E402
from facecore.track.gaze import opening  # noqa: E402

#: per eye (the lid stage's, ``facecore.track.lids``): the ARKit side, dlib's corner pair and upper/lower lid pairs,
#: the FAP numbers of its upper/lower lid
EYES = tuple((blink[len("eyeBlink"):], corners, pairs,
              tuple(table.number(f"close_{tb}_{blink[len('eyeBlink')].lower()}_eyelid") for tb in "tb"))
             for (corners, pairs), (blink, _) in zip(lids.EYES, lids.UNITS))
PEAK_MP = 0.35
REST_MP = 0.2


def lid_gap(P: np.ndarray, corners, pairs) -> np.ndarray:
    """(F,) lid gap over corner distance of (F, 68, 2) image points: ``facecore.track.gaze.opening`` of the eye with
    corners ``corners`` and (upper, lower) lid pairs ``pairs``."""
    (up0, lo0), (up1, lo1) = pairs
    rows = [corners[0], up0, up1, corners[1], lo1, lo0]
    return np.array([opening(p[rows]) for p in np.asarray(P, dtype=np.float64)])


def split(y: np.ndarray, x: np.ndarray, part: np.ndarray) -> tuple[float, float]:
    """How much the frames ``part`` (bool) carry of the least-squares slope of ``y`` on ``x``: their share of the
    covariance and their share of x's variance (each over all frames)."""
    dx, dy = x - x.mean(), y - y.mean()
    return float((dx[part] * dy[part]).sum() / (dx * dy).sum()), float((dx[part] ** 2).sum() / (dx ** 2).sum())


def run_tracker(path: Path):
    """The track of ``path`` with the defaults and per frame index its debug (cascade (68, 2) or None, lids (68, 2))."""
    from facecore.track.driver import track_video
    from facecore.track.tracker import Tracker, TrackerConfig
    from facecore import video as fvideo

    with fvideo.open(path) as clip:
        tr = Tracker(clip.width, clip.height, config=TrackerConfig(debug=True))
    seen = {}
    process = tr.process

    def recording(frame, *args, **kw):
        r = process(frame, *args, **kw)
        sem, lids = r.debug.get("semantic"), r.debug.get("lids")
        seen[int(r.index)] = (np.asarray(sem, float) if sem is not None and len(sem) == 68 else None,
                              None if lids is None else np.asarray(lids, float))
        return r

    tr.process = recording
    return track_video(path, tracker=tr), seen


def chain(name: str) -> str:
    from facecore.fap import estimate

    path = fidelity.clip_path(name)
    pe = fidelity.peers(path)
    track, seen = run_tracker(path)
    clip, rep = estimate.estimate(track, options=estimate.EstimateOptions(arkit=True), name=str(path))
    rows = np.flatnonzero(track.usable(fidelity.MIN_CONFIDENCE) & (clip.confidence > 0))
    fr = np.asarray(track.frame, dtype=np.int64)
    rows = np.array([i for i in rows if seen.get(int(fr[i]), (None, None))[0] is not None
                     and seen[int(fr[i])][1] is not None], dtype=np.int64)
    ok = pe["mp_ok"][fr[rows]].astype(bool) & pe["dlib_ok"][fr[rows]].astype(bool)
    rows = rows[ok]
    f = fr[rows]
    mpn = [str(n) for n in pe["mp_blend_names"]]
    names = list(track.expression_names)
    sets = {"dlib (peer)": pe["dlib_landmarks"][f].astype(np.float64),
            "cascade": np.array([seen[int(i)][0] for i in f]), "lid stage lids": np.array([seen[int(i)][1] for i in f]),
            "tracked": np.asarray(track.landmarks[rows], dtype=np.float64)}
    e_n = rep.neutral.expression
    lines = [f"{name}: {len(f)} frames; neutral {rep.neutral.describe(track.frame)}"]
    for side, corners, pairs, (f_top, f_bot) in EYES:
        mp = pe["mp_blendshapes"][f, mpn.index("eyeBlink" + side)].astype(np.float64)
        stages = {f"{k} gap": lid_gap(P, corners, pairs) for k, P in sets.items()}
        kb, kw = names.index("eyeBlink" + side), names.index("eyeWide" + side)
        stages["eyeBlink coefficient"] = np.asarray(track.expression[rows, kb], dtype=np.float64)
        stages["eyeWide coefficient"] = np.asarray(track.expression[rows, kw], dtype=np.float64)
        for num in (f_top, f_bot):
            stages[f"FAP {num} {table.info(num).name}"] = clip.values[rows, num - 1]
        ark = clip.arkit[rows, list(clip.arkit_names).index("eyeBlink" + side)]
        stages["ARKit eyeBlink"] = ark
        stages["MediaPipe eyeBlink"] = mp
        use = np.isfinite(np.column_stack(list(stages.values()))).all(axis=1)
        peak, rest = use & (mp >= PEAK_MP), use & (mp < REST_MP)
        lines.append(f"  eye {side} (dlib {corners[0]}-{corners[0] + 5}): {use.sum()} frames, {peak.sum()} with "
                     f"MediaPipe's blink >= {PEAK_MP}, {rest.sum()} below {REST_MP}; gaps in corner distances")
        lines.append(f"    {'stage':32s} {'rest':>9s} {'peak':>9s} {'change':>9s} {'slope':>9s} {'r':>6s}")
        for k, v in stages.items():
            pk = np.median(v[peak]) if peak.any() else np.nan
            rs = np.median(v[rest]) if rest.any() else np.nan
            lines.append(f"    {k:32s} {rs:9.3f} {pk:9.3f} {pk - rs:+9.3f} {fidelity.slope(v[use], mp[use]):+9.3f} "
                         f"{fidelity.pearson(v[use], mp[use]):+6.2f}")
        cov, var = split(ark[use], mp[use], peak[use])
        lines.append(f"    ARKit slope: the peak frames carry {cov:.2f} of the covariance and {var:.2f} of "
                     f"MediaPipe's variance; ARKit eyeBlink is 0 on {np.mean(ark[use] <= 0):.2f} of the frames; "
                     f"neutral eyeBlink {e_n[kb]:.3f} eyeWide {e_n[kw]:.3f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    return fidelity.chain_main("blink_chain", "each eye's blink through the stages: landmarks, lid stage, FAPs, "
                               "ARKit", chain, argv)


if __name__ == "__main__":
    sys.exit(main())

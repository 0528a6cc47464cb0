"""Video face recognition (facecore.recognize): accuracy and time on the sample clips.

Protocol (as tests/test_recognize.py): each clip tracked once (facecore.track; every 4th frame of
cap12 and cap13, every 2nd of carphone), samples cut into segments by frame index. Gallery: "A" =
cap12 frames 0-667, "C" = carphone frames 0-59 (cap12 and cap13 show the same man, so cap13 is a
never-enrolled clip of A). Probes: cap12 700-859 / 950-1109 / 1180-1336, cap13 0-159 / 300-459 /
600-764, carphone 60-79 / 80-99 / 100-119.

Figures:
* per-frame accuracy of LE + LDA, peer LBP + LDA (same samples, same subspace and thresholds);
* clip-level accuracy (segments answered right) by mean-distance fusion and by majority vote, LE,
  peer LBP;
* unknown rejection: still images of 4 other people (takeo, lenna, breakingbad, astronaut) and the
  3 carphone segments against a gallery of A alone, answered "unknown" (mean-distance fusion);
* time: face samples (tracking + alignment) ms per sampled frame; enrolment (learning codebook,
  subspace, leave-one-chunk-out thresholds) ms per gallery frame; recognition (descriptor +
  distances + fusion, samples given) ms per probe frame, LE peer LBP; descriptor alone per patch;
* without --quick: the same per-frame accuracy with ``source="landmarks"`` (no tracker; detector-
  gated landmark frames) and its sample time.

Run alone: ``.venv/bin/python bench/run.py --only recognize [--quick]``.
"""

from __future__ import annotations

import time

import numpy as np

from facecore.recognize import UNKNOWN, Gallery, image_samples, video_samples
from facecore.recognize.descriptor import lbp_histograms

ENROL = {"A": ("cap12", 0, 668), "C": ("carphone", 0, 60)}
PROBES = [("cap12", 700, 860, "A"), ("cap12", 950, 1110, "A"), ("cap12", 1180, 1337, "A"),
          ("cap13", 0, 160, "A"), ("cap13", 300, 460, "A"), ("cap13", 600, 765, "A"),
          ("carphone", 60, 80, "C"), ("carphone", 80, 100, "C"), ("carphone", 100, 120, "C")]
STEP = {"cap12": 4, "cap13": 4, "carphone": 2}
STILLS = ("takeo", "lenna", "breakingbad", "astronaut")


def _sample_all(ctx, source):
    out, frames, t = {}, 0, 0.0
    for name, step in STEP.items():
        t0 = time.perf_counter()
        s = video_samples(ctx.sample(name), step=step, source=source)
        t += time.perf_counter() - t0
        frames += s.frames_sampled
        out[name] = s
        ctx.log(f"{source} {name}: {len(s)} of {s.frames_sampled} sampled frames used")
    return out, 1e3 * t / frames, frames


def _gallery(tracked, desc, names=("A", "C")):
    g = Gallery(descriptor=desc)
    for n in names:
        clip, a, b = ENROL[n]
        g.enrol(n, tracked[clip].subset(a, b))
    return g


def _evaluate(tracked, g):
    """(per-frame %, frames, segments right by mean fusion, by vote, segments with no face)."""
    right = total = clip_mean = clip_vote = empty = 0
    for clip, a, b, who in PROBES:
        seg = tracked[clip].subset(a, b)
        if not len(seg):  # no trusted face in the segment: a wrong answer at clip level
            empty += 1
            continue
        r = g.recognise(seg)
        right += sum(x == who for x in r.frame_answers)
        total += r.frames_used
        clip_mean += r.performer == who
        clip_vote += r.vote == who
    return 100.0 * right / total, total, clip_mean, clip_vote, empty


def run(ctx):
    rows = []
    tracked, ms_sample, n_sampled = _sample_all(ctx, "tracker")
    rows.append({"figure": "face samples (tracker + align)", "value": ms_sample, "unit": "ms/frame",
                 "note": f"{n_sampled} sampled frames of cap12/cap13 (every 4th), carphone (every 2nd)"})
    res = {}
    for desc in ("le", "lbp"):
        g = _gallery(tracked, desc)
        t0 = time.perf_counter()
        g.fit()
        res[desc] = {"fit_ms": 1e3 * (time.perf_counter() - t0) / len(g), "n": len(g), "g": g}
        res[desc]["acc"] = _evaluate(tracked, g)
        probe = tracked["cap13"].subset(300, 460)
        res[desc]["rec_ms"] = 1e3 * ctx.timeit(lambda: g.recognise(probe), repeat=3 if ctx.quick else 5) / len(probe)
        res[desc]["stills"] = [g.recognise(image_samples(ctx.sample(s))) for s in STILLS]
    le, lbp = res["le"], res["lbp"]
    rows.append({"figure": "per-frame accuracy LE+LDA", "value": le["acc"][0], "unit": "%",
                 "peer": "LBP+LDA", "peer_value": lbp["acc"][0],
                 "note": f"{le['acc'][1]} probe frames in 9 segments; gallery A (cap12) + C (carphone)"})
    for k, label in ((2, "mean-distance fusion"), (3, "majority vote")):
        rows.append({"figure": f"clip-level right, {label}, LE", "value": le["acc"][k], "unit": "of 9",
                     "peer": "LBP", "peer_value": lbp["acc"][k]})
    rows.append({"figure": "stills of other people answered unknown, LE", "unit": "of 4",
                 "value": sum(r.performer == UNKNOWN for r in le["stills"]),
                 "peer": "LBP", "peer_value": sum(r.performer == UNKNOWN for r in lbp["stills"]),
                 "note": "fused scores LE " + ", ".join(f"{s} {r.score:.2f}" for s, r in zip(STILLS, le["stills"]))
                         + "; LBP " + ", ".join(f"{r.score:.2f}" for r in lbp["stills"])})
    for desc in ("le", "lbp"):
        gA = _gallery(tracked, desc, names=("A",)).fit()
        res[desc]["unk"] = sum(gA.recognise(tracked["carphone"].subset(a, a + 40)).performer == UNKNOWN
                               for a in (0, 40, 80))
    rows.append({"figure": "carphone segments unknown to a gallery of A alone, LE", "unit": "of 3",
                 "value": res["le"]["unk"], "peer": "LBP", "peer_value": res["lbp"]["unk"]})
    rows.append({"figure": "enrolment (learning) per gallery frame, LE", "value": le["fit_ms"], "unit": "ms/frame",
                 "peer": "LBP", "peer_value": lbp["fit_ms"],
                 "note": f"{le['n']} gallery frames; codebook, subspace, 2 x 4 leave-one-chunk-out refits"})
    rows.append({"figure": "recognition per probe frame (samples given), LE", "value": le["rec_ms"],
                 "unit": "ms/frame", "peer": "LBP", "peer_value": lbp["rec_ms"], "note": "cap13 300-459"})
    patch = tracked["cap13"].samples[0].patch
    g = le["g"]
    t_le = ctx.timeit(lambda: g._features([patch]), repeat=20, number=5)
    t_lbp = ctx.timeit(lambda: lbp_histograms(patch), repeat=20, number=5)
    rows.append({"figure": "descriptor per 64x64 patch, LE", "value": 1e3 * t_le, "unit": "ms",
                 "peer": "LBP", "peer_value": 1e3 * t_lbp})
    if not ctx.quick:
        lm, ms_lm, n_lm = _sample_all(ctx, "landmarks")
        g = _gallery(lm, "le").fit()
        acc = _evaluate(lm, g)
        rows.append({"figure": "per-frame accuracy LE+LDA, source=landmarks", "value": acc[0], "unit": "%",
                     "peer": "source=tracker", "peer_value": le["acc"][0],
                     "note": f"{acc[1]} probe frames; clip-level right {acc[2]}/9 (mean), {acc[3]}/9 (vote), "
                             f"{acc[4]} segments without a trusted face; "
                             f"samples {ms_lm:.1f} ms/frame vs tracker {ms_sample:.1f}"})
    return rows


if __name__ == "__main__":
    import sys

    sys.exit(__import__("subprocess").call([sys.executable, __file__.replace("bench_recognize.py", "run.py"),
                                            "--only", "recognize", *sys.argv[1:]]))

"""How the assumed focal length scales the head rotation on the rendered ground-truth clips, and why a too-long
focal can look better: the landmark front end under-reports the rotation, and a too-long focal over-reports it.

On the cached Cycles clips of ``tests/test_track_rendered.py`` (``groundtruth.rendered_clips``, seeds 201-203, known
camera) with the focal length ``x s`` the renderer's, on the neutral frames (every ARKit weight < 0.05):

* ``truth``: PnP (``facecore.track.posit.solve_pnp``) of the performer's TRUE inner landmarks (the held-out identity's
  mesh) on the projected truth ``clip.lm2d``: the camera geometry alone (exact at ``x 1``);
* ``detected``: the same PnP on the 68-point cascade's landmarks (Haar box): the landmark front end's response;
* with ``--track``: the tracker (``facecore.track.Tracker``), reported rotation.

Per row: rotation error median / p95 (degrees, all frames for the tracker), gain (least-squares slope of the
estimated on the true angle) of pitch / yaw / roll, mean pitch bias, and for the tracker the median translation z
against the truth's (mm).

    .venv/bin/python bench/focal_gain.py [--seeds 201,202,203] [--scales 0.667,1,1.5] [--track]
"""

from __future__ import annotations

import argparse

import numpy as np


def _gain(est, true):
    ok = np.isfinite(est) & np.isfinite(true)
    return float(np.polyfit(true[ok], est[ok], 1)[0])


def _row(label, est, rot, err, sel, extra=""):
    g = [_gain(est[sel, k], rot[sel, k]) for k in range(3)]
    return (f"  {label:22s} err med {np.nanmedian(err):5.2f} p95 {np.nanpercentile(err, 95):5.2f}  gain pitch "
            f"{g[0]:.3f} yaw {g[1]:.3f} roll {g[2]:.3f}  pitch bias {np.nanmean(est[sel, 0] - rot[sel, 0]):+5.2f}{extra}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="201,202,203")
    ap.add_argument("--scales", default="0.667,1,1.5")
    ap.add_argument("--track", action="store_true", help="also run the tracker at each focal (seconds per clip)")
    a = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
        scales = [float(s) for s in a.scales.split(",")]
    except ValueError:
        raise SystemExit(f"focal_gain: --seeds/--scales must be comma-separated numbers, got {a.seeds!r} / {a.scales!r}")

    from facecore import model as hm
    from facecore.landmarks import FaceDetector, ShapePredictor
    from facecore.model import barycentric
    from facecore.track.camera import Camera
    from facecore.track.pose import matrix_to_euler
    from facecore.track.posit import solve_pnp
    from groundtruth import rendered_clips as C

    full = hm.load()
    sp, det = ShapePredictor.load(), FaceDetector()
    W, H = C.SIZE
    for seed in seeds:
        rot, arkit = C.motion(96, seed)
        try:
            clip = C.render_clip(seed, rot, arkit, renderer="cycles", identity="heldout") \
                if (C.clip_dir(seed, rot, arkit, "cycles", "heldout") / "meta.json").exists() else None
        except FileNotFoundError:
            clip = None
        if clip is None:
            raise SystemExit(f"focal_gain: clip {seed} is not rendered yet (run tests/test_track_rendered.py first)")
        neutral = np.all([np.asarray(v) < 0.05 for v in arkit.values()], axis=0)
        X = barycentric(C.identity_vertices(seed, "heldout"), full.lm_vertices, full.lm_bary)[17:]
        found = []
        for im in clip.images:
            g = im.mean(2).astype(np.uint8)
            d = det.detect_one(g)
            found.append(np.asarray(sp.predict(g, d.box, mode="subpixel"), float) if d is not None
                         else np.full((68, 2), np.nan))
        found = np.array(found)
        dv = np.nanmean(found[:, 17:] - clip.lm2d[:, 17:], axis=(0, 1))
        print(f"seed {seed}: focal {clip.focal_px:.2f} px, {neutral.sum()} neutral frames; cascade - truth inner "
              f"landmarks mean ({dv[0]:+.2f}, {dv[1]:+.2f}) px")
        for s in scales:
            cam = Camera.for_image(W, H, focal_px=clip.focal_px * s)
            for name, L in (("truth", clip.lm2d), ("detected", found)):
                est = np.full((len(rot), 3), np.nan)
                for i in np.flatnonzero(neutral):
                    if np.isfinite(L[i]).all():
                        R, _, _, _ = solve_pnp(X, L[i, 17:], cam)
                        est[i] = matrix_to_euler(R)
                err = C.rotation_errors(est, rot)[neutral]
                print(_row(f"x{s:g} PnP {name}", est, rot, err, neutral))
            if a.track:
                from facecore.track.tracker import Tracker, TrackerConfig

                tr = Tracker(W, H, config=TrackerConfig(focal_px=clip.focal_px * s))
                res = [tr.process(im, index=i, time=i / 24.0) for i, im in enumerate(clip.images)]
                est = np.array([r.rotation_deg for r in res], float)
                tz = np.nanmedian([r.translation[2] for r in res])
                print(_row(f"x{s:g} tracker", est, rot, C.rotation_errors(est, rot), neutral,
                           f"  z {tz:.0f} mm (truth {np.median(clip.T[:, 2]):.0f})"))


if __name__ == "__main__":
    main()

"""Inspection sheets of the head model and the FDT (PNG), rendered with the NumPy rasteriser in fdt/raster.py.

    .venv/bin/python -m fdt.render_sheet landmarks   out/fdt/landmarks.png   # mean head 0/+-45 deg yaw, 68 pts + FPs
    .venv/bin/python -m fdt.render_sheet identities  out/fdt/identities.png  # random identities at 1 and 2 sigma
    .venv/bin/python -m fdt.render_sheet faps        out/fdt/faps.png        # every FDT FAP at its upper bound
    .venv/bin/python -m fdt.render_sheet faps --fraction 0.25 out/fdt/faps_quarter.png
    .venv/bin/python -m fdt.render_sheet faps --avatar-ranges out/fdt/faps_keys.png  # at the demo avatar's key ranges
    .venv/bin/python -m fdt.render_sheet tracking    out/fdt/tracking.png    # full vs tracking resolution

Colours: green = inner landmarks 17-67 (visible), red = jaw contour 0-16 chosen for the pose, blue = MPEG-4
feature points; hidden points are drawn as hollow circles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from facecore import model as fm
from fdt.raster import Camera, render, visible

SKIN = (225, 190, 170)
EYE = (245, 245, 245)
TEETH = (250, 250, 235)


def head_meshes(m: fm.HeadModel, shape: np.ndarray):
    meshes = [(shape, m.triangles, SKIN)]
    for name in ("eye_l", "eye_r", "teeth_upper", "teeth_lower"):
        v, t = m.helpers[name]
        meshes.append((v, t, EYE if name.startswith("eye") else TEETH))
    return meshes


def draw_points(img, cam, zbuf, pts, colour, radius=3, labels=None):
    p = cam.project(pts)
    vis = visible(cam, zbuf, pts)
    for i, (q, ok) in enumerate(zip(p, vis)):
        c = (int(q[0]), int(q[1]))
        cv2.circle(img, c, radius, colour, -1 if ok else 1, lineType=cv2.LINE_AA)
        if labels is not None:
            cv2.putText(img, str(labels[i]), (c[0] + 3, c[1] - 3), cv2.FONT_HERSHEY_PLAIN, 0.7, colour, 1,
                        cv2.LINE_AA)


def pose_R(yaw: float) -> np.ndarray:
    """Head->camera rotation for an orthographic view from +z with the head yawed by ``yaw`` degrees."""
    a = np.radians(yaw)
    return np.diag([1.0, -1.0, -1.0]) @ np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def landmark_panel(m, shape, yaw, size=(620, 560), scale=2.2, labels=False):
    cam = Camera(size=size, scale=scale, centre=(0, 0, 0), yaw=yaw)
    img, zb = render(cam, head_meshes(m, shape))
    img = np.ascontiguousarray(img[:, :, ::-1])
    lm = m.landmarks_3d(shape)
    jaw = m.jaw_contour(shape, pose_R(yaw))
    draw_points(img, cam, zb, shape[jaw], (0, 0, 230), 3, list(range(17)) if labels else None)
    draw_points(img, cam, zb, lm[17:], (0, 170, 0), 3, list(range(17, 68)) if labels else None)
    draw_points(img, cam, zb, m.fp_positions(shape), (220, 80, 0), 2, list(m.fp_names) if labels else None)
    cv2.putText(img, f"yaw {yaw:+.0f}", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def sheet_landmarks(out: Path, labels=False):
    m = fm.load()
    panels = [landmark_panel(m, m.mean, y, labels=labels) for y in (-45, 0, 45)]
    cv2.imwrite(str(out), np.hstack(panels))


def zoom_panel(m, shape, centre, scale, size=(500, 700), yaw=0.0, labels=True, jaw=True):
    cam = Camera(size=size, scale=scale, centre=centre, yaw=yaw)
    img, zb = render(cam, head_meshes(m, shape))
    img = np.ascontiguousarray(img[:, :, ::-1])
    lm = m.landmarks_3d(shape)
    if jaw:
        draw_points(img, cam, zb, shape[m.jaw_contour(shape, pose_R(yaw))], (0, 0, 230), 3, list(range(17)))
    draw_points(img, cam, zb, lm[17:], (0, 170, 0), 3, list(range(17, 68)) if labels else None)
    return img


def sheet_identities(out: Path, seed=0):
    m = fm.load()
    rng = np.random.default_rng(seed)
    rows = []
    for scale in (1.0, 2.0):
        row = []
        for _ in range(4):
            a = m.sample_identity(rng, scale)
            s = m.shape(a_id=a)
            cam = Camera(size=(300, 250), scale=1.1, centre=(0, -25, 0), yaw=25)
            img, _ = render(cam, [(s, m.triangles, SKIN)])
            img = np.ascontiguousarray(img[:, :, ::-1])
            cv2.putText(img, f"{scale:.0f} sigma", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
            row.append(img)
        rows.append(np.hstack(row))
    cv2.imwrite(str(out), np.vstack(rows))


def sheet_tracking(out: Path):
    full, trk = fm.load("full"), fm.load("tracking")
    panels = []
    for m in (full, trk):
        for yaw in (0, 45):
            cam = Camera(size=(420, 360), scale=1.5, centre=(0, -25, 0), yaw=yaw)
            img, zb = render(cam, [(m.mean, m.triangles, SKIN)])
            img = np.ascontiguousarray(img[:, :, ::-1])
            p = cam.project(m.mean)
            if m is trk:  # wireframe of the front-facing triangles
                q = p[m.triangles]
                facing = ((q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) -
                          (q[:, 1, 1] - q[:, 0, 1]) * (q[:, 2, 0] - q[:, 0, 0])) < 0
                for a, b, c in m.triangles[facing]:
                    pts = np.round(p[[a, b, c, a], :2]).astype(np.int32)
                    cv2.polylines(img, [pts], False, (90, 90, 90), 1, cv2.LINE_AA)
            cv2.putText(img, f"{m.resolution} V={m.n_vertices}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (0, 0, 0), 1)
            panels.append(img)
    cv2.imwrite(str(out), np.vstack([np.hstack(panels[:2]), np.hstack(panels[2:])]))


def sheet_faps(out: Path, cols=8, fraction=1.0, avatar_ranges=False):
    from facecore import fdt as ffdt

    m = fm.load()
    f = ffdt.load()
    ranges = {int(k): tuple(f.ranges[i]) for i, k in enumerate(f.fap_ids)}
    if avatar_ranges:  # the demo avatar's key ranges (the part of each range where the key alone keeps the face whole)
        from facecore.retarget.avatar_spec import cached_whole_key_ranges

        ranges = cached_whole_key_ranges(m, f)
    panels = []
    for k, fid in enumerate(f.fap_ids):
        hi = float(ranges[int(fid)][1]) * fraction
        s = m.mean + hi * f.basis[k].astype(np.float64)
        fp = f.fp_of(fid)
        cam = Camera(size=(220, 200), scale=1.2, centre=(0, -30, 0), yaw=20)
        img, zb = render(cam, head_meshes(m, s))
        img = np.ascontiguousarray(img[:, :, ::-1])
        if fp is not None:
            draw_points(img, cam, zb, m.fp_positions(m.mean, [fp]), (255, 0, 0), 2)
            draw_points(img, cam, zb, m.fp_positions(s, [fp]), (0, 0, 255), 2)
        cv2.putText(img, f"{fid} {f.names[k][:18]}", (3, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1)
        cv2.putText(img, f"{hi:.0f} {f.units[k]}", (3, 196), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1)
        panels.append(img)
    while len(panels) % cols:
        panels.append(np.full_like(panels[0], 255))
    rows = [np.hstack(panels[i:i + cols]) for i in range(0, len(panels), cols)]
    cv2.imwrite(str(out), np.vstack(rows))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["landmarks", "labels", "identities", "faps", "tracking"])
    ap.add_argument("out", type=Path)
    ap.add_argument("--fraction", type=float, default=1.0, help="faps: fraction of the upper range bound")
    ap.add_argument("--avatar-ranges", action="store_true",
                    help="faps: the demo avatar's key ranges instead of the FDT ranges")
    args = ap.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.what == "landmarks":
        sheet_landmarks(args.out)
    elif args.what == "labels":
        sheet_landmarks(args.out, labels=True)
    elif args.what == "identities":
        sheet_identities(args.out)
    elif args.what == "faps":
        sheet_faps(args.out, fraction=args.fraction, avatar_ranges=args.avatar_ranges)
    else:
        sheet_tracking(args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

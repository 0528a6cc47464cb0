"""Independent check of the 68-landmark correspondence: render the mean head with painted lips, brows, irises
and lashes (NumPy rasteriser, no texture), run dlib's 68-point predictor (``dlib-bin`` +
``face_recognition_models``; reference only, never used by facecore) on the render, and compare its points
with the model's projected landmarks.

    .venv/bin/python -m fdt.dlib_check [--yaw 0] [--out out/fdt/dlib_check.png]

Errors are reported in % of the inter-ocular distance (outer eye corners 36-45), per landmark group.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from facecore import model as fm
from fdt.raster import Camera, render

GROUPS = {"jaw": range(0, 17), "brows": range(17, 27), "nose bridge": range(27, 31), "lower nose": range(31, 36),
          "eyes": range(36, 48), "outer lip": range(48, 60), "inner lip": range(60, 68)}
SKIN, LIPS, BROWS = (222, 184, 160), (170, 85, 85), (55, 38, 28)


def painted_meshes(m: fm.HeadModel, shape: np.ndarray):
    """Head split by material, independently of the landmark table: lips = the MPFB2 lip-mask region, brows = the
    region MakeHuman's brow-ridge target moves (``m.regions``); eyeballs with iris and pupil, dark lashes. RGB."""
    tri = m.triangles
    in_lips = np.zeros(m.n_vertices, bool)
    in_lips[m.regions["lips"]] = True
    in_brows = np.zeros(m.n_vertices, bool)
    in_brows[m.regions["brows"]] = True
    lips = in_lips[tri].all(1)
    brows = in_brows[tri].all(1) & ~lips
    skin = ~lips & ~brows
    meshes = [(shape, tri[skin], SKIN), (shape, tri[lips], LIPS), (shape, tri[brows], BROWS)]
    for name in ("eye_l", "eye_r"):
        v, t = m.helpers[name]
        c = v.mean(0)
        d = v[t].mean(1) - c
        ang = np.degrees(np.arccos(np.clip(d[:, 2] / np.linalg.norm(d, axis=1), -1, 1)))
        meshes += [(v, t[ang >= 28], (235, 235, 230)), (v, t[(ang < 28) & (ang >= 10)], (90, 60, 40)),
                   (v, t[ang < 10], (10, 10, 10))]
    for name in ("eyelashes_l", "eyelashes_r"):
        meshes.append((*m.helpers[name], (20, 15, 10)))
    return meshes


def check(yaw: float = 0.0, out: Path | None = None):
    import cv2
    import dlib
    import face_recognition_models

    m = fm.load()
    cam = Camera(size=(640, 640), scale=3.2, centre=(0, -25, 0), yaw=yaw)
    img, zb = render(cam, painted_meshes(m, m.mean), light=(0.2, 0.3, 1.0))
    det = dlib.get_frontal_face_detector()
    pred = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
    faces = det(img, 1)
    if not faces:
        return None, img
    shp = pred(img, max(faces, key=lambda r: r.area()))
    dl = np.array([[p.x, p.y] for p in shp.parts()], float)
    lm = m.landmarks_3d()
    R = np.diag([1.0, -1.0, -1.0]) @ np.array([[np.cos(np.radians(yaw)), 0, np.sin(np.radians(yaw))], [0, 1, 0],
                                                [-np.sin(np.radians(yaw)), 0, np.cos(np.radians(yaw))]])
    lm[:17] = m.mean[m.jaw_contour(m.mean, R)]
    pm = cam.project(lm)[:, :2]
    iod = np.linalg.norm(pm[36] - pm[45])
    err = np.linalg.norm(pm - dl, axis=1) / iod * 100
    if out is not None:
        vis = np.ascontiguousarray(img[:, :, ::-1])
        for p in dl:
            cv2.circle(vis, (int(p[0]), int(p[1])), 2, (0, 0, 255), -1)
        for p in pm:
            cv2.circle(vis, (int(p[0]), int(p[1])), 2, (0, 200, 0), -1)
        cv2.imwrite(str(out), vis)
    return err, img


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--yaw", type=float, default=0.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    err, _ = check(args.yaw, args.out)
    if err is None:
        print("dlib found no face in the render")
        return 1
    for g, idx in GROUPS.items():
        e = err[list(idx)]
        print(f"{g:12s} mean {e.mean():5.1f} %IOD  max {e.max():5.1f} (#{list(idx)[int(np.argmax(e))]})")
    print(f"inner 17-67  mean {err[17:].mean():5.1f} %IOD; all 68 mean {err.mean():5.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

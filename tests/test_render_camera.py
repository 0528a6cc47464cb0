"""The rendered ground truth's camera is facecore's pinhole camera: Blender renders a point where
``facecore.track.camera.Camera`` projects it.

The rendered clips (``groundtruth.rendered_clips``) are framed by ``facecore_blender.render.frame_camera`` and hand
the tracker the focal length ``lens / sensor_width * width`` pixels (horizontal sensor fit) with the principal point
at the image centre in the pixel-centre convention ``((W - 1) / 2, (H - 1) / 2)``. Small white spheres at known
camera-frame positions (on the optical axis and towards the corners) are rendered with Workbench; each one's
intensity centroid must land on its projection. A vertical-fit focal length or a principal point at ``(W / 2, H / 2)``
would move the dots by a quarter of their offset or by half a pixel.
"""

import numpy as np
import pytest

W, H = 320, 240
RADIUS_M = 0.003
# camera-frame directions (OpenCV: x right, y down), as fractions of the half-width / half-height at the dots' depth
SPOTS = ((0.0, 0.0), (0.7, 0.0), (0.0, -0.7), (-0.6, 0.55), (0.65, 0.6))


def _render_dots(bpy, tmp_path):
    import cv2
    from mathutils import Vector

    from facecore_blender import render as rnd

    scene = bpy.context.scene
    rnd.setup(scene, W, H)
    bpy.ops.mesh.primitive_cube_add(size=0.25, location=(0.0, 0.0, 0.0))  # a head-sized box to frame
    box = bpy.context.active_object
    cam = rnd.frame_camera(scene, [box], margin=1.3)
    bpy.data.objects.remove(box)
    bpy.context.view_layer.update()
    f = cam.data.lens / cam.data.sensor_width * W  # the focal length groundtruth.rendered_clips writes
    z = 0.6  # m in front of the camera
    M = np.array(cam.matrix_world)
    D = np.diag([1.0, -1.0, -1.0])  # OpenCV camera frame -> Blender camera frame
    Xc = []
    for a, b in SPOTS:
        x = np.array([a * (W / 2) * z / f, b * (H / 2) * z / f, z])
        Xc.append(x)
        bpy.ops.mesh.primitive_uv_sphere_add(radius=RADIUS_M, segments=48, ring_count=24,
                                             location=Vector(M[:3, :3] @ (D @ x) + M[:3, 3]))
    scene.world.color = (0.0, 0.0, 0.0)
    sh = scene.display.shading
    sh.light, sh.color_type, sh.single_color = "FLAT", "SINGLE", (1.0, 1.0, 1.0)
    scene.display.render_aa = "32"
    scene.render.filepath = str(tmp_path / "dots.png")
    bpy.ops.render.render(write_still=True)
    img = cv2.imread(str(tmp_path / "dots.png"), cv2.IMREAD_GRAYSCALE).astype(np.float64)
    return img, f, np.array(Xc) * 1000.0


def _centroids(img):
    import cv2

    mask = (img > 20).astype(np.uint8)
    n, lab = cv2.connectedComponents(mask)
    ys, xs = np.mgrid[:img.shape[0], :img.shape[1]]
    out = []
    for k in range(1, n):
        w = np.where(lab == k, img, 0.0)
        out.append(((w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()))
    return np.array(out)


def test_rendered_dots_land_on_the_pinhole_projection(bpy_clean, tmp_path):
    from facecore.track.camera import Camera

    img, f, X_mm = _render_dots(bpy_clean, tmp_path)
    found = _centroids(img)
    assert len(found) == len(SPOTS), f"{len(found)} dots rendered, expected {len(SPOTS)}"
    cam = Camera.for_image(W, H, focal_px=f)
    pred = cam.project(X_mm)
    assert np.allclose(pred[0], [(W - 1) / 2, (H - 1) / 2])
    # each predicted dot's nearest rendered centroid
    d = np.linalg.norm(pred[:, None] - found[None], axis=2)
    err = d.min(axis=1)
    assert (err < 0.2).all(), f"rendered vs projected dot centres differ by {np.round(err, 3)} px"
    # the alternatives are measurably wrong: principal point at (W / 2, H / 2), focal from the vertical sensor fit
    alt_pp = Camera.for_image(W, H, focal_px=f, principal_point=(W / 2, H / 2)).project(X_mm)
    alt_f = Camera.for_image(W, H, focal_px=f * H / W).project(X_mm)
    for alt in (alt_pp, alt_f):
        e = np.linalg.norm(alt[:, None] - found[None], axis=2).min(axis=1)
        assert e.max() > 0.4, f"the test cannot tell the conventions apart ({np.round(e, 3)} px)"


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__, "-q"])

"""The rigid weighting of the reported head pose (facecore.track.fit.rigid_weight, Tracker._rigid_pose; issue 12
item 2): on the tracking model the stable landmarks keep their weight and the mobile ones lose it, and a pose from
the weighted landmarks is not pulled by a deformation the shape does not explain."""

from dataclasses import replace

import numpy as np
import pytest

from facecore.track.camera import Camera
from facecore.track.deformable import DeformableModel, SurfacePoints
from facecore.track.fit import basis_at, rigid_weight
from facecore.track.pose import euler_to_matrix, refine_pose, rotation_angle_deg
from facecore.track.priors import observable_exp_sigma
from facecore.track.tracker import EXP_OBSERVABILITY_FLOOR, TrackerConfig


@pytest.fixture(scope="module")
def setup():
    from facecore import model as head_model

    dm = DeformableModel.from_head_model(head_model.load(resolution="tracking"))
    dm = replace(dm, exp_sigma=observable_exp_sigma(dm, EXP_OBSERVABILITY_FLOOR))
    pts = SurfacePoints(dm.lm_tri[17:], dm.lm_bary[17:])  # the inner 51 landmarks, dlib 17..67
    B = basis_at(dm, "exp_basis", pts)
    return dm, pts, B, rigid_weight(B, dm.exp_sigma, TrackerConfig().fit.unit_mm)


def test_stable_landmarks_keep_their_weight(setup):
    _, _, _, w = setup
    idx = lambda ids: np.asarray(ids) - 17  # noqa: E731
    stable = w[idx([36, 39, 42, 45, 28])]
    brows, lips = w[idx(list(range(17, 27)))], w[idx(list(range(48, 68)))]
    assert stable.min() > 0.9, stable
    assert brows.max() < 0.6, brows
    assert lips.max() < 0.3, lips
    assert np.all((w > 0) & (w <= 1))


def test_weighted_pose_is_not_pulled_by_an_unexplained_deformation(setup):
    dm, pts, B, w = setup
    cam = Camera.for_image(640, 480)
    X0 = pts.eval(dm.neutral())
    # the face deforms (mouth open, brows down, a smile) but the shape used for the pose is the neutral one
    a = np.zeros(dm.k_exp)
    for name, v in (("jawOpen", 0.6), ("browDownLeft", 0.6), ("browDownRight", 0.6), ("mouthSmileLeft", 0.5)):
        a[list(dm.exp_names).index(name)] = v
    X = X0 + np.einsum("ndk,k->nd", B, a)
    R_true = euler_to_matrix([-8.0, 12.0, 3.0])
    T_true = np.array([10.0, -5.0, 600.0])
    uv = cam.project_head(R_true, T_true, X)
    uv = uv + np.random.default_rng(0).normal(0, 0.3, uv.shape)
    R0, T0 = euler_to_matrix([0.0, 8.0, 0.0]), T_true + [5.0, 5.0, 20.0]
    errs = {}
    for name, wt in (("uniform", np.ones(len(w))), ("rigid", w)):
        R, _, _, _ = refine_pose(R0, T0, X0, uv, cam, weights=wt, T_rho=1e9, iters=30)
        errs[name] = rotation_angle_deg(R_true, R)
    assert errs["rigid"] < 0.5 * errs["uniform"], errs
    assert errs["rigid"] < 1.5, errs

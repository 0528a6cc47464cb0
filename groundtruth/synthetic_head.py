"""Synthetic deformable head and synthetic 2D-3D observations with known ground truth (for the tracker's tests).

The head is the front of an ellipsoid (half-axes 75 x 110 x 95 mm, head frame: +x = face's left, +y up,
+z forward) with a nose, a smooth identity basis (normal displacements of low spatial frequency, sigma 1) and
eight localised expression bases (jaw open, smiles, brows, eye closures, pucker; coefficients in [0, 1]).
The 68 landmarks follow the dlib/iBUG layout on the front of the face.

Nothing here is fitted to data; it exists so that the estimation stages can be checked against exact truth.
"""

from __future__ import annotations

import numpy as np

from facecore.track.deformable import DeformableModel, SurfacePoints

_A, _B, _C = 75.0, 110.0, 95.0

LANDMARKS_2D = np.array(
    [[-70.0 * np.cos(s), 20.0 - 105.0 * np.sin(s)] for s in np.linspace(0.0, np.pi, 17)]
    + [[-55, 46], [-46, 51], [-36, 53], [-26, 52], [-14, 49]]
    + [[14, 49], [26, 52], [36, 53], [46, 51], [55, 46]]
    + [[0, 32], [0, 22], [0, 12], [0, 1]]
    + [[-14, -10], [-7, -12], [0, -13], [7, -12], [14, -10]]
    + [[-45, 30], [-36, 34], [-28, 34], [-19, 30], [-28, 27], [-36, 27]]
    + [[19, 30], [28, 34], [36, 34], [45, 30], [36, 27], [28, 27]]
    + [[-25, -40], [-16, -34], [-7, -32], [0, -33], [7, -32], [16, -34], [25, -40], [16, -47], [7, -50],
       [0, -51], [-7, -50], [-16, -47]]
    + [[-21, -40], [-8, -37], [0, -37], [8, -37], [21, -40], [8, -43], [0, -43], [-8, -43]],
    dtype=np.float64,
)

EXP_NAMES = ["jaw_open", "smile_l", "smile_r", "brow_raise", "brow_down", "eye_close_l", "eye_close_r", "pucker"]


def _surface(th, ph):
    x = _A * np.sin(th) * np.cos(ph)
    y = _B * np.sin(ph)
    z = _C * np.cos(th) * np.cos(ph)
    nose = 24.0 * np.exp(-(x / 11.0) ** 2 - ((y - 10.0) / 22.0) ** 2) * (y > -15) + \
        24.0 * np.exp(-(x / 11.0) ** 2 - ((y - 10.0) / 22.0) ** 2) * (y <= -15) * np.exp(-((y + 15) / 5.0) ** 2)
    return np.stack([x, y, z + nose], axis=-1)


def _gauss(P, cx, cy, r):
    return np.exp(-((P[:, 0] - cx) ** 2 + (P[:, 1] - cy) ** 2) / (2 * r * r))


def make_model(n_theta: int = 36, n_phi: int = 34, k_id: int = 10, seed: int = 0) -> DeformableModel:
    """The synthetic head (about n_theta x n_phi vertices); ``seed`` fixes the identity basis."""
    rng = np.random.default_rng(seed)
    th = np.radians(np.linspace(-105, 105, n_theta))
    ph = np.radians(np.linspace(-62, 68, n_phi))
    TH, PH = np.meshgrid(th, ph)  # rows = phi (bottom to top), cols = theta (face's right to left)
    V = _surface(TH, PH).reshape(-1, 3)
    idx = np.arange(n_theta * n_phi).reshape(n_phi, n_theta)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # orient outward (normal . (centroid - origin) > 0)
    fn = np.cross(V[tris[:, 1]] - V[tris[:, 0]], V[tris[:, 2]] - V[tris[:, 0]])
    flip = np.einsum("ij,ij->i", fn, V[tris].mean(1)) < 0
    tris[flip] = tris[flip][:, ::-1]
    tmp = DeformableModel(V, tris, np.zeros((1, len(V), 3)), np.ones(1), np.zeros((1, len(V), 3)), np.ones(1),
                          ["x"], np.zeros((68, 3), int), np.zeros((68, 3)), [np.zeros(1)] * 17, np.arange(len(V)),
                          np.zeros(len(V), bool))
    N = tmp.vertex_normals(V)
    # identity: smooth normal displacements, unit sigma, a few mm per coefficient
    u, v = V[:, 0] / _A, V[:, 1] / _B
    idb = []
    for k in range(k_id):
        fx, fy = rng.integers(0, 3, 2)
        phx, phy = rng.uniform(0, np.pi, 2)
        amp = rng.uniform(1.5, 4.0)
        g = amp * np.cos(np.pi * fx * u / 2 + phx) * np.cos(np.pi * fy * v / 2 + phy)
        disp = N * g[:, None]
        if k % 3 == 0:  # width / height variations
            disp = disp + np.stack([V[:, 0] * 0.03 * rng.normal(), V[:, 1] * 0.03 * rng.normal(), 0 * V[:, 2]], 1)
        idb.append(_remove_similarity(V, disp))
    id_basis = np.stack(idb)
    # expressions
    P = V
    jaw = 1.0 / (1.0 + np.exp((P[:, 1] + 36.0) / 4.0)) * np.exp(-P[:, 0] ** 2 / (2 * 45.0 ** 2))
    e = np.zeros((8, len(V), 3))
    e[0] = jaw[:, None] * np.array([0.0, -12.0, -3.0])
    e[1] = _gauss(P, 25, -40, 12)[:, None] * np.array([5.0, 6.0, -1.0])
    e[2] = _gauss(P, -25, -40, 12)[:, None] * np.array([-5.0, 6.0, -1.0])
    e[3] = (np.exp(-(P[:, 1] - 50) ** 2 / 200.0) * np.exp(-P[:, 0] ** 2 / (2 * 35.0 ** 2)))[:, None] * \
        np.array([0.0, 7.0, 0.0])
    bd = _gauss(P, 15, 48, 9) + _gauss(P, -15, 48, 9)
    e[4] = bd[:, None] * np.array([0.0, -5.0, 0.0]) + (_gauss(P, 15, 48, 9) - _gauss(P, -15, 48, 9))[:, None] * \
        np.array([-2.0, 0.0, 0.0])
    e[5] = _gauss(P, 32, 33, 6)[:, None] * np.array([0.0, -5.0, 0.0])
    e[6] = _gauss(P, -32, 33, 6)[:, None] * np.array([0.0, -5.0, 0.0])
    pk = _gauss(P, 0, -41, 14)
    e[7] = pk[:, None] * np.stack([-0.25 * P[:, 0], np.zeros(len(V)), np.full(len(V), 6.0)], 1)
    e *= (V[:, 2] > 0)[None, :, None]  # expressions act on the front only
    # landmarks: front projection onto the mesh
    lm_pts = project_front(V, tris, LANDMARKS_2D)
    # jaw chains: for jaw landmark j, the vertices of the mesh row nearest its height, from the front outwards
    rows_y = V[idx[:, 0], 1]
    chains = []
    for j in range(17):
        x, y = LANDMARKS_2D[j]
        r = int(np.argmin(np.abs(rows_y - y)))
        row = idx[r]
        side = row[V[row, 0] * np.sign(x if x != 0 else 1) >= abs(x) * 0.6] if j != 8 else row[[n_theta // 2]]
        order = np.argsort(np.abs(V[side, 0]) if j != 8 else [0], kind="stable")
        chains.append(side[order])
    boundary = np.zeros(len(V), bool)
    boundary[idx[0]] = boundary[idx[-1]] = boundary[idx[:, 0]] = boundary[idx[:, -1]] = True
    return DeformableModel(V, tris, id_basis, np.ones(k_id), e, np.full(8, 0.5), list(EXP_NAMES),
                           lm_pts.tri, lm_pts.bary, chains, np.flatnonzero(~boundary), boundary,
                           np.zeros(8), np.ones(8), version="synthetic-1")


def _remove_similarity(V, D):
    """``D`` (V, 3) minus its least-squares linearised similarity transform ``s X + w x X + t`` (as the real
    model's identity basis: a global scale would be indistinguishable from the distance to the camera)."""
    n = len(V)
    A = np.zeros((n, 3, 7))
    A[:, :, 0] = V
    A[:, 0, 2], A[:, 0, 3] = V[:, 2], -V[:, 1]  # w x X
    A[:, 1, 1], A[:, 1, 3] = -V[:, 2], V[:, 0]
    A[:, 2, 1], A[:, 2, 2] = V[:, 1], -V[:, 0]
    A[:, :, 4:] = np.eye(3)
    A = A.reshape(-1, 7)
    p, *_ = np.linalg.lstsq(A, D.reshape(-1), rcond=None)
    return D - (A @ p).reshape(n, 3)


def project_front(V, tris, xy) -> SurfacePoints:
    """Surface points hit by rays along -z through head-frame ``xy`` (M, 2) mm (the front-most hit)."""
    A, B, C = V[tris[:, 0]], V[tris[:, 1]], V[tris[:, 2]]
    out_t, out_b = [], []
    for p in np.asarray(xy, float):
        v0, v1, v2 = B[:, :2] - A[:, :2], C[:, :2] - A[:, :2], p - A[:, :2]
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
            l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
            l0 = 1 - l1 - l2
        inside = np.isfinite(l0) & (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9) & np.isfinite(l1)
        if not inside.any():
            raise ValueError(f"point {p} misses the mesh")
        z = l0 * A[:, 2] + l1 * B[:, 2] + l2 * C[:, 2]
        z = np.where(inside, z, -np.inf)
        k = int(np.argmax(z))
        out_t.append(tris[k])
        out_b.append([l0[k], l1[k], l2[k]])
    return SurfacePoints(np.array(out_t), np.array(out_b))


def random_trajectory(n_frames: int, rng, yaw_max=70.0, pitch_max=30.0, roll_max=30.0, k_exp: int = 8,
                      distance_mm: float = 600.0, lateral_mm: float = 40.0):
    """Smooth head-motion and expression trajectories.

    Everything starts at rest (frontal, neutral) and moves smoothly from there.
    Returns ``euler`` (F, 3) degrees [pitch, yaw, roll] (reaching the given limits), ``T`` (F, 3) mm
    (camera frame, about ``distance_mm`` away) and ``exp`` (F, K_exp) in [0, 1].
    """
    t = np.linspace(0, 1, n_frames)

    def smooth(amp, n_waves=2):
        ph = rng.uniform(0, 2 * np.pi, n_waves)
        fr = rng.uniform(0.7, 2.5, n_waves)
        s = sum(np.sin(2 * np.pi * f * t + p) for f, p in zip(fr, ph))
        s = s - s[0]  # start at rest
        return amp * s / np.max(np.abs(s))

    euler = np.stack([smooth(pitch_max), smooth(yaw_max), smooth(roll_max)], axis=1)
    euler[0] = 0.0
    T = np.stack([smooth(lateral_mm), smooth(lateral_mm * 0.6), distance_mm + smooth(distance_mm * 0.15)], 1)
    exp = np.stack([np.clip(0.5 + 0.7 * smooth(1.0, 3) * (1 - np.exp(-8 * t)) - 0.5 * np.exp(-8 * t), 0, 1)
                    for _ in range(k_exp)], axis=1)
    exp[0] = 0.0
    return euler, T, exp


def visible_vertex_mask(model: DeformableModel, V: np.ndarray, R, T, min_cos: float = 0.2) -> np.ndarray:
    """(V,) bool: vertices whose normal faces the camera by more than ``min_cos`` (self-occlusion proxy)."""
    Xc = V @ np.asarray(R).T + T
    n = model.vertex_normals(V) @ np.asarray(R).T
    view = -Xc / np.linalg.norm(Xc, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", n, view) > min_cos


def observe(model: DeformableModel, V: np.ndarray, R, T, camera, rng, *, n_interest: int = 120,
            noise_px: float = 1.0, outlier_frac: float = 0.2, occluder_frac: float = 0.15):
    """Synthetic 2D observations of shape ``V`` at pose (R, T).

    Semantic points: the fixed landmarks 17..67; interest points: ``n_interest`` random surface points. Only
    points facing the camera are observed. Gaussian pixel noise ``noise_px``; a disc covering about
    ``occluder_frac`` of the face's image area corrupts every point inside it (an occluder produces wrong
    matches); then ``outlier_frac`` of all points get gross errors (10..80 px). Returns
    ``(semantic_points, semantic_uv, interest_points, interest_uv, is_outlier, occluder)`` with ``is_outlier``
    over the concatenation semantic + interest and ``occluder`` = ``(centre_px, radius_px)`` or None.
    """
    vis = visible_vertex_mask(model, V, R, T)
    sem = SurfacePoints(model.lm_tri[17:], model.lm_bary[17:])
    sem_ok = vis[sem.tri].all(axis=1)
    sem = sem.subset(np.flatnonzero(sem_ok))
    front = np.flatnonzero(vis[model.triangles].all(axis=1))
    ti = rng.choice(front, size=min(n_interest, len(front)), replace=True)
    bb = rng.dirichlet(np.ones(3), size=len(ti))
    inter = SurfacePoints(model.triangles[ti], bb)
    pts = SurfacePoints.concat([sem, inter])
    uv = camera.project_head(R, T, pts.eval(V)) + rng.normal(0, noise_px, (len(pts), 2))
    bad = np.zeros(len(pts), bool)
    lo, hi = uv.min(0), uv.max(0)
    size = hi - lo
    occluder = None
    if occluder_frac > 0:
        c = lo + rng.uniform(0.2, 0.8, 2) * size
        r = np.sqrt(occluder_frac * size[0] * size[1] / np.pi)
        inside = np.linalg.norm(uv - c, axis=1) < r
        uv[inside] = c + rng.uniform(-r, r, (inside.sum(), 2))
        bad |= inside
        occluder = (c, r)
    n_out = int(round(outlier_frac * len(pts)))
    oi = rng.choice(len(pts), n_out, replace=False)
    ang = rng.uniform(0, 2 * np.pi, n_out)
    rad = rng.uniform(10, 80, n_out)
    uv[oi] += np.stack([np.cos(ang), np.sin(ang)], 1) * rad[:, None]
    bad[oi] = True
    ns = len(sem)
    return sem, uv[:ns], inter, uv[ns:], bad, occluder


def run_sequence(model: DeformableModel, camera, n_frames: int = 60, seed: int = 0, *, cfg=None, n_interest: int = 120,
                 noise_px: float = 1.0, outlier_frac: float = 0.2, occluder_frac: float = 0.15,
                 yaw_max=70.0, pitch_max=30.0, roll_max=30.0, id_scale: float = 1.0, n_init: int = 3,
                 id_frames: int = 20):
    """Generate a random sequence and run the estimation stages on it; returns a dict of errors and estimates.

    Initialisation: PnP on the semantic points of the first ``n_init`` frames (near-frontal, neutral), then the
    identity is fitted jointly with the expression on them; it is then refined over the next ``id_frames``
    frames (``facecore.track.identity``) and held. Every later frame: RANSAC on all
    correspondences with the previous pose as a candidate, then the hierarchical fit.
    ``exp_corr`` is the correlation of estimated and true expression coefficients over the (frame, coefficient)
    pairs whose coefficient is observable: more than half of its displacement energy lies on vertices that face
    the camera and are outside the occluder (a smile on the hidden side of a profile view, or a blink behind
    the occluder, cannot be measured by any tracker).
    """
    from facecore.track.fit import KIND_INTEREST, KIND_SEMANTIC, Correspondences, FitConfig, fit_frame
    from facecore.track.pose import rotation_angle_deg, euler_to_matrix
    from facecore.track.posit import solve_pnp
    from facecore.track.ransac import ransac_pose
    from facecore.track.identity import IdentityAccumulator

    cfg = cfg or FitConfig()
    rng = np.random.default_rng(seed)
    a_id = rng.normal(0, 1, model.k_id) * model.id_sigma * id_scale
    euler, T_true, exp = random_trajectory(n_frames, rng, yaw_max, pitch_max, roll_max, model.k_exp)
    lo = model.exp_lower if model.exp_lower is not None else np.zeros(model.k_exp)
    hi = model.exp_upper if model.exp_upper is not None else np.ones(model.k_exp)
    exp = lo + exp * (np.minimum(hi, lo + 3 * model.exp_sigma) - lo)
    # a calm start: the first n_init frames are near-frontal and neutral
    for k in range(min(n_init, n_frames)):
        euler[k] = euler[0] * 0
        exp[k] = 0.0
    neutral_true = model.neutral(a_id)
    est_R, est_T, est_exp, rot_err, tr_err, observable = [], [], [], [], [], []
    energy = np.square(model.exp_basis).sum(axis=2)  # (K, V) displacement energy per vertex
    R = T = None
    a_exp = np.zeros(model.k_exp)
    a_est = np.zeros(model.k_id)
    neutral = model.mean
    acc = IdentityAccumulator(model, cfg.beta_id)
    for f in range(n_frames):
        Rt = euler_to_matrix(euler[f])
        V = model.shape(neutral=neutral_true, a_exp=exp[f])
        sem, suv, inter, iuv, bad, occ = observe(model, V, Rt, T_true[f], camera, rng, noise_px=noise_px,
                                                 outlier_frac=outlier_frac, occluder_frac=occluder_frac, n_interest=n_interest)
        vis = visible_vertex_mask(model, V, Rt, T_true[f])
        if occ is not None:
            vis &= np.linalg.norm(camera.project_head(Rt, T_true[f], V) - occ[0], axis=1) > occ[1]
        observable.append((energy * vis).sum(1) / energy.sum(1) > 0.5)
        corr = Correspondences.concat([Correspondences.make(sem, suv, KIND_SEMANTIC),
                                       Correspondences.make(inter, iuv, KIND_INTEREST)])
        if f == 0:
            R, T, _, _ = solve_pnp(sem.eval(model.mean), suv, camera)
        if f < n_init:
            res = fit_frame(model, corr, camera, R, T, a_exp, a_id=a_est, fit_identity=True, cfg=cfg)
            a_est = res.a_id
            neutral = model.neutral(a_est)
        else:
            X = corr.points.eval(model.shape(neutral=neutral, a_exp=a_exp))
            rr = ransac_pose(X, corr.uv, camera, candidates=[(R, T)], rng=rng, T_rho=cfg.T_rho,
                             unit_mm=cfg.unit_mm, reference=(R, T))
            res = fit_frame(model, corr, camera, rr.R, rr.T, a_exp, a_id=a_est, neutral=neutral, cfg=cfg)
        if f < n_init + id_frames:
            acc.add(corr, res.active, res.R, res.T, res.a_exp, camera)
            if f >= n_init:
                a_est = acc.solve()
                neutral = model.neutral(a_est)
        R, T, a_exp = res.R, res.T, res.a_exp
        est_R.append(R)
        est_T.append(T)
        est_exp.append(a_exp)
        rot_err.append(rotation_angle_deg(R, Rt))
        tr_err.append(np.linalg.norm(T - T_true[f]) / np.linalg.norm(T_true[f]))
    est_exp = np.array(est_exp)
    observable = np.array(observable)
    sl = slice(n_init, None)
    ob = observable[sl]
    corr_all = float(np.corrcoef(est_exp[sl][ob], exp[sl][ob])[0, 1])
    per = [float(np.corrcoef(est_exp[sl, k], exp[sl, k])[0, 1]) for k in range(model.k_exp)
           if np.std(exp[sl, k]) > 1e-6 and np.std(est_exp[sl, k]) > 1e-9]
    return {
        "observable": observable, "rot_err_deg": np.array(rot_err), "trans_err_rel": np.array(tr_err), "exp_corr": corr_all,
        "exp_corr_per_coeff": np.array(per), "euler_true": euler, "exp_true": exp, "exp_est": est_exp,
        "id_true": a_id, "id_est": a_est,
    }

"""The NumPy side of ``groundtruth.render_cycles`` (no rendering): the UV rasteriser, the eyebrow density and the skin
texture painter, on synthetic masks with known regions and on the real head model's UV layout."""

import numpy as np
import pytest

from groundtruth import render_cycles as rc

S = 256


def _masks():
    """Synthetic UV masks with disjoint known regions (rows, cols)."""
    m = {k: np.zeros((S, S), np.float32) for k in rc.MASK_FILES}
    m["face"][40:200, 40:200] = 1
    m["lips"][150:170, 100:150] = 1
    m["eyelids"][80:90, 60:90] = 1
    m["ears"][100:130, 10:30] = 1
    m["mouth"][220:250, 100:150] = 1
    return m


def _mean(img, r0, r1, c0, c1):
    return img[r0:r1, c0:c1].reshape(-1, 3).astype(float).mean(0)


def test_paint_skin_regions_and_determinism():
    masks = _masks()
    brows = np.zeros((S, S))
    brows[60:70, 60:120] = 1
    img = rc.paint_skin(masks, brows, seed=3)
    assert img.shape == (S, S, 3) and img.dtype == np.uint8
    assert np.array_equal(img, rc.paint_skin(masks, brows, seed=3))
    assert not np.array_equal(img, rc.paint_skin(masks, brows, seed=4))
    skin = _mean(img, 110, 140, 110, 140)  # inside the face mask, away from the features
    lips = _mean(img, 155, 165, 110, 140)
    lids = _mean(img, 82, 88, 65, 85)
    mouth = _mean(img, 228, 245, 110, 140)
    brow = _mean(img, 62, 68, 70, 110)
    assert lips[0] / lips[1] > 1.25 * skin[0] / skin[1]  # redder
    assert lids.sum() < 0.92 * skin.sum() and lids.sum() > 0.6 * skin.sum()  # slightly darker
    assert brow.sum() < 0.45 * skin.sum()  # dark brows
    assert mouth.sum() < 0.6 * skin.sum() and mouth[0] > 2 * mouth[1]  # dark red
    assert 150 < skin[0] < 235 and skin[0] > skin[1] > skin[2]  # a skin tone, R > G > B
    # variation at two scales: blotches (low frequency) and pore-scale noise, neither dominating
    import cv2

    g = img[:, :, 1].astype(np.float32)
    region = (slice(100, 145), slice(40, 95))
    low = cv2.GaussianBlur(g, (0, 0), 6)[region]
    high = (g - cv2.GaussianBlur(g, (0, 0), 1.5))[region]
    assert 0.5 < low.std() < 12 and 0.5 < high.std() < 12


def test_rasterize_uv_interpolates_and_covers():
    tri_uv = np.array([[[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]]])
    vals = np.array([[[1.0], [0.0], [0.0]]])  # barycentric weight of corner 0
    img, cov = rc.rasterize_uv(tri_uv, vals, 100)
    # texel (row r, col c) centre: u = (c + 0.5) / 100, v = 1 - (r + 0.5) / 100
    r, c = 79, 20  # u 0.205, v 0.205
    u, v = (c + 0.5) / 100, 1 - (r + 0.5) / 100
    assert cov[r, c] and img[r, c, 0] == pytest.approx(1 - (u - 0.1) / 0.8 - (v - 0.1) / 0.8, abs=1e-9)
    assert not cov[5, 95] and not cov[50, 95]  # outside
    assert cov.sum() == pytest.approx(0.5 * 80 * 80, rel=0.05)


def test_brow_density_band():
    # a flat brow line y = 20 from x = -50 (tail) to -15 (inner) and its mirror, on a face plane z = 20
    xs = np.linspace(-50, -15, 5)
    lm = np.zeros((68, 3))
    lm[17:22] = np.c_[xs, np.full(5, 20.0), np.full(5, 20.0)]
    lm[22:27] = np.c_[-xs[::-1], np.full(5, 20.0), np.full(5, 20.0)]
    P = lambda x, y: np.array([[x, y, 20.0]])  # noqa: E731
    d = lambda x, y: float(rc.brow_density(P(x, y), lm, inner_mm=12, outer_mm=5, above_mm=1.0)[0])  # noqa: E731
    assert d(-20, 17) == 1 and d(20, 17) == 1  # inside, both sides
    assert d(-20, 22.5) == 0 and d(-20, 0) == 0 and d(0, 17) == 0  # above, far below, between the brows
    assert d(-20, 12) > 0 and d(-48, 12) == 0  # taller at the inner end than at the tail
    assert float(rc.brow_density(np.array([[-20, 17, -20.0]]), lm)[0]) == 0  # back of the head


def test_brow_map_on_the_head_model():
    from facecore import model as hm

    m = hm.load()
    d = rc.brow_map(m, 256)
    assert d.shape == (256, 256) and d.max() == 1
    # every dense brow texel maps (rasterised positions) to the brow region of the mean head
    pos, cov = rc.rasterize_uv(m.tri_uv, m.mean[m.triangles], 256)
    p = pos[d > 0.5]
    lm = m.landmarks_3d()
    assert len(p) > 20
    assert (np.abs(p[:, 0]) < np.abs(lm[[17, 26], 0]).max() + 3).all()
    assert (p[:, 1] < lm[17:27, 1].max() + 1.5).all() and (p[:, 1] > lm[17:27, 1].min() - 13).all()
    assert ((p[:, 0] > 0).mean() > 0.3) and ((p[:, 0] < 0).mean() > 0.3)  # both brows

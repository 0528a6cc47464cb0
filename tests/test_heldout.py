"""Identity targets held out of the identity basis (issue 5) and the test performers made of them (groundtruth.heldout)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from facecore import model as fm
from facecore.paths import PACKAGE_DATA
from fdt.build_model import HELDOUT_LOCAL, HELDOUT_MACRO, HELDOUT_TARGETS

SEEDS = (201, 202, 203)


@pytest.fixture(scope="module")
def m():
    return fm.load()


@pytest.fixture(scope="module")
def performers():
    from groundtruth.heldout import heldout_identity

    return {s: heldout_identity(s) for s in SEEDS}


def test_heldout_set_is_paired_and_spread():
    names = set(HELDOUT_LOCAL)
    assert len(names) == len(HELDOUT_LOCAL) and not names & set(HELDOUT_MACRO)
    partner = {"decr": "incr", "incr": "decr", "in": "out", "out": "in", "up": "down", "down": "up"}
    for n in names:
        stem, _, end = n.rpartition("-")
        if end in partner:  # a slider's two directions together
            assert f"{stem}-{partner[end]}" in names, n
        side = re.match(r"^([lr])-", n)
        if side:  # both sides of a left/right pair
            assert ("r-" if side.group(1) == "l" else "l-") + n[2:] in names, n
    regions = {"head-", "nose-", "mouth-", "chin-", "cheek-", "eye-", "eyebrows-|forehead-"}
    for r in regions:
        assert any(re.search(r, n) for n in names), r
    man = json.loads((PACKAGE_DATA / "MANIFEST.json").read_text())["head_model"]["measured"]
    assert man["identity_heldout_targets"] == list(HELDOUT_TARGETS)
    n_local_kept = man["identity_targets"] - (39 - len(HELDOUT_MACRO))  # 39 adult macros survive normalisation
    frac = len(HELDOUT_LOCAL) / (n_local_kept + len(HELDOUT_LOCAL))
    assert 0.10 <= frac <= 0.15, frac


@pytest.mark.slow
def test_heldout_targets_are_absent_from_the_basis(m):
    """Rebuild the identity basis: the held-out names are not among its targets, and it is the packaged basis."""
    from fdt.build_model import Builder, portable
    from fdt.source import Source, fetch_wheel

    b = Builder(Source(fetch_wheel()), log=lambda *a, **k: None)
    b.head_region()
    b.identity()
    assert not set(b.identity_names) & set(HELDOUT_TARGETS)
    assert sorted(b.identity_heldout) == sorted(HELDOUT_TARGETS)
    assert len(b.identity_names) == json.loads((PACKAGE_DATA / "MANIFEST.json").read_text())[
        "head_model"]["measured"]["identity_targets"]
    assert np.array_equal(portable({"b": b.id_basis.astype(np.float32)})["b"], m.id_basis)
    # and the held-out local fields really lie mostly outside its span (nose-hump-incr least: it resembles the nose
    # scale/translation sliders)
    from groundtruth.heldout import heldout_fields

    F = heldout_fields()
    B = m.id_basis.reshape(m.n_id, -1).astype(np.float64)
    frac = {str(n): np.linalg.norm(d.reshape(-1) - B.T @ (B @ d.reshape(-1))) / np.linalg.norm(d)
            for n, d in zip(F["names"], F["fields"]) if str(n) in HELDOUT_LOCAL}
    assert len(frac) == len(HELDOUT_LOCAL)
    assert min(frac.values()) > 0.35 and np.median(list(frac.values())) > 0.85, frac


def test_heldout_identity_is_deterministic(tmp_path, monkeypatch, performers):
    import groundtruth.heldout as h

    monkeypatch.setenv("FACECORE_CACHE", str(tmp_path))  # recompute from the wheel, not from the cache
    h.heldout_fields.cache_clear()
    try:
        fresh = h.heldout_identity(SEEDS[0])
        again = h.heldout_identity(SEEDS[0])  # now from the new cache file
    finally:
        h.heldout_fields.cache_clear()
    assert list((tmp_path / "heldout").glob("identity-201-*.npz"))
    assert np.array_equal(again, fresh)
    # recomputed from the wheel: the same performer (to rounding: another BLAS thread count reorders sums)
    assert np.abs(fresh - performers[SEEDS[0]]).max() < 1e-9
    assert not np.allclose(performers[201], performers[202])
    assert np.allclose(h.heldout_identity(SEEDS[0], scale=0.0), h.heldout_fields()["mean"])


def test_heldout_identity_is_a_plausible_head(m, performers):
    from facecore import fdt

    f0 = fdt.fapu(m, m.mean)
    for seed, V in performers.items():
        assert V.shape == m.mean.shape and V.dtype == np.float64 and np.isfinite(V).all()
        d = np.linalg.norm(V - m.mean, axis=1)
        rms = np.sqrt((d ** 2).mean())
        assert 1.0 < rms < 4.0, (seed, rms)  # a different face, of about the build prior's 1-sigma size
        assert np.percentile(d, 99) < 10.0 and d.max() < 15.0, (seed, d.max())
        # proportions stay human: the FAPU distances within 15 % of the mean head's, the lid opening IRISD0
        # within 25 % (two eye-height sliders are held out, and the opening is small)
        f = fdt.fapu(m, V)
        for k in ("IRISD0", "ES0", "ENS0", "MNS0", "MW0"):
            assert abs(f[k] / f0[k] - 1) < (0.25 if k == "IRISD0" else 0.15), (seed, k, f[k], f0[k])
        # no folded skin on the face surface (the silhouette candidates: no scalp/neck/ears, no lid or lip rims,
        # whose thin rim triangles turn steeply under any eye/lip change, even in samples of the basis itself):
        # normals within 60 deg of the mean's
        sil = np.zeros(m.n_vertices, bool)
        sil[m.silhouette_candidates] = True
        T = m.triangles[sil[m.triangles].all(1)]

        def normals(P):
            n = np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])
            return n / np.linalg.norm(n, axis=1, keepdims=True)
        assert np.min(np.sum(normals(V) * normals(m.mean), axis=1)) > 0.5, seed


def test_heldout_helpers_follow_the_performer(m):
    from groundtruth.heldout import heldout_helpers

    H, H0 = heldout_helpers(201), heldout_helpers(201, scale=0.0)
    assert set(H) == set(m.helpers)
    for k, (v, _) in m.helpers.items():
        assert H[k].shape == v.shape and np.abs(H0[k] - v).max() < 1e-4, k
        assert 0.1 < np.linalg.norm(H[k] - v, axis=1).max() < 10.0, k
    # the eyeballs stay centred in the lid openings of the performer (the mean head's unmoved eyeballs would not)
    from groundtruth.heldout import heldout_identity

    V = heldout_identity(201)
    for side, eye in (("l", "eye_l"), ("r", "eye_r")):
        rim = V[m.loops[f"eye_{side}"]].mean(0)
        front = H[eye][np.argsort(-H[eye][:, 2], kind="stable")[:8]].mean(0)  # the pupil disc, as in the build
        rim0 = m.mean[m.loops[f"eye_{side}"]].mean(0)
        front0 = m.helpers[eye][0][np.argsort(-m.helpers[eye][0][:, 2], kind="stable")[:8]].mean(0)
        assert np.abs((front - rim)[:2] - (front0 - rim0)[:2]).max() < 0.5, side


def test_heldout_identity_is_not_in_the_basis(m, performers):
    from groundtruth.heldout import heldout_residual_mm

    face = np.setdiff1d(np.arange(m.n_vertices), m.artificial_contour)
    for seed, V in performers.items():
        assert heldout_residual_mm(V, model=m) > 1.0, seed
        assert heldout_residual_mm(V, model=m, vertices=face) > 1.0, seed
        assert heldout_residual_mm(V, model=m, expression=True) > 0.8, seed
    # control: a face drawn from the basis itself is explained exactly, at the same size
    a = m.sample_identity(np.random.default_rng(201))
    assert heldout_residual_mm(m.shape(a_id=a), model=m) < 1e-3

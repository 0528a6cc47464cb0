"""The bounded least-squares FAP solver: agreement with scipy's lsq_linear, synthetic round trip."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from facecore.fap import solver, synthetic
from facecore.fap.solver import BoxLSQ, SolverError, solve_box_qp


def _reference(s: BoxLSQ, d):
    A, sw = s.augmented()
    target = np.concatenate([sw * d, np.zeros(s.n)])
    return lsq_linear(A, target, bounds=(s.lo, s.hi), method="bvls", tol=1e-15, lsmr_tol=None).x


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("ridge", [0.0, 1e-4, 1e-1])
def test_agrees_with_lsq_linear_on_random_problems(seed, ridge):
    rng = np.random.default_rng(seed)
    m, n = 120, 40
    C = rng.normal(size=(m, n)) * rng.uniform(0.01, 2.0, size=n)
    lo = -rng.uniform(0, 2, n)
    hi = rng.uniform(0, 2, n)
    lo[:5] = 0.0  # unidirectional FAPs
    truth = rng.normal(size=n) * 2  # many components outside the box -> many active bounds
    d = C @ truth + rng.normal(0, 0.1, m)
    w = rng.uniform(0.2, 3.0, m // 3) if seed % 2 else None
    s = BoxLSQ(C, lo, hi, ridge=ridge, vertex_weights=w)
    x = s.solve(d, warm=False)
    ref = _reference(s, d)
    assert np.linalg.norm(x - ref) <= 1e-6 * np.linalg.norm(ref)
    assert np.all(x >= lo) and np.all(x <= hi)
    n_active = int(np.sum((x == lo) | (x == hi)))
    assert 5 <= n_active < n  # the test exercises the active set


def test_warm_start_gives_the_same_optimum():
    rng = np.random.default_rng(11)
    C = rng.normal(size=(90, 30))
    s = BoxLSQ(C, -np.ones(30), np.ones(30), ridge=0.0)
    for _ in range(20):
        d = C @ rng.normal(size=30) * 1.5
        x_warm = s.solve(d)  # warm from the previous (unrelated) frame
        x_cold, _ = solve_box_qp(s.G, s.rhs(d), s.lo, s.hi)
        np.testing.assert_allclose(x_warm, x_cold, rtol=0, atol=1e-9)


def test_unconstrained_interior_solution_is_plain_least_squares():
    rng = np.random.default_rng(5)
    C = rng.normal(size=(60, 10))
    truth = rng.uniform(-0.5, 0.5, 10)
    d = C @ truth
    x = BoxLSQ(C, -np.ones(10), np.ones(10), ridge=0.0).solve(d)
    np.testing.assert_allclose(x, truth, atol=1e-10)


def test_pinned_variables_and_singular_problems():
    rng = np.random.default_rng(2)
    C = rng.normal(size=(30, 6))
    lo, hi = -np.ones(6), np.ones(6)
    lo[2] = hi[2] = 0.25
    x = BoxLSQ(C, lo, hi, ridge=0.0).solve(C @ rng.normal(size=6))
    assert x[2] == 0.25
    C2 = C.copy()
    C2[:, 3] = C2[:, 4]  # two identical FAP columns: singular without a ridge
    with pytest.raises(SolverError, match="singular"):
        BoxLSQ(C2, -np.ones(6), np.ones(6), ridge=0.0).solve(C2 @ np.full(6, 0.1))
    x = BoxLSQ(C2, -np.ones(6), np.ones(6), ridge=1e-4).solve(C2 @ np.full(6, 0.1))
    assert x[3] == pytest.approx(x[4], abs=1e-6)  # the ridge splits the ambiguity evenly
    with pytest.raises(SolverError, match="zero"):
        C3 = C.copy()
        C3[:, 1] = 0
        BoxLSQ(C3, -np.ones(6), np.ones(6))
    with pytest.raises(SolverError, match="lo <= hi"):
        BoxLSQ(C, np.ones(6), -np.ones(6))


def test_synthetic_fdt_round_trip_within_5_percent_of_range():
    """Random FAPs within range -> dS through the (synthetic) FDT + 0.15 mm noise -> FAPs back."""
    fdt = synthetic.make_fdt()
    n = len(fdt.fap_ids)
    C = fdt.basis.reshape(n, -1).T
    lo, hi = fdt.ranges[:, 0], fdt.ranges[:, 1]
    s = BoxLSQ(C, lo, hi)
    rng = np.random.default_rng(42)
    err = []
    for _ in range(150):
        a = rng.uniform(lo, hi)
        d = C @ a + rng.normal(0, 0.15, C.shape[0])
        x = s.solve(d)
        assert np.all(x >= lo) and np.all(x <= hi)
        err.append((x - a) / (hi - lo))
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    assert rms.max() < 0.05, dict(zip(fdt.names, rms.round(4)))
    # and the check is not vacuous: with 2 mm noise the worst FAPs do exceed 5 %
    err = [(s.solve(C @ (a := rng.uniform(lo, hi)) + rng.normal(0, 2.0, C.shape[0])) - a) / (hi - lo)
           for _ in range(60)]
    assert np.sqrt(np.mean(np.square(err), axis=0)).max() > 0.05


def test_expression_projection_equals_projecting_the_displacement():
    fdt = synthetic.make_fdt()
    n = len(fdt.fap_ids)
    s = BoxLSQ(fdt.basis.reshape(n, -1).T, fdt.ranges[:, 0], fdt.ranges[:, 1])
    rng = np.random.default_rng(0)
    E = rng.normal(0, 0.5, size=(7,) + fdt.mean.shape)  # a 7-unit expression basis, mm per unit
    e = rng.normal(size=7)
    P = s.project(E)
    np.testing.assert_allclose(P @ e, s.rhs(np.tensordot(e, E, axes=1)), rtol=1e-10, atol=1e-10)
    assert solver.DEFAULT_RIDGE > 0

"""Bounded linear least squares for FAP estimation, in NumPy.

Per frame we solve ::

    min_a  || W^(1/2) (C a - d) ||^2  +  lam * sum_k G0_kk a_k^2      s.t.  lo <= a <= hi

* ``a`` (n,) FAP values in FAP units (FAPU = FAPU0/1024, or AU), ``n`` ~ 30-60 observable FAPs;
* ``C`` (3V, n): column k is the head-frame displacement (mm, flattened x,y,z per vertex) of ONE unit of
  FAP k (the FDT basis, scaled to the performer's FAPUs);
* ``d`` (3V,) the observed expression displacement dS = S - S_id (mm, head frame);
* ``W`` per-vertex weights (default 1; see below), ``G0 = C^T W C``.

Everything that does not depend on the frame is precomputed once per clip (:class:`BoxLSQ`): the
Gram matrix ``G = C^T W C + lam diag(G0)``, and, when dS is a linear function of the tracker's
expression coefficients (dS = E e, which is how the head model works), the projection
``P = C^T W E`` so that the per-frame right-hand side is ``b = P e`` (n x K, a few microseconds) and
the (3V)-sized data is never touched again; Cholesky factors of G on the free sets met are cached. The per-frame problem is then a strictly convex box QP
``min 1/2 a^T G a - b^T a`` solved by a primal active-set method (:func:`solve_box_qp`): exact to
rounding in a finite number of steps, each one a Cholesky solve on the free variables. Warm-started
from the previous frame (its solution and therefore its set of FAPs at a bound), a frame typically
takes 1-3 steps.

Choices (and why):

* **Ridge** ``lam`` (default 1e-4), relative to each column's own energy ``G0_kk``: unit-free (the same
  for FAPs in MNS, IRISD or AU and for any mesh resolution). Some FAP pairs move nearly the same
  vertices (inner vs outer lip FAPs, 4/51, 5/52, ...), which makes ``G0`` ill conditioned: without a
  ridge, noise is turned into large opposite-sign trades between the pair. 1e-4 costs a 0.01 %
  shrinkage on well-determined FAPs and makes G safely positive definite.
* **Weights**: uniform by default. Vertices outside the FDT's support contribute only a constant
  to the objective, so they never affect the answer; within the support the basis is local, so
  weights only decide trade-offs in overlaps. ``vertex_weights`` (V,) lets a caller down-weight
  vertices it trusts less (e.g. a jaw contour fitted to a silhouette).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf as _dpotrf
from scipy.linalg.lapack import dpotrs as _dpotrs

DEFAULT_RIDGE = 1e-4
MAX_CONDITION = 1e12
_CACHE_SIZE = 512  # free sets remembered per problem


class SolverError(ValueError):
    """Inconsistent solver inputs (shapes, bounds, a singular problem)."""


def _cholesky(A: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor of the symmetric positive definite A (LAPACK potrf)."""
    c, info = _dpotrf(A, lower=0, clean=1)
    if info != 0:
        raise SolverError("the FAP least-squares problem is singular (G is not positive definite on the "
                          "free FAPs); use a ridge > 0 or drop unobservable FAPs")
    return c


def solve_box_qp(G: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 x0: np.ndarray | None = None, max_iter: int | None = None,
                 tol: float = 1e-12, cache: dict | None = None) -> tuple[np.ndarray, int]:
    """Minimise ``1/2 x^T G x - b^T x`` subject to ``lo <= x <= hi`` (G symmetric positive definite).

    Primal active-set method. The iterate is always feasible; each step solves the unconstrained
    problem on the free variables with the fixed ones held at their bounds, moves as far towards it
    as the bounds allow (fixing the variable that blocks), and when the free-variable optimum is
    feasible releases the fixed variable whose Lagrange multiplier is most negative. ``x0`` warm
    starts (its variables at a bound start fixed). ``cache`` (a dict owned by the caller, for this
    ``G`` only) keeps the Cholesky factor of ``G`` on each free set met so far, so that frames whose
    set of FAPs at a bound was seen before cost two triangular solves per step. Returns
    ``(x, iterations)``; the result lies in the box exactly.
    """
    n = len(b)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    x = np.zeros(n) if x0 is None else np.array(x0, dtype=np.float64)
    np.clip(x, lo, hi, out=x)
    # state: 0 free, -1 fixed at lo, +1 fixed at hi
    state = np.zeros(n, dtype=np.int8)
    state[x <= lo] = -1
    state[x >= hi] = 1
    pinned = lo == hi
    state[pinned] = -1
    max_iter = max_iter or 3 * n + 20
    scale = max(1.0, float(np.abs(b).max(initial=0.0)))
    it = 0
    for it in range(1, max_iter + 1):
        key = state.tobytes() if cache is not None else None
        entry = cache.get(key) if key is not None else None
        if entry is None:
            idx = np.flatnonzero(state == 0)
            fidx = np.flatnonzero(state)
            chol = _cholesky(G[idx][:, idx]) if len(idx) else None
            Gfa = G[idx][:, fidx] if len(idx) and len(fidx) else None
            # multiplier sign per fixed variable: at lo the multiplier is g, at hi -g (both must be
            # >= 0), so viol = sign * g with sign -1 at lo, +1 at hi, 0 for pinned (lo == hi)
            sign = np.where(pinned[fidx], 0.0, state[fidx].astype(np.float64))
            entry = (idx, fidx, chol, Gfa, lo[idx], hi[idx], G[fidx], sign)
            if key is not None:
                if len(cache) >= _CACHE_SIZE:
                    cache.clear()
                cache[key] = entry
        idx, fidx, chol, Gfa, lof, hif, Gfix, sign = entry
        if len(idx):
            rhs = b[idx]
            if Gfa is not None:
                rhs = rhs - Gfa @ x[fidx]
            y, _ = _dpotrs(chol, rhs, lower=0)
            xf = x[idx]
            if not ((y < lof).any() or (y > hif).any()):
                x[idx] = y
            else:
                p = y - xf
                with np.errstate(divide="ignore", invalid="ignore"):
                    t_lo = np.where(p < 0, (lof - xf) / p, np.inf)
                    t_hi = np.where(p > 0, (hif - xf) / p, np.inf)
                t = np.minimum(t_lo, t_hi)
                j = int(np.argmin(t))
                alpha = min(max(float(t[j]), 0.0), 1.0)
                x[idx] = xf + alpha * p
                # fix the blocking variable and every other one that reached a bound with it
                reach = alpha * (1.0 + 1e-12) + 1e-15
                at_lo = (p < 0) & (t_lo <= reach)
                at_hi = (p > 0) & (t_hi <= reach)
                if p[j] < 0:
                    at_lo[j] = True
                else:
                    at_hi[j] = True
                state[idx[at_lo]] = -1
                state[idx[at_hi]] = 1
                x[idx[at_lo]] = lof[at_lo]
                x[idx[at_hi]] = hif[at_hi]
                continue
        # free subproblem solved: check the multipliers of the fixed variables
        if not len(fidx):
            break
        viol = sign * (Gfix @ x - b[fidx])
        j = int(np.argmax(viol))
        if viol[j] <= tol * scale:
            break
        state[fidx[j]] = 0
    else:
        raise SolverError(f"active-set solver did not converge in {max_iter} iterations")
    np.clip(x, lo, hi, out=x)
    return x, it


class BoxLSQ:
    """Per-clip precomputation for ``min ||W^(1/2)(C a - d)||^2 + ridge`` with box bounds.

    ``C`` (m, n) columns in mm per FAP unit (m = 3V, rows ordered x0,y0,z0,x1,...); ``lo``/``hi`` (n,)
    in FAP units; ``vertex_weights`` (V,) or ``row_weights`` (m,); ``ridge`` relative to diag(C^T W C): one
    for every column, or (n,) per column.
    """

    def __init__(self, C: np.ndarray, lo, hi, ridge: float | np.ndarray = DEFAULT_RIDGE,
                 vertex_weights: np.ndarray | None = None, row_weights: np.ndarray | None = None):
        C = np.asarray(C, dtype=np.float64)
        if C.ndim != 2:
            raise SolverError(f"C must be (m, n), got shape {C.shape}")
        m, n = C.shape
        self.lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        self.hi = np.asarray(hi, dtype=np.float64).reshape(-1)
        if self.lo.shape != (n,) or self.hi.shape != (n,):
            raise SolverError(f"bounds must be ({n},), got {self.lo.shape} / {self.hi.shape}")
        if np.any(self.lo > self.hi) or not (np.isfinite(self.lo).all() and np.isfinite(self.hi).all()):
            raise SolverError("bounds must be finite with lo <= hi")
        if vertex_weights is not None:
            vw = np.asarray(vertex_weights, dtype=np.float64).reshape(-1)
            if vw.shape[0] * 3 != m:
                raise SolverError(f"vertex_weights must have {m // 3} entries, got {vw.shape[0]}")
            row_weights = np.repeat(vw, 3)
        if row_weights is not None:
            row_weights = np.asarray(row_weights, dtype=np.float64).reshape(-1)
            if row_weights.shape != (m,) or np.any(row_weights < 0):
                raise SolverError("row weights must be (m,) and non-negative")
        self.w = row_weights
        self.C = C
        self.CtW = (C * row_weights[:, None]).T if row_weights is not None else C.T  # (n, m)
        G0 = self.CtW @ C
        self.diag0 = np.diag(G0).copy()
        if np.any(self.diag0 <= 0):
            bad = np.flatnonzero(self.diag0 <= 0)
            raise SolverError(f"columns {bad.tolist()} of C are zero (unobservable FAPs); drop them")
        self.ridge = float(ridge) if np.ndim(ridge) == 0 else np.asarray(ridge, dtype=np.float64).reshape(n)
        self.G = G0 + np.diag(self.ridge * self.diag0)
        # condition number of the scale-normalised Gram matrix (unit-free)
        dn = 1.0 / np.sqrt(np.diag(self.G))
        self.condition = float(np.linalg.cond(self.G * dn[:, None] * dn[None, :]))
        if not self.condition < MAX_CONDITION:
            raise SolverError(f"the FAP least-squares problem is singular or nearly so (condition "
                              f"{self.condition:.3g}): two FAP columns move the same vertices the same "
                              "way; use a ridge > 0 or drop one of them")
        self.n = n
        self.last = None
        self._cache: dict = {}

    def reset(self) -> None:
        """Forget the warm start and the cached free-set inverses (start of a new clip)."""
        self.last = None
        self._cache.clear()

    def rhs(self, d: np.ndarray) -> np.ndarray:
        """b = C^T W d for one displacement d (m,) or (V, 3)."""
        return self.CtW @ np.asarray(d, dtype=np.float64).reshape(-1)

    def project(self, E: np.ndarray) -> np.ndarray:
        """P = C^T W E for a displacement basis E (m, K) or (K, V, 3): then ``b = P @ e``."""
        E = np.asarray(E, dtype=np.float64)
        if E.ndim == 3:
            E = E.reshape(E.shape[0], -1).T
        return self.CtW @ E

    def solve_rhs(self, b: np.ndarray, x0: np.ndarray | None = None, warm: bool = True) -> np.ndarray:
        """The bounded solution for right-hand side ``b``; warm-starts from the previous call unless
        ``x0`` is given or ``warm`` is False."""
        if x0 is None and warm:
            x0 = self.last
        x, _ = solve_box_qp(self.G, b, self.lo, self.hi, x0=x0, cache=self._cache)
        self.last = x
        return x

    def solve(self, d: np.ndarray, x0: np.ndarray | None = None, warm: bool = True) -> np.ndarray:
        """FAP values (n,) for one displacement ``d`` (m,) or (V, 3), mm."""
        return self.solve_rhs(self.rhs(d), x0=x0, warm=warm)

    def augmented(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, s)`` with ``||A a - [sqrt(W) d; 0]||^2`` equal to this objective (for checking against
        ``scipy.optimize.lsq_linear``): A = [sqrt(W) C; sqrt(ridge diag0) I]; s = sqrt(W)."""
        s = np.sqrt(self.w) if self.w is not None else np.ones(self.C.shape[0])
        A = np.vstack([self.C * s[:, None], np.diag(np.sqrt(self.ridge * self.diag0))])
        return A, s

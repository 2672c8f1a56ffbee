"""A primal-dual interior-point method for the engine's QPs: a banded Hessian and polygon rows.

    min  w'P w / 2 + q'w   s.t.  G_r . w_{b(r)} <= h_r   (row r constrains one 2-vector block b(r))

The positions-only projection QP has exactly this shape: P is banded (velocities and controls
are differences of positions) and each polygon row touches the position of one step. So every
Newton matrix P + G' D G is banded like P (the rows add 2 x 2 blocks on its diagonal) and costs
one banded Cholesky (LAPACK pbtrf): O(N), with no symbolic analysis to repeat per node.

For any multipliers z >= 0 the dual function

    g(z) = -(q + G'z)' P^-1 (q + G'z) / 2 - h'z

is a lower bound on the QP (weak duality), with P factored once per problem. The iterates keep
z > 0, so each iteration yields a rigorous bound, whatever the tolerance; the method stops as
soon as that bound reaches a caller's cutoff (a node that cannot beat the incumbent needs no
more precision than that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dpbtrf, dpbtrs

STEP_FRACTION = 0.99  # of the way to the boundary of s, z >= 0
GAP_TOL = 1e-8  # relative duality gap at which a QP counts as solved (its bound is rigorous anyway)
FEAS_TOL = 1e-9  # m, primal residual (hull membership is checked to 1e-7)


@dataclass(frozen=True)
class BandedResult:
    status: str  # "solved", "cutoff" (the bound reached the cutoff) or "max_iter"
    x: np.ndarray
    z: np.ndarray  # one multiplier per row
    objective: float  # w'Pw/2 + q'w at x
    bound: float  # g(z): a lower bound on the QP's optimum
    iterations: int


class BandedQP:
    """P in LAPACK's upper banded storage: ab[u + i - j, j] = P[i, j] for i <= j."""

    def __init__(self, ab: np.ndarray, q: np.ndarray):
        self.ab, self.q = ab, q
        self.u, self.n = ab.shape[0] - 1, ab.shape[1]
        if self.u < 1:
            raise ValueError("the Hessian band must hold the 2 x 2 blocks of the rows")
        self._chol_P = _factor(ab)
        n, u = self.n, self.u
        offsets = list(range(-u, u + 1))
        self._P = sp.diags([ab[u - abs(k), abs(k):] for k in offsets], offsets, shape=(n, n), format="csr")

    def _dual(self, z: np.ndarray, Gt: sp.csr_matrix, h: np.ndarray) -> float:
        r = self.q + Gt @ z
        return float(-0.5 * r @ _solve(self._chol_P, r) - h @ z)

    def rows(self, block: np.ndarray, G: np.ndarray) -> sp.csr_matrix:
        """The rows as a sparse matrix over w."""
        m = len(block)
        return sp.csr_matrix((G.ravel(), np.column_stack([2 * block, 2 * block + 1]).ravel(),
                              np.arange(0, 2 * m + 1, 2)), shape=(m, self.n))

    def solve(self, block: np.ndarray, G: np.ndarray, h: np.ndarray, cutoff: float = np.inf,
              max_iter: int = 60) -> BandedResult:
        """Rows G[r] . w[2 block[r] : 2 block[r] + 2] <= h[r]; stop early once the bound >= cutoff."""
        q, u, P = self.q, self.u, self._P
        Gs = self.rows(block, G)
        Gt = Gs.T.tocsr()

        def newton_matrix(d):
            ab = self.ab.copy()
            nb = self.n // 2
            ab[u, 0::2] += np.bincount(block, weights=d * G[:, 0] ** 2, minlength=nb)
            ab[u, 1::2] += np.bincount(block, weights=d * G[:, 1] ** 2, minlength=nb)
            ab[u - 1, 1::2] += np.bincount(block, weights=d * G[:, 0] * G[:, 1], minlength=nb)
            return _factor(ab)

        def objective(x):
            return 0.5 * x @ (P @ x) + q @ x

        m = len(h)
        if m == 0:
            x = _solve(self._chol_P, -q)
            f = objective(x)
            return BandedResult("solved", x, np.zeros(0), f, f, 0)
        # Start (as CVXOPT does) from the least-squares point of P x + q = 0, G x = h, shifted inside.
        chol = newton_matrix(np.ones(m))
        x = _solve(chol, -q + Gt @ h)
        r = Gs @ x - h
        s, z = -r, r.copy()
        s += max(0.0, -s.min()) + 1.0
        z += max(0.0, -z.min()) + 1.0
        best = -np.inf
        for it in range(1, max_iter + 1):
            r_d = P @ x + q + Gt @ z
            r_p = Gs @ x + s - h
            best = max(best, self._dual(z, Gt, h))
            f = objective(x)
            if best >= cutoff:
                return BandedResult("cutoff", x, z, f, best, it)
            if np.abs(r_p).max() <= FEAS_TOL and f - best <= GAP_TOL * max(1.0, abs(f)):
                return BandedResult("solved", x, z, f, best, it)
            mu = s @ z / m
            chol = newton_matrix(z / s)

            def direction(r_c):
                dx = _solve(chol, -r_d - Gt @ ((-r_c + z * r_p) / s))
                ds = -r_p - Gs @ dx
                return dx, ds, (-r_c - z * ds) / s

            dx, ds, dz = direction(s * z)
            a = min(1.0, _max_step(s, ds, z, dz))
            sigma = (((s + a * ds) @ (z + a * dz)) / m / mu) ** 3
            dx, ds, dz = direction(s * z + ds * dz - sigma * mu)
            a = min(1.0, STEP_FRACTION * _max_step(s, ds, z, dz))
            x, s, z = x + a * dx, s + a * ds, z + a * dz
        return BandedResult("max_iter", x, z, objective(x), best, max_iter)


def _max_step(s: np.ndarray, ds: np.ndarray, z: np.ndarray, dz: np.ndarray) -> float:
    """The largest step in (0, inf) keeping s + a ds >= 0 and z + a dz >= 0."""
    with np.errstate(divide="ignore"):
        return float(min(np.where(ds < 0, -s / ds, np.inf).min(), np.where(dz < 0, -z / dz, np.inf).min()))


def _factor(ab: np.ndarray) -> np.ndarray:
    """Banded Cholesky (LAPACK pbtrf, upper storage), without scipy's input checks."""
    c, info = dpbtrf(ab, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded Cholesky failed (pbtrf info {info})")
    return c


def _solve(c: np.ndarray, b: np.ndarray) -> np.ndarray:
    x, info = dpbtrs(c, b, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded solve failed (pbtrs info {info})")
    return x

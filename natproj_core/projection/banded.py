"""A primal-dual interior-point method for the engine's QPs: a banded Hessian and polygon rows.

    min  w'P w / 2 + q'w   s.t.  G_r . w_{b(r)} <= h_r            (row r constrains one 2-vector block b(r))
                              F_r . (w_{c(r)}, w_{c(r)+1}) <= f_r   (pair row r: two consecutive blocks)

The positions-only projection QP has exactly this shape: P is banded (velocities and controls
are differences of positions), each polygon row touches the position of one step and each rule
row (a velocity: the difference of two positions) the positions of two consecutive steps. So
every Newton matrix P + G' D G is banded like P (the rows add 2 x 2 and 4 x 4 blocks on its
diagonal, inside a band of half-width 4) and costs one banded Cholesky (LAPACK pbtrf): O(N),
with no symbolic analysis to repeat per node.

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
from scipy.linalg.blas import dsbmv
from scipy.linalg.lapack import dpbtrf, dpbtrs

STEP_FRACTION = 0.99  # of the way to the boundary of s, z >= 0
GAP_TOL = 1e-6  # relative duality gap at which a QP counts as solved (its bound is rigorous anyway)
FEAS_TOL = 1e-9  # m, primal residual (hull membership is checked to 1e-7)


@dataclass(frozen=True)
class PairRows:
    """Rows F[r] . (w_{c(r)}, w_{c(r)+1}) <= f[r] over two consecutive 2-vector blocks; their
    multipliers follow the single-block rows' in `BandedResult.z`."""

    block: np.ndarray  # (m,) c(r), the first of the two blocks
    F: np.ndarray  # (m, 4)
    f: np.ndarray  # (m,)

    @staticmethod
    def none() -> "PairRows":
        return PairRows(np.zeros(0, dtype=np.int64), np.zeros((0, 4)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.f)


@dataclass(frozen=True)
class BandedResult:
    status: str  # "solved", "cutoff" (the bound reached the cutoff) or "max_iter"
    x: np.ndarray
    z: np.ndarray  # one multiplier per row
    objective: float  # w'Pw/2 + q'w at x
    bound: float  # g(z): a lower bound on the QP's optimum
    iterations: int
    center: np.ndarray  # argmin of the Lagrangian at z, -P^-1 (q + G'z): where the bound's quadratic growth is centred


class BandedQP:
    """P in LAPACK's upper banded storage: ab[u + i - j, j] = P[i, j] for i <= j."""

    def __init__(self, ab: np.ndarray, q: np.ndarray, factor: np.ndarray | None = None):
        """`factor`: P's banded Cholesky factor, when the caller has it already (`self.factor`
        of a QP with the same P)."""
        self.ab, self.q = np.asfortranarray(ab), q
        self.u, self.n = ab.shape[0] - 1, ab.shape[1]
        if self.u < 1:
            raise ValueError("the Hessian band must hold the 2 x 2 blocks of the rows")
        self.factor = _factor(self.ab.copy(order="F")) if factor is None else factor

    def inverse_blocks(self) -> np.ndarray:
        """The 2 x 2 diagonal blocks of P^-1, (n / 2, 2, 2): one banded solve with n right-hand sides."""
        inv = _solve(self.factor, np.eye(self.n))
        k = np.arange(0, self.n, 2)
        return np.stack([inv[k, k], inv[k, k + 1], inv[k + 1, k], inv[k + 1, k + 1]], axis=-1).reshape(-1, 2, 2)

    def solve(self, block: np.ndarray, G: np.ndarray, h: np.ndarray, cutoff: float = np.inf,
              max_iter: int = 60, warm: tuple[np.ndarray, np.ndarray] | None = None,
              floor: float = 0.1, offset: float = 0.0, pairs: PairRows | None = None) -> BandedResult:
        """Rows G[r] . w[2 block[r] : 2 block[r] + 2] <= h[r], then `pairs`; stop early once the
        bound reaches `cutoff`. `warm` = (x, z) starts from a related solution, its slacks lifted
        to at least `floor` and its multipliers so that every product s z is at least `floor` too
        (measured: 8 % fewer iterations than lifting both to `floor`). The relative gap is
        measured on the objective plus `offset` (the caller's constant), the cost that matters,
        however large the constant.

        Mehrotra's predictor-corrector on  P x + q + G'z = 0,  G x + s = h,  s o z = mu,  with one
        banded factorisation per iteration."""
        pairs = PairRows.none() if pairs is None else pairs
        if len(pairs):
            h = np.concatenate([h, pairs.f])
        if len(pairs) and self.u < 3:
            raise ValueError("the Hessian band must hold the 4 x 4 blocks of the pair rows")
        q, m = self.q, len(h)
        rows = _Rows(block, G, self.u, self.n, self.ab.ravel(order="F"), pairs)
        Gx, Gtv, factor = rows.times, rows.transpose_times, rows.factor
        if m == 0:
            x = _solve(self.factor, -q)
            f = 0.5 * x @ self._times_P(x) + q @ x
            return BandedResult("solved", x, np.zeros(0), f, f, 0, x)
        # Start (as CVXOPT does) from the least-squares point of P x + q = 0, G x = h, shifted inside.
        if warm is None:
            x = _solve(factor(np.ones(m)), Gtv(h) - q)
            r = Gx(x) - h
            s = -r + max(0.0, r.max()) + 1.0
            z = r + max(0.0, -r.min()) + 1.0
        else:
            x = warm[0]
            s = np.maximum(h - Gx(x), floor)
            z = np.maximum(warm[1], floor / s)  # s z >= floor: the start is centred, not just inside
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._iterate(x, s, z, rows, h, q, m, cutoff, max_iter, offset)

    def _iterate(self, x, s, z, rows, h, q, m, cutoff, max_iter, offset) -> BandedResult:
        """The iterations. On an infeasible QP the multipliers run off to infinity (the bound's
        growth is the certificate) and may overflow: that ends in "max_iter", not in a warning."""
        Gx, Gtv, factor = rows.times, rows.transpose_times, rows.factor
        g, center = -np.inf, x
        for it in range(1, max_iter + 1):
            qz = q + Gtv(z)
            Px = self._times_P(x)
            r_d, r_p = Px + qz, Gx(x) + s - h
            center = -_solve(self.factor, qz)
            g = float(0.5 * qz @ center - h @ z)  # g(z)
            f = float(0.5 * x @ Px + q @ x)
            if g >= cutoff:
                return BandedResult("cutoff", x, z, f, g, it, center)
            if np.abs(r_p).max() <= FEAS_TOL and f - g <= GAP_TOL * max(1.0, abs(f + offset)):
                return BandedResult("solved", x, z, f, g, it, center)
            mu = s @ z / m
            d = z / s
            chol = factor(d)
            # Affine direction (r_c = s o z), then the corrected one; dz = -(r_c / s) - d ds.
            c = -z
            dx = _solve(chol, -r_d - Gtv(d * r_p + c))
            ds = -r_p - Gx(dx)
            dz = c - d * ds
            a = min(1.0, _max_step(s, ds, z, dz))
            sigma = (((s + a * ds) @ (z + a * dz)) / m / mu) ** 3
            c = -z - (ds * dz - sigma * mu) / s
            dx = _solve(chol, -r_d - Gtv(d * r_p + c))
            ds = -r_p - Gx(dx)
            dz = c - d * ds
            a = min(1.0, STEP_FRACTION * _max_step(s, ds, z, dz))
            x, s, z = x + a * dx, s + a * ds, z + a * dz
        return BandedResult("max_iter", x, z, float(0.5 * x @ self._times_P(x) + q @ x), g, max_iter, center)

    def _times_P(self, x: np.ndarray) -> np.ndarray:
        return dsbmv(self.u, 1.0, self.ab, x)


class _Rows:
    """The constraint rows of one solve, G[r] . w[2 block[r] : 2 block[r] + 2] <= h[r] and then
    the pair rows: products with the whole row matrix and its transpose, and the banded
    factorisation of P + G' diag(d) G."""

    def __init__(self, block: np.ndarray, G: np.ndarray, u: int, n: int, band: np.ndarray, pairs: PairRows):
        self.u, self.n, self.band = u, n, band  # band: P's band, flattened in Fortran order
        self.single = len(G)
        c0 = 2 * np.asarray(block, dtype=np.int64)
        # Every row as (columns, coefficients): two entries for a polygon row, four for a pair row.
        self.cols = [np.column_stack([c0, c0 + 1])]
        self.vals = [np.ascontiguousarray(G)]
        if len(pairs):
            c = 2 * np.asarray(pairs.block, dtype=np.int64)
            self.cols.append(np.column_stack([c, c + 1, c + 2, c + 3]))
            self.vals.append(np.ascontiguousarray(pairs.F))
        # Where each row's block G_r' G_r lands in the band (upper storage, Fortran order, as
        # LAPACK keeps it): entry (i, j), i <= j, at band row u + i - j of column j.
        self.band_at, self.outer = [], []
        for cols, vals in zip(self.cols, self.vals):
            k, l = np.triu_indices(cols.shape[1])
            self.band_at.append((u + cols[:, k] - cols[:, l] + (u + 1) * cols[:, l]).ravel())
            self.outer.append(vals[:, k] * vals[:, l])
        self.flat = np.concatenate([c.ravel() for c in self.cols])
        self.band_at = np.concatenate(self.band_at)

    def times(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate([(v * x[c]).sum(1) for c, v in zip(self.cols, self.vals)])

    def transpose_times(self, y: np.ndarray) -> np.ndarray:
        parts = np.split(y, [self.single])
        weighted = np.concatenate([(p[:, None] * v).ravel() for p, v in zip(parts, self.vals)])
        return np.bincount(self.flat, weighted, self.n)

    def factor(self, d: np.ndarray):
        """P + G' diag(d) G: each row adds its block on the diagonal."""
        u, n = self.u, self.n
        parts = np.split(d, [self.single])
        weighted = np.concatenate([(p[:, None] * o).ravel() for p, o in zip(parts, self.outer)])
        added = self.band + np.bincount(self.band_at, weighted, (u + 1) * n)
        return _factor(added.reshape(u + 1, n, order="F"))


def _max_step(s: np.ndarray, ds: np.ndarray, z: np.ndarray, dz: np.ndarray) -> float:
    """The largest step in (0, inf) keeping s + a ds >= 0 and z + a dz >= 0 (s, z > 0)."""
    rate = max(float((-ds / s).max()), float((-dz / z).max()))  # how fast the nearest boundary approaches
    return 1.0 / rate if rate > 0 else np.inf


def _factor(ab: np.ndarray) -> np.ndarray:
    """Banded Cholesky (LAPACK pbtrf, upper storage), without scipy's input checks."""
    c, info = dpbtrf(ab, lower=0, overwrite_ab=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded Cholesky failed (pbtrf info {info})")
    return c


def _solve(c: np.ndarray, b: np.ndarray) -> np.ndarray:
    x, info = dpbtrs(c, b, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"banded solve failed (pbtrs info {info})")
    return x

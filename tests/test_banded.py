"""The banded interior-point method against Clarabel on random QPs of the engine's shape."""

from __future__ import annotations

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from natproj_core.projection.banded import BandedQP, PairRows


def random_qp(seed: int, n_blocks: int = 30, u: int = 4):
    """A random SPD band of half-width u over 2 * n_blocks variables and polygon-like rows."""
    rng = np.random.default_rng(seed)
    n = 2 * n_blocks
    Bm = sp.diags([rng.normal(size=n - k) for k in range(u + 1)], list(range(u + 1)), shape=(n, n)).toarray()
    P = Bm @ Bm.T + 0.5 * np.eye(n)  # SPD, band half-width u (entries beyond u are zero)
    P[np.abs(np.subtract.outer(np.arange(n), np.arange(n))) > u] = 0.0
    P += np.eye(n) * max(0.0, 0.1 - np.linalg.eigvalsh(P).min())
    q = rng.normal(size=n) * 5
    block, G, h = [], [], []
    for b in sorted(rng.choice(n_blocks, size=n_blocks // 2, replace=False)):
        m = int(rng.integers(3, 8))
        angles = np.sort(rng.uniform(0, 2 * np.pi, m))
        G.append(np.column_stack([np.cos(angles), np.sin(angles)]))
        h.append(rng.uniform(0.2, 2.0, m))  # the origin is strictly inside: the rows are feasible
        block += [b] * m
    ab = np.vstack([np.pad(np.diagonal(P, k), (k, 0)) for k in range(u, -1, -1)])
    return P, q, np.array(block), np.vstack(G), np.concatenate(h), ab


def clarabel_optimum(P, q, block, G, h) -> float:
    n = len(q)
    rows = np.repeat(np.arange(len(h)), 2)
    cols = np.column_stack([2 * block, 2 * block + 1]).ravel()
    A = sp.csc_matrix((G.ravel(), (rows, cols)), shape=(len(h), n))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P), format="csc"), q, A, h,
                                 [clarabel.NonnegativeConeT(len(h))], settings).solve()
    return float(sol.obj_val)


@pytest.mark.parametrize("seed", range(12))
def test_banded_ipm_matches_clarabel_and_its_bound_is_a_bound(seed):
    P, q, block, G, h, ab = random_qp(seed)
    qp = BandedQP(ab, q)
    res = qp.solve(block, G, h)
    best = clarabel_optimum(P, q, block, G, h)
    assert res.status == "solved"
    assert res.objective == pytest.approx(best, rel=1e-6, abs=1e-6)
    assert res.bound <= best + 1e-7 * max(1.0, abs(best))
    x = res.x
    assert (G[:, 0] * x[2 * block] + G[:, 1] * x[2 * block + 1] - h).max() <= 1e-8
    # The centre of the bound is the Lagrangian's minimiser: P c + q + G'z = 0.
    Gz = np.zeros(len(q))
    np.add.at(Gz, 2 * block, G[:, 0] * res.z)
    np.add.at(Gz, 2 * block + 1, G[:, 1] * res.z)
    np.testing.assert_allclose(P @ res.center + q + Gz, 0.0, atol=1e-8)
    # Warm-started from its own solution it lands on the same optimum.
    again = qp.solve(block, G, h, warm=(res.x, res.z))
    assert again.objective == pytest.approx(res.objective, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_cutoff_stops_early_with_a_valid_bound(seed):
    P, q, block, G, h, ab = random_qp(seed)
    qp = BandedQP(ab, q)
    best = clarabel_optimum(P, q, block, G, h)
    full = qp.solve(block, G, h)
    cut = qp.solve(block, G, h, cutoff=best - 0.05 * abs(best) - 1.0)
    assert cut.status == "cutoff" and cut.iterations <= full.iterations
    assert best - 0.05 * abs(best) - 1.0 <= cut.bound <= best + 1e-9
    assert qp.solve(block, G, h, cutoff=best + 1.0).status == "solved"  # an unreachable cutoff changes nothing


def test_no_rows_is_the_unconstrained_minimum():
    P, q, _, _, _, ab = random_qp(0)
    res = BandedQP(ab, q).solve(np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0))
    np.testing.assert_allclose(res.x, np.linalg.solve(P, -q), atol=1e-9)
    assert res.bound == pytest.approx(res.objective)


@pytest.mark.parametrize("seed", range(6))
def test_pair_rows_over_two_blocks_match_clarabel(seed):
    """Rows over two consecutive blocks (a rule on a velocity) with the polygon rows."""
    P, q, block, G, h, ab = random_qp(seed)
    rng = np.random.default_rng(100 + seed)
    n_blocks = len(q) // 2
    first = np.sort(rng.choice(n_blocks - 1, size=10, replace=False))
    F = rng.normal(size=(10, 4))
    f = rng.uniform(0.1, 1.0, 10)  # the origin is strictly inside again
    res = BandedQP(ab, q).solve(block, G, h, pairs=PairRows(first, F, f))
    A = np.zeros((len(h) + len(f), len(q)))
    A[np.arange(len(h)), 2 * block], A[np.arange(len(h)), 2 * block + 1] = G[:, 0], G[:, 1]
    for r, (c, row) in enumerate(zip(first, F)):
        A[len(h) + r, 2 * c:2 * c + 4] = row
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    best = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(P), format="csc"), q, sp.csc_matrix(A), np.concatenate([h, f]),
                                  [clarabel.NonnegativeConeT(len(A))], settings).solve()
    assert res.status == "solved"
    assert res.objective == pytest.approx(best.obj_val, rel=1e-6, abs=1e-6)
    assert res.bound <= best.obj_val + 1e-7 * max(1.0, abs(best.obj_val))
    assert (A @ res.x - np.concatenate([h, f])).max() <= 1e-8
    np.testing.assert_allclose(P @ res.center + q + A.T @ res.z, 0.0, atol=1e-8)

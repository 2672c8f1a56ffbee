"""The reference answer for tests on tiny instances: every hull sequence, one QP each."""

from __future__ import annotations

import itertools

from natproj_core.projection.problem import ProjectionProblem


def brute_force(problem: ProjectionProblem) -> tuple[float, dict[int, int]]:
    steps = problem.enforced
    best, arg = float("inf"), {}
    for combo in itertools.product(*[range(len(problem.hulls(t))) for t in steps]):
        seq = dict(zip(steps, combo))
        sol = problem.qp.solve_sequence(seq)
        if sol.ok and sol.objective < best:
            best, arg = sol.objective, seq
    return best, arg

"""The project's projection engine: branch-and-bound over hull choices with QP node bounds.

Node relaxation: steps whose hull is fixed are constrained to that hull; the others to the
convex hull of their step's union. Branching: the step whose relaxed position is farthest from
every hull, one child per hull. Incumbents: the nearest-hull rounding of each node's solution,
solved as a fixed-sequence QP. Nodes are explored best-bound first, so the smallest open bound
is the global lower bound; the search stops when it is within `gap` of the incumbent.
"""

from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from natproj_core.hulls import Hull, from_vertices
from natproj_core.projection import FEASIBILITY_TOL, ProjectionProblem, ProjectionResult, QPSolution, relative_gap



@dataclass
class _Node:
    bound: float
    fixed: dict[int, int]
    sol: QPSolution


def union_hull(hulls: tuple[Hull, ...]) -> Hull:
    if len(hulls) == 1:
        return hulls[0]
    pts = np.vstack([h.vertices for h in hulls])
    return from_vertices(pts[ConvexHull(pts).vertices])


def solve_engine(problem: ProjectionProblem, time_limit: float = 60.0, gap: float = 1e-4) -> ProjectionResult:
    start = time.perf_counter()
    qp, steps = problem.qp, problem.enforced
    reason = problem.structural_infeasibility()
    if reason:
        return _finish(problem, "infeasible", None, float("inf"), 0, start, reason)
    union = {t: union_hull(problem.hulls(t)) for t in steps}

    def relax(fixed: dict[int, int]) -> QPSolution:
        cons = {}
        for t in steps:
            hull = problem.hulls(t)[fixed[t]] if t in fixed else union[t]
            cons[t] = (hull.G, hull.h)
        return qp.solve(cons)

    def violations(sol: QPSolution, fixed: dict[int, int]) -> dict[int, tuple[float, int]]:
        """Per free step: (distance to the nearest hull, that hull)."""
        out = {}
        for t in steps:
            if t in fixed:
                continue
            y = sol.x[t, [0, 2]]
            viol = np.array([h.violation(y) for h in problem.hulls(t)])
            j = int(np.argmin(viol))
            out[t] = (max(float(viol[j]), 0.0), j)
        return out

    best_obj, best = float("inf"), None

    def try_incumbent(seq: dict[int, int]) -> None:
        nonlocal best_obj, best
        cand = qp.solve_sequence(seq)
        if cand.ok and cand.objective < best_obj:
            best_obj, best = cand.objective, (cand, dict(seq))

    def polish(sol: QPSolution, fixed: dict[int, int]) -> None:
        """Round to the nearest hulls, re-solve, and repeat while the rounding changes."""
        seen = set()
        while sol is not None and sol.ok:
            seq = {**{t: j for t, (_, j) in violations(sol, {}).items()}, **fixed}
            key = tuple(sorted(seq.items()))
            if key in seen:
                return
            seen.add(key)
            before = best_obj
            try_incumbent(seq)
            if best_obj >= before:
                return
            sol = best[0]

    # The position at step 1 is fixed by x_0, so its hull is known before any search.
    fixed_root: dict[int, int] = {}
    if steps and steps[0] == 1:
        p1 = (problem.dynamics.A @ problem.reference[0])[[0, 2]]
        fixed_root = {1: int(np.argmin([h.violation(p1) for h in problem.hulls(1)]))}

    root = relax(fixed_root)
    nodes = 1
    if root.ok:
        polish(root, fixed_root)
    if not root.ok:
        return _finish(problem, "infeasible", None, root.bound, nodes, start,
                       "no trajectory reaches the union of the hulls at every enforced step")
    counter = itertools.count()
    heap: list[tuple[float, int, _Node]] = [(root.bound, next(counter), _Node(root.bound, fixed_root, root))]
    lower = root.bound
    status = "optimal"
    while heap:
        lower = heap[0][0]
        if relative_gap(best_obj, lower) <= gap:
            break
        if time.perf_counter() - start > time_limit:
            status = "time_limit"
            break
        _, _, node = heapq.heappop(heap)
        if node.bound >= best_obj:
            continue
        viol = violations(node.sol, node.fixed)
        rounded = {**node.fixed, **{t: j for t, (_, j) in viol.items()}}
        if not viol or max(v for v, _ in viol.values()) <= FEASIBILITY_TOL:
            try_incumbent(rounded)  # the relaxation is feasible: this subtree is solved
            continue
        try_incumbent(rounded)
        t_branch = max(viol, key=lambda t: viol[t][0])
        for j in range(len(problem.hulls(t_branch))):
            fixed = {**node.fixed, t_branch: j}
            child = relax(fixed)
            nodes += 1
            if child.ok and child.bound < best_obj:
                heapq.heappush(heap, (child.bound, next(counter), _Node(child.bound, fixed, child)))
    else:
        lower = best_obj  # every node closed
    if best is None:
        if status == "time_limit":
            return _finish(problem, "time_limit", None, lower, nodes, start, "no feasible hull sequence found in time")
        return _finish(problem, "infeasible", None, lower, nodes, start, "no hull sequence admits a dynamically feasible trajectory")
    sol, seq = best
    return _finish(problem, status, (sol, seq), min(lower, best_obj), nodes, start)


def _finish(problem, status, best, lower, nodes, start, message="") -> ProjectionResult:
    seconds = time.perf_counter() - start
    if best is None:
        return ProjectionResult(status, float("nan"), lower, float("inf"), seconds, nodes, None, None,
                                formulation="engine", message=message)
    sol, seq = best
    return ProjectionResult(status, sol.objective, lower, relative_gap(sol.objective, lower), seconds, nodes,
                            sol.x, sol.u, seq, formulation="engine", message=message)

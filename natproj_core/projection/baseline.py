"""The paper-faithful formulation: CVXPY, one big constant S on every row, SCIP as the solver.

This is the baseline every benchmark runs beside the engine, so it stays as the paper wrote it:
no tightening, no warm start, SCIP's default settings but one thread, a time limit and a gap.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from natproj_core.projection import defaults
from natproj_core.projection.problem import GAP_FLOOR, ProjectionProblem, ProjectionResult, chosen_hulls, relative_gap
from natproj_core.projection.status import Status

BIG_M = 1000.0  # the paper's single constant S
STATUS = {"optimal": Status.OPTIMAL, "gaplimit": Status.OPTIMAL, "timelimit": Status.TIME_LIMIT}


def solve_paper(problem: ProjectionProblem, time_limit: float = defaults.TIME_LIMIT, gap: float = defaults.GAP,
                big_m: float = BIG_M) -> ProjectionResult:
    import cvxpy as cp

    start = time.perf_counter()
    reason = problem.structural_infeasibility()
    if reason:
        return _result(Status.INFEASIBLE, None, None, np.inf, 0, start, problem, reason)
    N, dyn, ref = problem.n_steps, problem.dynamics, problem.reference
    x = cp.Variable((N + 1, 4))
    u = cp.Variable((N, 2))
    cons = [x[0] == ref[0], x[1:] == x[:-1] @ dyn.A.T + u @ dyn.B.T]
    if problem.u_max is not None:
        cons.append(cp.abs(u) <= problem.u_max)
    rules = problem.rules.rows(N)
    if len(rules):
        xs = x[rules.step]
        cons.append(cp.sum(cp.multiply(rules.coefficients, xs), axis=1) <= rules.rhs)
    for t in problem.enforced:
        hulls = problem.hulls(t)
        s = cp.Variable(len(hulls), boolean=True)
        y = cp.hstack([x[t, 0], x[t, 2]])
        for j, hull in enumerate(hulls):
            cons.append(hull.G @ y <= hull.h + (1 - s[j]) * big_m)
        cons.append(cp.sum(s) == 1)
    objective = cp.sum_squares(x - ref) + problem.gamma * cp.sum_squares(u)
    prob = cp.Problem(cp.Minimize(objective), cons)
    params = {"limits/time": float(time_limit), "limits/gap": float(gap), "limits/absgap": float(gap) * GAP_FLOOR,
              "parallel/maxnthreads": 1}
    try:
        with warnings.catch_warnings():  # "may be inaccurate" at a time limit: the status says so
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.SCIP, scip_params=params)
    except cp.error.SolverError as exc:
        return _result(Status.ERROR, None, None, -np.inf, 0, start, problem, str(exc))
    stats = prob.solver_stats.extra_stats or {}
    model = stats.get("model") if isinstance(stats, dict) else None
    scip_status = stats.get("scip_status", prob.status) if isinstance(stats, dict) else prob.status
    bound = float(model.getDualbound()) if model is not None else -np.inf
    nodes = int(model.getNNodes()) if model is not None else 0
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return _result(Status.INFEASIBLE, None, None, np.inf, nodes, start, problem, "SCIP proved the MIQP infeasible")
    if x.value is None:
        status = Status.TIME_LIMIT if scip_status in ("timelimit", "gaplimit") else Status.ERROR
        return _result(status, None, None, bound, nodes, start, problem, f"SCIP status {scip_status}, no solution")
    status = STATUS.get(scip_status, Status.ERROR)
    if not status.has_trajectory:  # a solution SCIP does not vouch for is no result
        return _result(status, None, None, bound, nodes, start, problem, f"SCIP status {scip_status}")
    return _result(status, x.value, u.value, bound, nodes, start, problem, f"SCIP status {scip_status}")


def _result(status, x, u, bound, nodes, start, problem, message) -> ProjectionResult:
    seconds = time.perf_counter() - start
    if x is None:
        return ProjectionResult(status, float("nan"), bound, float("inf"), seconds, nodes, None, None,
                                formulation="paper", message=message)
    obj = problem.objective(x, u)
    return ProjectionResult(status, obj, min(bound, obj), relative_gap(obj, bound), seconds, nodes, x, u,
                            chosen_hulls(problem, x), formulation="paper", message=message)

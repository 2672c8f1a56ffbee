"""Benchmarks of the projection engine: the paper's runtime grid side by side with the baseline,
the fixed-sequence QP floor, and the growth of engine time with horizon and clusters."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from natproj_core.projection.problem import ProjectionProblem, ProjectionResult
from natproj_core.projection.solve import project
from natproj_core.projection.status import Status


@dataclass(frozen=True)
class BenchRow:
    experiment: str
    method: str
    frame_skip: int
    reference: str
    formulation: str
    status: Status
    seconds: float
    objective: float
    lower_bound: float
    gap: float
    nodes: int
    rules: str = "none"  # the cell's rule set (pipelines.params.project.RuleSet)
    model_seconds: float | None = None  # scip: building its model and plugins
    scip_own_seconds: float | None = None  # scip: its solve less the plugins' time

    @classmethod
    def of(cls, keys: dict, formulation: str, r: ProjectionResult) -> "BenchRow":
        return cls(keys["experiment"], keys["method"], keys["frame_skip"], keys["reference"], formulation, r.status,
                   r.solve_seconds, r.objective, r.lower_bound, r.gap, r.nodes, keys["rules"],
                   r.stats.get("model_seconds"), r.stats.get("scip_own_seconds"))

    @property
    def cell(self) -> tuple[str, str, int, str, str]:
        return self.experiment, self.method, self.frame_skip, self.reference, self.rules


def run_side_by_side(problem: ProjectionProblem, baseline_limit: float, engine_limit: float,
                     gap: float, baseline: bool = True, repeats: int = 1) -> dict[str, ProjectionResult]:
    """The engine, SCIP hosting it, then the paper formulation, on the same instance, one after
    the other (SCIP's two in their solver process, each time measured inside the solve).

    The engine and `scip` are solved `repeats` times, alternating, and the fastest run of each is
    kept: their searches are deterministic, so the runs differ only by what else the machine was
    doing, and the minimum is the least disturbed (timeit's rule). The paper formulation runs once.
    """
    best: dict[str, ProjectionResult] = {}
    for _ in range(max(repeats, 1)):
        for name in ("engine", "scip"):
            r = project(problem, name, time_limit=engine_limit, gap=gap)
            if name not in best or r.solve_seconds < best[name].solve_seconds:
                best[name] = r
    if baseline:
        best["paper"] = project(problem, "paper", time_limit=baseline_limit, gap=gap)
    return best


# What the SCIP-hosted engine must meet beside the stand-alone one, cell by cell (issue 13).
SCIP_TIME_RATIO, SCIP_TIME_SLACK = 1.5, 0.1  # s: time <= max(ratio x engine, engine + slack)
SCIP_NODE_RATIO = 1.5
SCIP_OBJECTIVE_TOL = 1e-4  # relative


def scip_checks(engine: "BenchRow", scip: "BenchRow", gap: float) -> dict[str, bool]:
    """The per-cell targets for `scip` beside `engine` on the same instance."""
    return {
        "optimal": scip.status is Status.OPTIMAL and scip.gap <= gap,
        "time": scip.seconds <= max(SCIP_TIME_RATIO * engine.seconds, engine.seconds + SCIP_TIME_SLACK),
        "nodes": scip.nodes <= SCIP_NODE_RATIO * max(engine.nodes, 1),
        "objective": abs(scip.objective - engine.objective) <= SCIP_OBJECTIVE_TOL * abs(engine.objective),
    }


def sequence_qp_floor(problem: ProjectionProblem, hulls: dict[int, int], repeats: int = 5) -> float:
    """Best time of one fixed-hull-sequence QP of the instance: what no engine can beat."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        problem.qp.solve_sequence(hulls)
        best = min(best, time.perf_counter() - start)
    return best


def exponent(sizes, seconds) -> float:
    """The slope of log(seconds) against log(size): 1 is linear growth."""
    return float(np.polyfit(np.log(sizes), np.log(np.maximum(seconds, 1e-6)), 1)[0])

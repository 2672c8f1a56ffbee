"""Benchmarks of the projection engine: the paper's runtime grid side by side with the baseline,
the fixed-sequence QP floor, and scaling with horizon and number of clusters."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from natproj_core.dynamics import DoubleIntegrator
from natproj_core.hulls import from_vertices
from natproj_core.natset import NatSet
from natproj_core.projection import ProjectionProblem
from natproj_core.solve import project


@dataclass(frozen=True)
class BenchRow:
    method: str
    frame_skip: int
    reference: str
    formulation: str
    status: str
    seconds: float
    objective: float
    lower_bound: float
    gap: float
    nodes: int


def run_side_by_side(problem: ProjectionProblem, keys: dict, baseline_limit: float, engine_limit: float,
                     gap: float, baseline: bool = True) -> list[BenchRow]:
    """The engine, then the paper formulation, on the same instance, one after the other."""
    rows = []
    for formulation, limit in (("engine", engine_limit), ("paper", baseline_limit)) if baseline else (("engine", engine_limit),):
        r = project(problem, formulation, time_limit=limit, gap=gap)
        rows.append(BenchRow(keys["method"], keys["frame_skip"], keys["reference"], formulation, r.status,
                             r.solve_seconds, r.objective, r.lower_bound, r.gap, r.nodes))
    return rows


def sequence_qp_floor(problem: ProjectionProblem, hulls: dict[int, int], repeats: int = 5) -> float:
    """Best time of one fixed-hull-sequence QP of the instance: what no engine can beat."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        problem.qp.solve_sequence(hulls)
        best = min(best, time.perf_counter() - start)
    return best


def fan_instance(n_steps: int, n_lanes: int, seed: int = 0, dt: float = 0.08, frame_skip: int = 1) -> ProjectionProblem:
    """Lanes fanning out from one start, a box per lane and step; the reference drifts across them."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(-0.6, 0.6, n_lanes) if n_lanes > 1 else np.zeros(1)
    speed = 8.0
    t = np.arange(n_steps + 1) * dt
    steps = []
    for k in range(n_steps + 1):
        hulls = []
        for a in angles:
            # Lanes go straight for 2 s, then bend away at their own angle.
            s = speed * t[k]
            bend = max(t[k] - 2.0, 0.0) * speed
            cx, cy = s - bend * (1 - np.cos(a)), bend * np.sin(a)
            w, h = 2.0 + 0.1 * s ** 0.5, 1.5 + 0.05 * s ** 0.5
            hulls.append(from_vertices(np.array([[cx - w, cy - h], [cx + w, cy - h], [cx + w, cy + h], [cx - w, cy + h]])))
        steps.append(tuple(hulls))
    wobble = np.cumsum(rng.normal(0, 0.3, n_steps + 1))
    ref = np.column_stack([speed * t, np.full_like(t, speed), 0.15 * speed * np.maximum(t - 2.0, 0) + wobble, np.zeros_like(t)])
    ref[0] = [0.0, speed, 0.0, 0.0]
    return ProjectionProblem(ref, NatSet(tuple(steps)), frame_skip=frame_skip, dynamics=DoubleIntegrator(dt))


def scaling(horizons=(50, 100, 200, 400), lanes=(1, 3, 5, 7, 9, 11, 13), base_lanes: int = 5, base_steps: int = 150,
            time_limit: float = 60.0, gap: float = 1e-4) -> dict:
    """Engine seconds against horizon (at base_lanes) and against clusters (at base_steps)."""
    out = {"horizon": [], "clusters": []}
    for n in horizons:
        r = project(fan_instance(n, base_lanes), "engine", time_limit=time_limit, gap=gap)
        out["horizon"].append({"steps": n, "clusters": base_lanes, "seconds": r.solve_seconds, "status": r.status,
                               "gap": r.gap, "nodes": r.nodes})
    for k in lanes:
        r = project(fan_instance(base_steps, k), "engine", time_limit=time_limit, gap=gap)
        out["clusters"].append({"steps": base_steps, "clusters": k, "seconds": r.solve_seconds, "status": r.status,
                                "gap": r.gap, "nodes": r.nodes})
    h = out["horizon"]
    if len(h) >= 2:
        x, y = np.log([r["steps"] for r in h]), np.log([max(r["seconds"], 1e-6) for r in h])
        out["horizon_exponent"] = float(np.polyfit(x, y, 1)[0])
    return out

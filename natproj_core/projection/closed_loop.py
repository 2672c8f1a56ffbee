"""The closed loop: a vehicle whose planner proposes a reference every cycle, the `Projector`
projecting it within the cycle, and the vehicle executing the projected controls until the next
cycle, on the set's double integrator plus a seeded acceleration disturbance.

Time runs on the set's steps (dt). Cycle k starts at step floor(k / (rate dt)), so at 10 Hz and
dt = 0.08 s the vehicle executes one or two steps of each plan (1.25 on average). The plan of a
cycle starts at the vehicle's state at that step; the projection's wall time is measured against
the deadline (one cycle), and the simulated vehicle waits for it, as if the answer were instant.
A cycle without a trajectory (no incumbent by the deadline) keeps executing the previous plan.
Given the other road users at each step (`others`, e.g. a recording's replayed), every call
gets those of its step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # params.yaml's reader imports LoopConfig: keep it light
    from natproj_core.projection.interaction import RoadUser
    from natproj_core.projection.online import Projector
    from natproj_core.projection.problem import ProjectionResult
    from natproj_core.projection.references import Planner


@dataclass(frozen=True)
class LoopConfig:
    rate: float = 10.0  # Hz: planning cycles per second; each call's deadline is one cycle
    horizon: int = 30  # steps planned ahead at every cycle
    steps: int = 150  # steps driven
    disturbance: float = 0.2  # m/s^2: standard deviation of the acceleration disturbance, per axis and step
    seed: int = 0
    call_deadline: float | None = None  # s a call may take; None: one cycle (a test of what the plans do gives more, so load cannot change them)

    @property
    def deadline(self) -> float:
        return self.call_deadline if self.call_deadline is not None else 1.0 / self.rate


@dataclass(frozen=True)
class Cycle:
    """One planning call: where it started, what it was asked and what it answered."""

    step: int
    reference: np.ndarray
    result: ProjectionResult
    executed: int  # steps of its plan the vehicle drove


@dataclass
class LoopRun:
    config: LoopConfig
    cycles: list[Cycle] = field(default_factory=list)
    driven: list[np.ndarray] = field(default_factory=list)  # the vehicle's states, step 0 .. steps

    @property
    def path(self) -> np.ndarray:
        return np.array(self.driven)


def cycle_starts(config: LoopConfig, dt: float) -> list[int]:
    """The step at which each cycle starts, up to the last step driven."""
    per_cycle = 1.0 / (config.rate * dt)
    starts, k = [], 0
    while (s := math.floor(k * per_cycle + 1e-9)) < config.steps:
        if not starts or s > starts[-1]:
            starts.append(s)
        k += 1
    return starts


def drive(projector: Projector, planner: Planner, x0: np.ndarray, config: LoopConfig,
          others: Callable[[int], list[RoadUser]] | None = None) -> LoopRun:
    """The loop from x0 over config.steps; `others(step)`: the road users at a step, for a
    projector with the contexts' sets."""
    dyn = projector.dynamics
    rng = np.random.default_rng(config.seed)
    run = LoopRun(config, driven=[np.asarray(x0, dtype=float)])
    starts = cycle_starts(config, dyn.dt) + [config.steps]
    projector.reset()
    planner.reset()
    plan: np.ndarray = np.zeros((0, 2))  # the controls still to execute
    for step, until in zip(starts[:-1], starts[1:]):
        state = run.driven[-1]
        n = min(config.horizon, projector.natset.horizon - 1 - step)
        reference = planner(state, step, n)
        result = projector.project(reference, state, step, deadline=config.deadline,
                                   others=None if others is None else others(step))
        if result.controls is not None:
            plan = result.controls
        executed = until - step
        for i in range(executed):
            u = plan[i] if i < len(plan) else np.zeros(2)  # past the plan's end: coast
            w = rng.normal(0.0, config.disturbance, 2)
            run.driven.append(dyn.A @ run.driven[-1] + dyn.B @ (u + w))
        plan = plan[executed:]
        run.cycles.append(Cycle(step, reference, result, executed))
    return run


def percentiles(values, qs=(50, 95, 99)) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    # Interpolating between an infinite gap (a call without a trajectory) and another gives nan:
    # then each percentile is one of the values.
    method = "linear" if np.isfinite(v).all() else "inverted_cdf"
    return {**{f"p{q}": float(np.percentile(v, q, method=method)) for q in qs}, "max": float(v.max())}


def summary(run: LoopRun) -> dict:
    """The loop's figures: latency against the deadline, certified gaps, statuses."""
    latency = [c.result.solve_seconds * 1e3 for c in run.cycles]
    gaps = [c.result.gap for c in run.cycles]
    statuses: dict[str, int] = {}
    for c in run.cycles:
        statuses[c.result.status.value] = statuses.get(c.result.status.value, 0) + 1
    deadline_ms = run.config.deadline * 1e3
    return {
        "calls": len(run.cycles),
        "deadline_ms": deadline_ms,
        "latency_ms": percentiles(latency),
        "gap": percentiles(gaps, (50, 95)),
        "calls_gap_within_1e-2": sum(g <= 1e-2 for g in gaps),
        "calls_gap_within_1e-4": sum(g <= 1e-4 for g in gaps),
        "calls_over_deadline_10ms": sum(t > deadline_ms + 10 for t in latency),
        "status_counts": statuses,
        "warm_calls": sum(bool(c.result.stats.get("warm")) for c in run.cycles),
        "calls_set_left": sum(bool(c.result.stats.get("set_left")) for c in run.cycles),
        "nodes": percentiles([c.result.nodes for c in run.cycles], (50, 95)),
    }

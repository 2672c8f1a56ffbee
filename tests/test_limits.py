"""At the limits: deadlines and time limits that stop a search in its middle. The bound must
still hold, and what comes back must be at least the warm incumbent.

The engine's clock is replaced by one that advances a fixed tick at every reading, so that "a
deadline that lets a few nodes run" is the same few nodes on any machine. SCIP keeps its own
clock, so its time limits are real ones, set as fractions of the time of a full solve. The
optimum these tests compare with is an exact solve (gap 1e-9); `test_projection.py` checks the
exact solves against brute force on instances small enough to enumerate."""

from __future__ import annotations

import time
import types

import numpy as np
import pytest

from natproj_core.projection import engine, online
from natproj_core.projection.online import Projector
from natproj_core.projection.solve import project
from natproj_core.projection.status import Status
from tests.oracle import brute_force
from tests.test_projection import random_problem

TICK = 1e-3  # s the fake clock advances at each reading


class TickingClock:
    """`time.perf_counter` that advances by `tick` at every call: elapsed time counts readings."""

    def __init__(self, tick: float = TICK):
        self.now, self.tick = 0.0, tick

    def perf_counter(self) -> float:
        self.now += self.tick
        return self.now


@pytest.fixture
def ticking(monkeypatch):
    clock = types.SimpleNamespace(perf_counter=TickingClock().perf_counter)
    monkeypatch.setattr(engine, "time", clock)
    monkeypatch.setattr(online, "time", clock)


def _disturbed_call(seed: int):
    """A projector warm from its first answer, and a second call from a state the first plan did
    not foresee (the vehicle was pushed): its shifted plan is feasible but no longer optimal."""
    p = random_problem(seed, n_steps=40, max_hulls=13, min_hulls=8)
    proj = Projector(p.natset, p.dynamics, gamma=p.gamma, gap=1e-9)
    first = proj.project(p.reference[:31], t0=0)
    assert first.status is Status.OPTIMAL
    x0 = first.states[2] + np.array([0.0, 0.5, 0.0, 1.5])
    reference = np.vstack([x0, p.reference[3:33]])
    problem = proj.problem(reference, 2)
    warm_cost = problem.qp.solve_sequence(proj.shifted(problem, 2)).objective
    exact = Projector(p.natset, p.dynamics, gamma=p.gamma, gap=1e-9).project(reference, t0=2)
    assert exact.status is Status.OPTIMAL
    return proj, reference, warm_cost, exact


@pytest.mark.parametrize("seed", [4, 10, 11])
def test_a_deadline_that_lets_a_few_nodes_run_returns_the_warm_incumbent_and_a_valid_bound(seed, monkeypatch):
    proj, reference, warm_cost, exact = _disturbed_call(seed)
    assert warm_cost > exact.objective + 1e-6, "the shifted plan is not the optimum here"
    clock = types.SimpleNamespace(perf_counter=TickingClock().perf_counter)
    monkeypatch.setattr(engine, "time", clock)
    monkeypatch.setattr(online, "time", clock)
    r = proj.project(reference, t0=2, deadline=10 * TICK)
    assert r.status is Status.TIME_LIMIT
    assert 2 <= r.nodes < exact.nodes, "a few nodes ran, not the whole search"
    assert r.stats["warm"] and r.stats["warm_objective"] == pytest.approx(warm_cost, rel=1e-9)
    assert r.states is not None and r.objective <= warm_cost + 1e-9, "at least the warm incumbent"
    assert r.objective > exact.objective + 1e-6, "stopped before the optimum was found"
    assert np.isfinite(r.lower_bound) and r.lower_bound <= exact.objective + 1e-9, "the bound holds"
    assert r.gap == pytest.approx((r.objective - r.lower_bound) / max(r.objective, 1.0))


@pytest.mark.parametrize("ticks", [3, 6, 12, 25, 50, 100])
@pytest.mark.parametrize("seed", [7, 10])
def test_the_engine_bound_holds_when_its_time_limit_stops_the_search(seed, ticks, ticking):
    p = random_problem(seed, n_steps=40, max_hulls=13, min_hulls=8)
    optimum = project(p, "engine", gap=1e-9, isolate=False, time_limit=1e9)
    assert optimum.status is Status.OPTIMAL
    r = project(p, "engine", gap=1e-9, isolate=False, time_limit=ticks * TICK)
    assert r.status is Status.TIME_LIMIT and 0 < r.nodes < optimum.nodes, "stopped in the middle of the search"
    assert np.isfinite(r.lower_bound) and r.lower_bound <= optimum.objective + 1e-9
    if r.states is not None:
        assert r.objective >= optimum.objective - 1e-9 and r.lower_bound <= r.objective + 1e-9


@pytest.mark.parametrize("seed", [7, 10])
def test_the_scip_certificate_holds_under_time_limits_that_stop_mid_search(seed):
    p = random_problem(seed, n_steps=40, max_hulls=13, min_hulls=8)
    start = time.perf_counter()
    optimum = project(p, "scip", gap=1e-9, isolate=False)
    full = time.perf_counter() - start
    exact = project(p, "engine", gap=1e-9, isolate=False)
    assert optimum.status is exact.status is Status.OPTIMAL
    assert optimum.objective == pytest.approx(exact.objective, rel=1e-7)
    stopped = []
    for fraction in (0.1, 0.2, 0.35, 0.5, 0.7):
        r = project(p, "scip", gap=1e-9, isolate=False, time_limit=fraction * full)
        assert r.lower_bound <= exact.objective + 1e-7 * max(1.0, exact.objective), (fraction, r.summary())
        if r.states is not None:
            assert r.objective >= exact.objective - 1e-7 * max(1.0, exact.objective)
        if r.status is Status.TIME_LIMIT and np.isfinite(r.lower_bound):
            stopped.append(r)
    assert stopped, "no time limit stopped SCIP in the middle of its search"


def test_bounds_under_time_limits_hold_against_brute_force(monkeypatch):
    """On an instance small enough to enumerate (4 enforced steps of 6 hulls, 1296 sequences)
    that still takes about ten nodes: every bound, wherever a limit stops either search, is at or
    below the brute-force optimum. The engine stops after 1, 2, ... ticks of its ticking clock;
    SCIP at real time limits down to a tenth of its full solve."""
    p = random_problem(8, n_steps=12, max_hulls=6, min_hulls=6, frame_skip=3)
    best, _ = brute_force(p)
    tol = 1e-7 * max(1.0, best)
    start = time.perf_counter()
    full = project(p, "scip", gap=1e-9, isolate=False)
    seconds = time.perf_counter() - start
    assert full.objective == pytest.approx(best, rel=1e-6)
    for fraction in (0.1, 0.3, 0.6):
        r = project(p, "scip", gap=1e-9, isolate=False, time_limit=fraction * seconds)
        assert r.lower_bound <= best + tol, (fraction, r.summary())
    clock = types.SimpleNamespace(perf_counter=TickingClock().perf_counter)
    monkeypatch.setattr(engine, "time", clock)
    stopped = 0
    for ticks in range(1, 12):
        r = project(p, "engine", gap=1e-9, isolate=False, time_limit=ticks * TICK)
        assert r.lower_bound <= best + tol, (ticks, r.summary())
        stopped += r.status is Status.TIME_LIMIT and r.nodes > 0
    assert stopped >= 3, "the engine's search was stopped in its middle"

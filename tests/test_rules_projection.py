"""Rules in the projection: the enumerated optimum with a speed limit and with a stop line, the
limit never exceeded and the stop made as the monitor sees it, SCIP's check with the rule in its
model, and a rule that cannot be kept named with its step."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp

from natproj_core.projection import stops
from natproj_core.projection.closed_loop import LoopConfig, drive, summary
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.online import Projector
from natproj_core.projection.problem import ProjectionProblem
from shapely.geometry import Polygon

from natproj_core.projection.references import PolylinePlanner
from natproj_core.projection.rules import ProjectionRules, SetRules, SpeedRule, StopLine, StopWindow
from natproj_core.projection.solve import project
from natproj_core.projection.stops import StandingPlaces, possible_alternatives
from natproj_core.rules.monitor import MonitorConfig, Trajectory, check_stop
from natproj_core.rules.road_rules import StopRule
from natproj_core.sets.natset import NatSet
from tests.oracle import brute_force
from tests.test_projection import TREES, _box

LIMIT = 5.5  # m/s; the references drive at 7


def speed_problem(seed: int, n_steps: int = 8, frame_skip: int = 1, limit: float | None = LIMIT,
                  start_speed: float = 5.0) -> ProjectionProblem:
    """A reference faster than the limit through a lane box (always reachable at 5 m/s) and a
    few boxes beside it, so that the limit binds and the optimum depends on it."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps + 1)
    ref = np.column_stack([0.7 * t, np.full(len(t), 7.0), rng.normal(0, 0.5, len(t)), np.zeros(len(t))])
    ref[0] = [0.0, start_speed, 0.0, 0.0]
    steps = []
    for k in range(n_steps + 1):
        others = [_box(0.5 * k + rng.normal(0, 0.4), rng.uniform(-1.5, 1.5), rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8))
                  for _ in range(rng.integers(0, 3))]
        steps.append(tuple([_box(0.5 * k, 0.0, 0.5, 0.5)] + others))
    rules = ProjectionRules(SpeedRule((limit,))) if limit is not None else ProjectionRules()
    return ProjectionProblem(ref, NatSet(tuple(steps)), frame_skip=frame_skip, gamma=0.1, dynamics=DoubleIntegrator(dt=0.1),
                             rules=rules)


def _speeds(states: np.ndarray) -> np.ndarray:
    return np.hypot(states[:, 1], states[:, 3])


@pytest.mark.parametrize("formulation", TREES)
@pytest.mark.parametrize("seed", range(10))
def test_speed_limit_matches_brute_force_and_is_never_exceeded(seed, formulation):
    p = speed_problem(seed, frame_skip=1 + seed % 2)
    free = project(replace(p, rules=ProjectionRules()), formulation, gap=1e-9, isolate=False)
    assert _speeds(free.states).max() > LIMIT + 0.1, "the limit binds: without it the projection is faster"
    best, _ = brute_force(p)
    r = project(p, formulation, gap=1e-9, isolate=False)
    assert r.status == "optimal"
    assert abs(r.objective - best) <= 1e-5
    assert r.lower_bound <= best + 1e-9
    assert _speeds(r.states).max() <= LIMIT
    assert p.dynamics.residual(r.states, r.controls) <= 1e-8
    if formulation == "scip":
        assert r.stats["solution_checked"], "SCIP's check on the model holding the rule"


def test_a_rule_row_activated_late_gives_the_qp_with_every_row():
    """The rule rows join the QP only once a solution breaks them; the answer is the QP's with
    every row from the start (solved here independently, dense)."""
    p = speed_problem(4)
    seq = {t: 0 for t in p.enforced}
    lazy = p.qp.solve_sequence(seq)
    # The same QP in states and controls, every speed row explicit.
    import cvxpy as cp

    N, dyn = p.n_steps, p.dynamics
    x, u = cp.Variable((N + 1, 4)), cp.Variable((N, 2))
    rows = p.rules.rows(N)
    cons = [x[0] == p.reference[0], x[1:] == x[:-1] @ dyn.A.T + u @ dyn.B.T,
            cp.sum(cp.multiply(rows.vel, x[rows.step][:, [1, 3]]), axis=1) <= rows.rhs]
    cons += [p.hulls(t)[0].G @ cp.hstack([x[t, 0], x[t, 2]]) <= p.hulls(t)[0].h for t in p.enforced]
    dense = cp.Problem(cp.Minimize(cp.sum_squares(x - p.reference) + p.gamma * cp.sum_squares(u)), cons)
    dense.solve(solver=cp.CLARABEL)
    assert lazy.ok and lazy.objective == pytest.approx(dense.value, rel=1e-6)
    assert 0 < len(p.qp._rules.active) < len(p.qp._rules), "some rows joined, not all"


@pytest.mark.parametrize("formulation", TREES)
def test_a_start_faster_than_the_limit_is_infeasible_and_says_which_rule_at_which_step(formulation):
    r = project(speed_problem(0, start_speed=6.0), formulation, isolate=False)
    assert r.status == "infeasible" and r.states is None
    assert "speed limit" in r.message and "step 0" in r.message


@pytest.mark.parametrize("formulation", TREES)
def test_a_limit_the_set_cannot_be_reached_within_names_the_step(formulation):
    p = speed_problem(0)
    # From step 5 on every hull lies 4 m further on: 9 m/s for the 0.4 s from step 1, more than the limit allows.
    steps = list(p.natset.steps)
    for k in range(5, len(steps)):
        steps[k] = tuple(_box(0.5 * k + 4.0, 0.0, 0.3, 0.3) for _ in range(1))
    p = replace(p, natset=NatSet(tuple(steps)))
    assert project(replace(p, rules=ProjectionRules()), formulation, isolate=False).status == "optimal"
    r = project(p, formulation, isolate=False)
    assert r.status == "infeasible" and r.states is None
    assert "speed limit 5.50 m/s cannot be kept" in r.message and "at step 5" in r.message


def test_set_rules_give_each_state_its_limit():
    rules = SetRules((np.inf, 10.0, 8.0, 6.0, np.inf), lowest=5.0)
    got = rules.for_problem(enforced=(1, 2, 4), n_steps=5, t0=0).speed.limits
    assert got == (5.0, 10.0, 8.0, 5.0, np.inf, 5.0)  # not enforced, or past the set: the least anywhere
    shifted = rules.for_problem(enforced=(1, 2), n_steps=2, t0=1).speed.limits
    assert shifted == (5.0, 8.0, 6.0)  # state t is the set's step t0 + t
    assert not SetRules((np.inf,), np.inf).for_problem((1,), 1)


def test_the_online_projector_keeps_the_limit():
    p = speed_problem(2, n_steps=12, limit=None)
    rules = SetRules(tuple([LIMIT] * p.natset.horizon), LIMIT)
    free = Projector(p.natset, p.dynamics, gamma=p.gamma).project(p.reference, deadline=5.0)
    ruled = Projector(p.natset, p.dynamics, gamma=p.gamma, rules=rules)
    first = ruled.project(p.reference, deadline=5.0)
    assert _speeds(free.states).max() > LIMIT + 0.1
    assert first.status == "optimal" and _speeds(first.states).max() <= LIMIT
    later = ruled.project(p.reference[2:], x0=first.states[2], t0=2, deadline=5.0)  # warm, two steps on
    assert later.status == "optimal" and _speeds(later.states).max() <= LIMIT


def test_the_paper_formulation_keeps_the_rows_too():
    p = speed_problem(1, n_steps=5)
    best, _ = brute_force(p)
    r = project(p, "paper", time_limit=60, gap=1e-6, isolate=False)
    assert r.status == "optimal" and abs(r.objective - best) <= 1e-4 * best
    assert _speeds(r.states).max() <= LIMIT + 1e-6


def test_no_rules_adds_no_rows():
    p = speed_problem(0, limit=None)
    assert len(p.rules.rows(p.n_steps)) == 0 and not p.rules
    assert isinstance(p.qp.P, sp.csc_matrix)


LINE = 2.0  # m: the stop line x = LINE, crossed towards +x
DWELL = 3  # states of standstill before the line


def stop_problem(seed: int, n_steps: int = 15, frame_skip: int = 5, start_speed: float = 5.0,
                 u_max: float | None = None) -> ProjectionProblem:
    """A reference that drives through the stop line at 6 m/s, a lane box that moves on, and a box
    before the line where the humans who stopped stand: the rule binds."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps + 1)
    ref = np.column_stack([0.6 * t, np.full(len(t), 6.0), rng.normal(0, 0.3, len(t)), np.zeros(len(t))])
    ref[0] = [0.0, start_speed, 0.0, 0.0]
    steps = []
    for k in range(n_steps + 1):
        hulls = [_box(0.5 * k, 0.0, 0.5, 0.5)] + ([_box(LINE - 0.6, 0.0, 0.6, 0.5)] if k >= 3 else [])
        hulls += [_box(0.5 * k + rng.normal(0, 0.6), rng.uniform(-1.5, 1.5), rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8))
                  for _ in range(rng.integers(0, 2))]
        steps.append(tuple(hulls))
    stop = StopLine((LINE, -2.0), (LINE, 2.0), (1.0, 0.0), DWELL, standstill=0.1, distance=3.0, name="stop (sign 206)")
    return ProjectionProblem(ref, NatSet(tuple(steps)), frame_skip=frame_skip, gamma=0.1, dynamics=DoubleIntegrator(dt=0.1),
                             u_max=u_max, rules=ProjectionRules(stop=stop))


def stop_oracle(p: ProjectionProblem) -> tuple[float, int]:
    """Every alternative (standstill start tau, or never crossing) with every hull sequence."""
    best = (np.inf, -1)
    for tau in range(p.rules.stop.never(p.n_steps) + 1):
        q = replace(p, rules=p.rules.within(StopWindow(tau, tau)))
        if not q.structural_infeasibility():
            best = min(best, (brute_force(q)[0], tau))
    return best


def _monitor_stop(p: ProjectionProblem, states: np.ndarray):
    stop = p.rules.stop
    rule = StopRule(0, np.array([stop.a, stop.b]), 206, False, np.array(stop.direction))
    config = MonitorConfig(standstill=stop.standstill, dwell=stop.dwell_steps * p.dynamics.dt, stop_distance=stop.distance)
    return check_stop(Trajectory(states[:, [0, 2]], states[:, [1, 3]], p.dynamics.dt), rule, config)


@pytest.mark.parametrize("formulation", TREES)
@pytest.mark.parametrize("seed", range(4))
def test_stop_rule_matches_brute_force_and_the_monitor_sees_the_stop(seed, formulation):
    p = stop_problem(seed)
    free = project(replace(p, rules=ProjectionRules()), formulation, gap=1e-9, isolate=False)
    assert not _monitor_stop(p, free.states).passed, "the rule binds: without it the projection rolls through"
    best, tau = stop_oracle(p)
    r = project(p, formulation, gap=1e-9, isolate=False)
    assert r.status == "optimal" and abs(r.objective - best) <= 1e-5 and r.lower_bound <= best + 1e-9
    assert r.stats["stop_windows"] >= 3, "the search split the alternatives"
    check = _monitor_stop(p, r.states)
    assert check.applies and check.passed, check
    assert p.dynamics.residual(r.states, r.controls) <= 1e-8
    if formulation == "scip":
        assert r.stats["solution_checked"], "SCIP's check on the model holding the alternative's rows"
        assert r.stats["confirmed"] and r.stats["windows_by"] == "engine", r.stats


def test_a_reference_that_stays_behind_the_line_needs_one_window():
    p = stop_problem(0)
    ref = p.reference.copy()
    ref[1:, 0], ref[1:, 1] = np.minimum(ref[1:, 0], 1.0), np.where(ref[1:, 0] < 1.0, 5.0, 0.0)  # drives up and stops
    p = replace(p, reference=ref,
                natset=NatSet(tuple(tuple(h for h in hs if h.vertices[:, 0].max() <= LINE) or hs[:1] for hs in p.natset.steps)))
    r = project(p, "engine", gap=1e-9, isolate=False)
    assert r.status == "optimal" and r.stats["stop_windows"] == 1 and p.rules.stop.crossing(r.states) is None


@pytest.mark.parametrize("formulation", TREES)
def test_a_start_too_fast_and_too_close_to_the_stop_line_is_infeasible_and_names_the_step(formulation):
    p = stop_problem(0, start_speed=12.0, u_max=2.0)  # 12 m/s, 2 m before the line, braking at 2 m/s^2: past it at step 2
    r = project(p, formulation, isolate=False)
    assert r.status == "infeasible" and r.states is None
    assert "stop rule cannot be kept (stop (sign 206))" in r.message and "crosses it by step 2" in r.message, r.message


def test_the_online_projector_keeps_the_stop_rule():
    p = stop_problem(1)
    rules = SetRules(tuple([np.inf] * p.natset.horizon), np.inf, stops=(p.rules.stop,))
    projector = Projector(p.natset, p.dynamics, gamma=p.gamma, rules=rules)
    first = projector.project(p.reference, deadline=5.0)
    assert first.status == "optimal" and first.stats["stop_windows"] >= 3
    assert _monitor_stop(p, first.states).passed
    past = Projector(p.natset, p.dynamics, gamma=p.gamma, rules=rules).project(
        p.reference, x0=[LINE + 0.5, 5.0, 0.0, 0.0], deadline=5.0)
    assert "stop_windows" not in past.stats, "a vehicle past the line is no longer under the rule"


def test_the_paper_formulation_keeps_the_stop_rule_too():
    p = stop_problem(2, n_steps=9, frame_skip=3)
    best, _ = stop_oracle(p)
    r = project(p, "paper", time_limit=60, gap=1e-6, isolate=False)
    assert r.status == "optimal" and abs(r.objective - best) <= 1e-4 * best
    assert p.rules.stop.kept_by(r.states, tol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_a_closed_loop_stands_before_the_stop_line_for_the_dwell(seed):
    """Disturbed, call after call: the plans stand before the line, with room for the
    disturbance, until the vehicle has stood for the dwell; then the line is let go of."""
    p = stop_problem(seed, n_steps=60)
    rules = SetRules(tuple([np.inf] * p.natset.horizon), np.inf, stops=(p.rules.stop,))
    projector = Projector(p.natset, p.dynamics, gamma=p.gamma, rules=rules)
    planner = PolylinePlanner.along(p.reference[0, [0, 2]], np.array([[30.0, 0.0]]), 6.0, p.dynamics.dt)
    # A second a call: what the plans do, not how fast they come (that is the bench's), so that a
    # loaded machine cannot change them.
    config = LoopConfig(rate=10.0, horizon=10, steps=30, disturbance=0.2, seed=seed, call_deadline=1.0)
    run = drive(projector, planner, p.reference[0], config)
    assert projector.stopped == {p.rules.stop}
    stood = _monitor_stop(p, run.path[: max(projector.standing.values()) + p.rules.stop.dwell_steps + 1])
    assert stood.applies is False and stood.passed, "behind the line while it was kept"
    assert np.hypot(run.path[:, 1], run.path[:, 3]).min() < 0.1 * p.rules.stop.standstill + 0.1, "a real standstill"
    crossing = np.vstack([run.path, run.path[-1] + [LINE, 0.0, 0.0, 0.0]])  # driven on past the line from there
    assert _monitor_stop(p, crossing).passed, "the monitor sees the dwell before the line"


def test_where_the_set_and_the_stop_rule_conflict_the_plan_keeps_the_rule_and_leaves_the_set():
    p = stop_problem(0)
    through = NatSet(tuple(hs[:1] for hs in p.natset.steps))  # only the lane box, which drives on at 5 m/s
    rules = SetRules(tuple([np.inf] * through.horizon), np.inf, stops=(p.rules.stop,))
    alone = Projector(through, p.dynamics, gamma=p.gamma)
    r = Projector(through, p.dynamics, gamma=p.gamma, rules=rules).project(p.reference, deadline=5.0)
    assert alone.project(p.reference, deadline=5.0).status == "optimal", "the set alone is feasible"
    assert r.status == "optimal" and r.stats["set_left"] and "leaves the set" in r.message, r.message
    assert p.rules.stop.kept_by(r.states)
    assert _monitor_stop(p, r.states).passed


def test_alternatives_the_hulls_leave_no_room_for_are_dropped_before_any_qp(monkeypatch):
    p = stop_problem(0, frame_skip=1)
    past = _box(LINE + 4.0, 0.0, 0.5, 0.5)  # at steps 6 .. 8 every human was well past the line
    steps = tuple((past,) if 6 <= k <= 8 else hs for k, hs in enumerate(p.natset.steps))
    p = replace(p, natset=NatSet(steps))
    possible = possible_alternatives(p)
    never = p.rules.stop.never(p.n_steps)
    assert len(possible) == never + 1 and not possible[never], "behind the line is no option at steps 6 .. 8"
    assert not possible[6 - DWELL + 1:9].any(), "no standstill over steps 6 .. 8"
    assert possible[:6 - DWELL + 1].all() and possible[9:never].all()
    r = project(p, "engine", gap=1e-9, isolate=False)
    monkeypatch.setattr(stops, "possible_alternatives", lambda q, places=None: np.ones(never + 1, dtype=bool))
    every = project(p, "engine", gap=1e-9, isolate=False)
    assert r.status == every.status == "optimal" and abs(r.objective - every.objective) <= 1e-6
    assert r.stats["stop_windows"] < every.stats["stop_windows"], "fewer windows solved"


def test_a_standstill_needs_one_place_that_every_one_of_its_steps_holds(monkeypatch):
    """At steps 6 .. 8 the humans stood in the stop zone, but each step at another place along the
    line (1.5 m apart, more than a standstill drifts in the dwell), and before and after them in
    the middle: no standstill over one of those steps and another is possible, and dropping
    those alternatives leaves the optimum as it was."""
    p = stop_problem(0, frame_skip=1)
    spots = {6: -1.5, 7: 0.0, 8: 1.5}  # m along the line, y
    steps = tuple((p.natset.steps[k][0], _box(LINE - 0.6, spots[k], 0.3, 0.3)) if k in spots else hs
                  for k, hs in enumerate(p.natset.steps))
    p = replace(p, natset=NatSet(steps))
    possible = possible_alternatives(p)
    zone = Polygon(p.rules.stop.zone())
    assert all(any(Polygon(h.vertices).intersects(zone) for h in p.hulls(k)) for k in spots), "each step meets the zone"
    # Any standstill that holds one of the places and a step beside it (4 .. 6 up to 8 .. 10) is impossible.
    assert not possible[4:9].any() and possible[3] and possible[9]
    r = project(p, "engine", gap=1e-9, isolate=False)
    never = p.rules.stop.never(p.n_steps)
    monkeypatch.setattr(stops, "possible_alternatives", lambda q, places=None: np.ones(never + 1, dtype=bool))
    every = project(p, "engine", gap=1e-9, isolate=False)
    assert r.status == every.status == "optimal" and abs(r.objective - every.objective) <= 1e-6 * every.objective


def test_the_standstill_cuts_hold_on_the_optimum_and_leave_it_as_it_was(monkeypatch):
    """The cut on a standstill's positions (the convex hull of its place) follows from the rule
    and the hulls: the optimum's standing positions lie inside it, and the optimum found with
    the cuts is the one found without them. Small boxes at the line that move along it (people
    stood there, each a little further over) make the cut bite, and at the end everyone is past
    the line, so the projection must stand and cross."""
    p = stop_problem(0, frame_skip=1)
    steps = tuple((hs[0], _box(LINE - 0.6, 0.2 * (k - 7), 0.3, 0.3)) if 4 <= k <= 10 else hs if k < 12 else hs[:1]
                  for k, hs in enumerate(p.natset.steps))
    p = replace(p, natset=NatSet(steps))
    r = project(p, "engine", gap=1e-9, isolate=False)
    assert r.status == "optimal"
    stop, places = p.rules.stop, StandingPlaces(p)
    tau = stop.kept_as(r.states)
    cut = places.cuts(StopWindow(tau, tau), p.n_steps)
    assert tau < stop.never(p.n_steps) and cut is not None, "it stands, and its standstill has a cut"
    assert places.place(tau, tau + DWELL - 1).area < Polygon(stop.zone()).area / 10, "much tighter than the zone"
    assert cut.violations(r.states).max() <= 1e-6
    allowed = places.hulls_of(StopWindow(tau, tau), p.n_steps)
    assert allowed and all(r.hulls[t] in allowed[t] for t in allowed), "the optimum's hulls are among those that can hold it"
    monkeypatch.setattr(StandingPlaces, "cuts", lambda self, window, n: None)
    monkeypatch.setattr(StandingPlaces, "hulls_of", lambda self, window, n: None)
    plain = project(p, "engine", gap=1e-9, isolate=False)
    assert plain.status == "optimal" and abs(r.objective - plain.objective) <= 1e-6 * plain.objective


def test_at_the_line_a_plan_must_stand_and_cannot_slide_along_it():
    """A plan from inside the stop zone keeps no "stay behind" alternative: sliding along the
    line call after call would take the vehicle round its end without a stop."""
    p = stop_problem(0)
    rules = SetRules(tuple([np.inf] * p.natset.horizon), np.inf, stops=(p.rules.stop,))
    projector = Projector(p.natset, p.dynamics, gamma=p.gamma, rules=rules)
    far, near = np.array([LINE - 5.0, 5.0, 0.0, 0.0]), np.array([LINE - 1.5, 2.0, 0.0, 0.0])
    assert not projector.planned(p.rules.stop, far).must_stand
    line = projector.planned(p.rules.stop, near)
    assert line.must_stand and line.offset == pytest.approx(LINE - 0.2)
    planned = replace(p, reference=np.vstack([near, p.reference[1:]]), rules=ProjectionRules(stop=line))
    assert not possible_alternatives(planned)[line.never(p.n_steps)]
    r = projector.project(p.reference, x0=near, deadline=5.0)
    assert r.status == "optimal" and p.rules.stop.kept_as(r.states) < line.never(p.n_steps), "it stands"

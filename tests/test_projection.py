"""Projection: optimal against brute force, feasible trajectories, clear infeasibility, crash as status."""

from __future__ import annotations

import os

import numpy as np
import pytest

from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.problem import ProjectionProblem
from natproj_core.projection.solve import project, run_isolated
from natproj_core.sets.hulls import from_vertices
from natproj_core.sets.natset import NatSet
from tests.oracle import brute_force

TREES = ("engine", "scip")  # the two drivers of the engine's search: its own loop, SCIP's tree


def _box(cx, cy, w, h):
    return from_vertices(np.array([[cx - w, cy - h], [cx + w, cy - h], [cx + w, cy + h], [cx - w, cy + h]]))


def random_problem(seed: int, n_steps: int = 8, max_hulls: int = 3, frame_skip: int = 1, tail: int = 0,
                   min_hulls: int = 1) -> ProjectionProblem:
    """A reference weaving through a few boxes per step; step 1 always holds p_1."""
    rng = np.random.default_rng(seed)
    dyn = DoubleIntegrator(dt=0.1)
    x0 = np.array([0.0, 5.0, 0.0, 0.0])
    t = np.arange(n_steps + tail + 1)
    ref = np.column_stack([5.0 * 0.1 * t, np.full(len(t), 5.0), rng.normal(0, 1.0, len(t)), np.zeros(len(t))])
    ref[0] = x0
    steps = []
    for k in range(n_steps + 1):
        n = rng.integers(min_hulls, max_hulls + 1)
        centers = [(0.5 * k + rng.normal(0, 0.5), rng.uniform(-4, 4)) for _ in range(n)]
        hulls = [_box(cx, cy, rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0)) for cx, cy in centers]
        if k == 1:
            hulls[0] = _box(0.5, 0.0, 0.3, 0.3)
        steps.append(tuple(hulls))
    return ProjectionProblem(ref, NatSet(tuple(steps)), frame_skip=frame_skip, gamma=0.1, dynamics=dyn)


def _check_trajectory(p: ProjectionProblem, r):
    assert p.dynamics.residual(r.states, r.controls) <= 1e-8
    assert np.allclose(r.states[0], p.reference[0])
    assert set(r.hulls) == set(p.enforced)
    for t, j in r.hulls.items():
        assert p.hulls(t)[j].violation(r.states[t, [0, 2]]) <= 1e-6
    assert np.isclose(r.objective, p.objective(r.states, r.controls))
    assert r.lower_bound <= r.objective + 1e-9


@pytest.mark.parametrize("formulation", TREES)
@pytest.mark.parametrize("seed", range(40))
def test_matches_brute_force(seed, formulation):
    p = random_problem(seed, n_steps=8, max_hulls=3, frame_skip=1 + seed % 2, tail=seed % 3)
    best, _ = brute_force(p)
    r = project(p, formulation, gap=1e-9, isolate=False)
    assert r.status == "optimal"
    assert r.objective >= best * (1 - 1e-9)
    assert abs(r.objective - best) <= 1e-6 * best
    assert r.lower_bound <= best * (1 + 1e-9)  # the certificate never claims more than the truth
    _check_trajectory(p, r)
    # At the default gap the certificate still brackets the optimum, within that gap.
    r = project(p, formulation, isolate=False)
    assert r.lower_bound <= best * (1 + 1e-9) and r.objective >= best * (1 - 1e-9) and r.gap <= 1e-4


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_paper_formulation_agrees_where_it_proves_optimality(seed):
    p = random_problem(seed, n_steps=6, max_hulls=2)
    best, _ = brute_force(p)
    r = project(p, "paper", time_limit=60, gap=1e-6, isolate=False)
    assert r.status == "optimal"
    assert abs(r.objective - best) <= 1e-4 * best
    assert r.lower_bound <= best * (1 + 1e-6)
    _check_trajectory(p, r)


def test_reference_longer_and_shorter_than_the_set():
    p = random_problem(1, n_steps=6, tail=5)  # Ta = 11 > T - 1 = 6: the tail is free
    assert p.enforced == tuple(range(1, 7))
    r = project(p, "engine")
    assert r.states.shape == (12, 4) and r.controls.shape == (11, 2)
    short = ProjectionProblem(p.reference[:4], p.natset)  # Ta = 3 < T
    assert short.enforced == (1, 2, 3) and project(short, "engine").status == "optimal"


def test_start_outside_every_hull_at_step_1_is_infeasible():
    p = random_problem(2)
    moved = p.reference.copy()
    moved[0, 3] = 40.0  # p_1 = p_0 + dt v_0 lands 4 m to the side
    bad = ProjectionProblem(moved, p.natset, gamma=p.gamma, dynamics=p.dynamics)
    for formulation in ("engine", "scip", "paper"):
        r = project(bad, formulation, isolate=False)
        assert r.status == "infeasible" and "step 1" in r.message and r.states is None


@pytest.mark.parametrize("formulation", TREES)
def test_empty_step_is_infeasible(formulation):
    p = random_problem(4)
    steps = list(p.natset.steps)
    steps[3] = ()
    r = project(ProjectionProblem(p.reference, NatSet(tuple(steps))), formulation, isolate=False)
    assert r.status == "infeasible" and "step 3" in r.message


@pytest.mark.parametrize("formulation", TREES)
def test_control_box_is_respected(formulation):
    p = random_problem(7)
    free = project(p, "engine")
    u_max = 0.9 * np.abs(free.controls).max()
    r = project(ProjectionProblem(p.reference, p.natset, dynamics=p.dynamics, u_max=u_max), formulation, isolate=False)
    assert r.status == "optimal" and np.abs(r.controls).max() <= u_max + 1e-6
    assert r.objective > free.objective


def _abort(problem, time_limit, gap):
    os.abort()  # what SCIP's heap corruption does to the process


def test_a_solver_crash_is_a_status_not_a_dead_caller():
    r = run_isolated(_abort, random_problem(0), 5.0, 1e-4, "paper")
    assert r.status == "error" and "SIGABRT" in r.message


def test_isolated_solve_returns_the_result():
    p = random_problem(6, n_steps=4)
    r = project(p, "engine", isolate=True)
    assert r.status == "optimal" and np.isclose(r.objective, brute_force(p)[0], rtol=1e-6)
    # SCIP runs in the solver process by default; the process survives a crash of an earlier solve.
    run_isolated(_abort, p, 5.0, 1e-4, "scip")
    r = project(p)
    assert r.formulation == "scip" and r.status == "optimal"
    assert np.isclose(r.objective, brute_force(p)[0], rtol=1e-6)


@pytest.mark.parametrize("formulation", TREES)
@pytest.mark.parametrize("seed", range(3))
def test_matches_brute_force_with_13_hulls(seed, formulation):
    p = random_problem(100 + seed, n_steps=3, max_hulls=13, min_hulls=13, tail=2)
    assert [len(p.hulls(t)) for t in p.enforced] == [13, 13, 13]
    best, _ = brute_force(p)
    r = project(p, formulation, gap=1e-9, isolate=False)
    assert r.status == "optimal" and abs(r.objective - best) <= 1e-6 * best and r.objective >= best * (1 - 1e-9)
    assert r.lower_bound <= best * (1 + 1e-9)
    _check_trajectory(p, r)


@pytest.mark.parametrize("seed,frame_skip", [(s, 1) for s in range(6)] + [(s, 2) for s in range(6, 9)])
def test_transition_bound_never_exceeds_the_best_sequence_through_a_hull(seed, frame_skip):
    """At the root, bound + chain bound through (step, hull) <= every sequence's optimum through it."""
    import itertools

    from natproj_core.projection.engine import _Chain, _Metric, union_hull

    p = random_problem(200 + seed, n_steps=6 * frame_skip, max_hulls=3, min_hulls=2, frame_skip=frame_skip, tail=1)
    metric = _Metric(p)
    chain = _Chain(p, metric)
    regions = {t: union_hull(p.hulls(t)) for t in p.enforced}
    sol = p.qp.solve({t: (r.G, r.h) for t, r in regions.items()})
    assert sol.ok
    mask = np.ones(len(metric.hull_t), dtype=bool)
    terms = metric.disjunction_terms(sol, mask)
    path, through = chain.bounds(sol.center, terms, mask)
    best_through = np.full(len(mask), np.inf)
    for combo in itertools.product(*[range(len(p.hulls(t))) for t in p.enforced]):
        seq = p.qp.solve_sequence(dict(zip(p.enforced, combo)))
        if seq.ok:
            flat = metric.step_start[:-1] + np.array(combo)
            best_through[flat] = np.minimum(best_through[flat], seq.objective)
    tol = 1e-6 * best_through.min()
    assert sol.bound + path <= best_through.min() + tol
    assert (sol.bound + through <= best_through + tol).all()
    # The transition terms only add: never weaker than the per-step minima alone.
    assert path >= metric.step_min(terms).sum() - 1e-9


@pytest.mark.parametrize("formulation", ("engine", "scip", "paper"))
@pytest.mark.parametrize("length", [2, 3])
def test_a_reference_of_two_or_three_states(formulation, length):
    p = random_problem(3, n_steps=6)
    short = ProjectionProblem(p.reference[:length], p.natset, dynamics=p.dynamics)
    r = project(short, formulation, isolate=False)
    assert r.status == "optimal" and r.states.shape == (length, 4)
    assert abs(r.objective - brute_force(short)[0]) <= 1e-4 * max(r.objective, 1.0)


@pytest.mark.parametrize("formulation", ("engine", "scip", "paper"))
def test_optimal_near_a_zero_cost_means_within_the_gap(formulation):
    """A reference that already lies in the set costs ~0: the gap is then absolute (floor 1)."""
    from natproj_core.sets.hulls import from_vertices

    dyn = DoubleIntegrator(dt=0.1)
    t = np.arange(7)
    ref = np.column_stack([0.5 * t, np.full(7, 5.0), np.zeros(7), np.zeros(7)])
    boxes = tuple((from_vertices(np.array([[x - 0.3, -0.3], [x + 0.3, -0.3], [x + 0.3, 0.3], [x - 0.3, 0.3]])),
                   from_vertices(np.array([[x - 0.3, 2.0], [x + 0.3, 2.0], [x + 0.3, 2.6], [x - 0.3, 2.6]])))
                  for x in 0.5 * t)
    p = ProjectionProblem(ref, NatSet(boxes), dynamics=dyn)
    r = project(p, formulation, gap=1e-4, isolate=False)
    assert r.objective <= 1e-6
    assert r.status == "optimal" and r.gap <= 1e-4


@pytest.mark.parametrize("seed", range(8))
def test_a_cutoff_prunes_what_cannot_beat_it_and_keeps_the_bound_true(seed):
    """Given an objective the caller already has (`cutoff`), the engine finds the optimum where
    it beats it, and otherwise says no trajectory beats it, with a bound no higher than the truth."""
    from natproj_core.projection.engine import solve_engine

    p = random_problem(seed, n_steps=8, max_hulls=3, frame_skip=1 + seed % 2, tail=seed % 3)
    best, _ = brute_force(p)
    above = solve_engine(p, gap=1e-9, cutoff=1.01 * best)
    assert above.status == "optimal" and abs(above.objective - best) <= 1e-6 * best
    below = solve_engine(p, gap=1e-9, cutoff=0.99 * best)
    assert below.status == "infeasible" and below.states is None
    assert 0.99 * best * (1 - 1e-6) <= below.lower_bound <= best * (1 + 1e-9), "proved: nothing beats the cutoff"

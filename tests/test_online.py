"""The online Projector: warm calls as good as cold ones, deadlines kept with valid bounds,
shifted incumbents feasible; the closed loop and its command."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from natproj_core.projection.closed_loop import LoopConfig, cycle_starts, drive, summary
from natproj_core.projection.online import FIRST_ENFORCED, Projector
from natproj_core.projection.references import PolylinePlanner, StraightPlanner
from tests.conftest import ROOT, copy_env
from tests.oracle import brute_force
from tests.test_projection import random_problem

WINDOW = 8  # steps planned at every call in these tests


def _projector(seed: int, warm: bool = True, **kw) -> tuple[Projector, np.ndarray]:
    """A projector over a random 16-step set and that set's reference."""
    p = random_problem(seed, n_steps=16, max_hulls=3)
    return Projector(p.natset, p.dynamics, gamma=p.gamma, gap=1e-9, warm=warm, **kw), p.reference


def _first_then_shifted(seed: int, shift: int):
    proj, ref = _projector(seed)
    first = proj.project(ref[:WINDOW + 1], t0=0)
    assert first.status == "optimal"
    x0 = first.states[shift]  # the vehicle drove the plan exactly
    return proj, ref[shift:shift + WINDOW + 1], x0, first


@pytest.mark.parametrize("seed", range(12))
def test_a_warm_call_finds_the_optimum_of_a_cold_one(seed):
    shift = 1 + seed % 3
    proj, ref, x0, _ = _first_then_shifted(seed, shift)
    warm = proj.project(ref, x0, t0=shift)
    assert warm.stats["warm"]
    cold_proj, _ = _projector(seed, warm=False)
    cold = cold_proj.project(ref, x0, t0=shift)
    assert not cold.stats["warm"]
    best, _ = brute_force(proj.problem(np.vstack([x0, ref[1:]]), shift))
    assert warm.status == cold.status == "optimal"
    assert warm.objective == pytest.approx(best, rel=1e-6, abs=1e-9)
    assert cold.objective == pytest.approx(best, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_the_shifted_incumbent_is_feasible(seed):
    shift = 1 + seed % 4
    proj, ref, x0, first = _first_then_shifted(seed, shift)
    reference = np.vstack([x0, ref[1:]])
    problem = proj.problem(reference, shift)
    seq = proj.shifted(problem, shift)
    assert set(seq) == set(problem.enforced) and min(seq) == FIRST_ENFORCED
    for t, j in seq.items():  # where the old plan reached, it keeps the old plan's hull
        if t + shift in first.hulls:
            assert j == first.hulls[t + shift]
    sol = problem.qp.solve_sequence(seq)
    assert sol.ok
    assert problem.dynamics.residual(sol.x, sol.u) <= 1e-8
    assert np.allclose(sol.x[0], x0)
    for t, j in seq.items():
        assert problem.hulls(t)[j].violation(sol.x[t, [0, 2]]) <= 1e-6


@pytest.mark.parametrize("deadline", [0.0, 1e-3])
def test_a_deadline_is_kept_with_a_valid_bound(deadline):
    p = random_problem(3, n_steps=40, max_hulls=13, min_hulls=8)
    proj = Projector(p.natset, p.dynamics, gamma=p.gamma, gap=1e-9)
    warm_up = proj.project(p.reference[:31], t0=0)  # an answer to be warm from
    assert warm_up.status == "optimal"
    start = time.perf_counter()
    r = proj.project(p.reference[2:33], warm_up.states[2], t0=2, deadline=deadline)
    elapsed = time.perf_counter() - start
    assert r.status == "time_limit"
    assert elapsed <= deadline + 0.25  # stops at the deadline, not at the optimum (a generous margin: shared machines)
    exact = Projector(p.natset, p.dynamics, gamma=p.gamma, gap=1e-9).project(p.reference[2:33], warm_up.states[2], t0=2)
    assert exact.status == "optimal"
    assert r.lower_bound <= exact.objective + 1e-9  # the bound holds
    assert r.objective >= exact.objective - 1e-9 and r.states is not None  # the warm incumbent, at least
    assert r.gap == pytest.approx((r.objective - r.lower_bound) / max(r.objective, 1.0)) or not np.isfinite(r.lower_bound)


def test_outside_the_set_is_refused():
    proj, ref = _projector(0)
    with pytest.raises(ValueError, match="t0 = 16"):
        proj.project(ref[:3], t0=16)


def test_cycles_follow_the_rate_on_the_sets_steps():
    assert cycle_starts(LoopConfig(rate=10.0, steps=11), dt=0.08) == [0, 1, 2, 3, 5, 6, 7, 8, 10]
    assert cycle_starts(LoopConfig(rate=12.5, steps=4), dt=0.08) == [0, 1, 2, 3]


def test_the_polyline_planner_drops_passed_waypoints():
    planner = PolylinePlanner.along(np.array([0.0, 0.0]), np.array([[10.0, 0.0], [10.0, 10.0]]), 5.0, 0.1)
    assert np.allclose(planner.remaining(np.array([2.0, 0.5]))[0], [10.0, 0.0])
    assert np.allclose(planner.remaining(np.array([9.5, 3.0]))[0], [10.0, 10.0])
    assert planner.progress == pytest.approx(12.0)  # nearest at 13 m, but 10 m of reach from 2 m
    assert np.allclose(planner.remaining(np.array([2.0, 0.5]))[0], [10.0, 10.0])  # never backwards
    ref = planner(np.array([10.5, 0.0, 3.0, 5.0]), 0, 4)
    assert ref.shape == (5, 4) and np.allclose(ref[0], [10.5, 0.0, 3.0, 5.0])
    assert (np.diff(ref[:, 2]) > 0).all()  # north, towards the waypoint still ahead


def test_the_polyline_planner_does_not_cut_a_route_that_passes_near_itself():
    # 40 m out east and back west 1 m further north: a point 0.6 m north of the way out is nearer
    # to the way back, which a search not limited to the route just ahead would jump to.
    route = np.array([[40.0, 0.0], [40.0, 1.0], [0.0, 1.0]])
    planner = PolylinePlanner.along(np.array([0.0, 0.0]), route, 5.0, 0.1)
    for x in (8.0, 16.0, 24.0, 30.0):  # driving out, call after call
        planner.remaining(np.array([x, 0.0]))
    assert planner.locate(np.array([35.0, 0.6])) == pytest.approx(35.0)  # still on the way out


def test_a_closed_loop_drives_every_step_with_an_answer_each_cycle():
    p = random_problem(5, n_steps=30, max_hulls=3)
    proj = Projector(p.natset, p.dynamics, gamma=p.gamma)
    config = LoopConfig(rate=10.0, horizon=8, steps=20, disturbance=0.1, seed=1)
    run = drive(proj, StraightPlanner(p.dynamics.dt), p.reference[0], config)
    assert len(run.path) == 21 and np.allclose(run.path[0], p.reference[0])
    assert [c.step for c in run.cycles] == cycle_starts(config, p.dynamics.dt)
    assert sum(c.executed for c in run.cycles) == 20
    assert all(c.result.states is not None for c in run.cycles)
    assert sum(bool(c.result.stats["warm"]) for c in run.cycles) == len(run.cycles) - 1
    figures = summary(run)
    assert figures["calls"] == len(run.cycles) and figures["deadline_ms"] == 100.0
    assert set(figures["latency_ms"]) == {"p50", "p95", "p99", "max"}
    again = drive(Projector(p.natset, p.dynamics, gamma=p.gamma), StraightPlanner(p.dynamics.dt), p.reference[0], config)
    assert np.allclose(again.path, run.path)  # seeded: the same disturbances


def _natproj(cwd, *args):
    """`natproj` in the scratch copy `cwd`, running the copy's code."""
    return subprocess.run(["natproj", *args], cwd=cwd, env=copy_env(cwd), capture_output=True, text=True, timeout=600)


def test_closed_loop_command_on_the_pipeline_data(project, tmp_path):
    out = _natproj(project, "closed-loop", "--experiment", "roundabout", "--method", "kmeans5", "--reference", "left",
                   "--steps", "25", "--compare-cold", "--out", str(tmp_path / "loop"))
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads((tmp_path / "loop" / "closed_loop.json").read_text())
    run = result["runs"]["left"]
    assert run["calls"] == len(cycle_starts(LoopConfig(steps=25), 0.08)) and run["deadline_ms"] == 100.0
    assert sum(run["status_counts"].values()) == run["calls"]
    assert {"p50", "p95", "p99", "max"} <= set(run["latency_ms"]) and {"p50", "p95", "max"} <= set(run["gap"])
    d = run["distance_to_humans_m"]
    assert d["driven"] > 0 and d["reference"] > 0 and d["offline_projection"] > 0
    assert run["cold"]["calls"] == run["calls"] and run["cold"]["warm_calls"] == 0
    assert (tmp_path / "loop" / "closed_loop-roundabout-kmeans5.rrd").stat().st_size > 0
    bad = _natproj(project, "closed-loop", "--experiment", "roundabout", "--method", "kmeans99", "--out", str(tmp_path / "x"))
    assert bad.returncode == 1 and "no method 'kmeans99'" in bad.stderr and "kmeans5" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_closed_loop_refuses_a_horizon_beyond_the_set_and_an_out_not_its_own(project, tmp_path):
    far = _natproj(project, "closed-loop", "--horizon", "100000", "--out", str(tmp_path / "far"))
    assert far.returncode == 1 and "is beyond the set roundabout/kmeans7" in far.stderr, far.stderr
    assert len(far.stderr.strip().splitlines()) == 1 and not (tmp_path / "far").exists()
    params = _natproj(project, "closed-loop", "--out", "params.yaml")
    assert params.returncode == 1 and "would overwrite this input" in params.stderr, params.stderr
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    theirs = _natproj(project, "closed-loop", "--out", str(mine))
    assert theirs.returncode == 1 and "is not a previous closed-loop report folder" in theirs.stderr, theirs.stderr
    assert "Traceback" not in params.stderr + theirs.stderr
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_the_readme_example_runs(project):
    text = (ROOT / "README.md").read_text()
    example = text.split("```python\n")[1].split("```")[0]
    out = subprocess.run([sys.executable, "-c", example], cwd=project, env=copy_env(project), capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert [line.split()[0] for line in lines] == ["0", "1", "2"]
    assert all(line.split()[1] in ("optimal", "time_limit") for line in lines)

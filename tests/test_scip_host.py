"""SCIP hosting the engine: its own checks of what the plugins hand it, its figures, loud plugin failures."""

from __future__ import annotations

import numpy as np
import pytest

from natproj_core.projection import scip_host
from natproj_core.projection.engine import HullSearch
from natproj_core.projection.problem import QPSolution
from natproj_core.projection.solve import project
from tests.oracle import brute_force
from tests.test_projection import random_problem


def _shifted(sol: QPSolution, step: int, dy: float = 0.0, dvx: float = 0.0) -> QPSolution:
    x = sol.x.copy()
    x[step, 2] += dy  # the position alone: off the dynamics unless the neighbours follow
    x[step, 1] += dvx
    return QPSolution(True, sol.objective, sol.bound, x, sol.u, "Solved")


def _consistent_shift(problem, sol: QPSolution, step: int, dy: float) -> QPSolution:
    """The optimum with one control changed: obeys the dynamics, moves later positions sideways."""
    u = sol.u.copy()
    u[step - 2, 1] += dy / problem.dynamics.dt**2 * problem.dynamics.mass  # p_t moves by dt^2 u_{t-2} / m
    x = problem.dynamics.rollout(sol.x[0], u)
    return QPSolution(True, problem.objective(x, u), -np.inf, x, u, "Solved")


def test_scip_refuses_a_trajectory_outside_its_hull_or_off_the_dynamics(monkeypatch):
    p = random_problem(5, n_steps=8, max_hulls=3)
    best, seq = brute_force(p)
    answer = p.qp.solve_sequence(seq)
    t = p.enforced[-1]
    outside = _consistent_shift(p, answer, t, 25.0)  # obeys the dynamics, leaves every hull of step t
    assert min(h.violation(outside.x[t, [0, 2]]) for h in p.hulls(t)) > 1.0
    off_dynamics = _shifted(answer, 4, dvx=3.0)  # every position in its hull, one velocity inconsistent
    verdicts = {}

    def offer_bad_ones(self):
        for name, cand in (("outside", outside), ("off_dynamics", off_dynamics), ("good", answer)):
            verdicts[name] = self.offer(cand, seq)
        return {"result": scip_host.SCIP_RESULT.DIDNOTFIND}

    monkeypatch.setattr(scip_host.SequenceHeuristic, "_exec", offer_bad_ones)
    r = project(p, "scip", gap=1e-9, isolate=False)
    assert verdicts == {"outside": False, "off_dynamics": False, "good": True}
    assert r.status == "optimal" and abs(r.objective - best) <= 1e-6 * best
    assert r.stats["solution_checked"] is True


def test_scip_reports_its_own_figures():
    p = random_problem(4, n_steps=8, max_hulls=3)
    r = project(p, "scip", gap=1e-9, isolate=False)
    s = r.stats
    assert r.status == "optimal" and s["scip_status"] in ("optimal", "gaplimit")
    assert r.nodes >= 1 and s["qp_nodes"] >= 1 and s["solutions_accepted"] >= 1 and s["solutions_refused"] == 0
    best, _ = brute_force(p)  # the certificate holds against every hull sequence, not only against SCIP's figure
    assert r.lower_bound <= best + 1e-9 and r.objective == pytest.approx(best, rel=1e-6, abs=1e-9)
    assert np.isfinite(s["scip_dual_bound"]) and r.lower_bound <= s["scip_dual_bound"] + 1e-9
    assert all(s[f"{plugin.name.lower()}_seconds"] >= 0 for plugin in scip_host.Plugin)


@pytest.mark.parametrize("where", ["evaluate", "root_mask", "try_incumbent"])
def test_a_plugin_that_raises_ends_the_solve_with_its_message(monkeypatch, where):
    p = random_problem(4, n_steps=8, max_hulls=3)

    def broken(*args, **kwargs):
        raise ZeroDivisionError(f"injected into {where}")

    monkeypatch.setattr(HullSearch, where, broken)
    r = project(p, "scip", isolate=False)
    assert r.status == "error" and r.states is None
    assert f"ZeroDivisionError: injected into {where}" in r.message
    monkeypatch.undo()
    # The caller is unharmed: the next solve in the same process is right.
    again = project(p, "scip", gap=1e-9, isolate=False)
    assert again.status == "optimal" and np.isclose(again.objective, brute_force(p)[0], rtol=1e-6)


def test_nothing_enforced_is_one_qp():
    p = random_problem(3, n_steps=4)
    free = type(p)(p.reference, p.natset, frame_skip=50, gamma=p.gamma, dynamics=p.dynamics)
    assert free.enforced == ()
    r = project(free, "scip", isolate=False)
    assert r.status == "optimal" and np.isclose(r.objective, free.qp.solve({}).objective, rtol=1e-9)

"""Online projection for planners: a `Projector` built once from a naturalistic set, answering
each planning cycle's projection within a deadline, warm from its previous answer.

A vehicle at step t0 of the set hands in its reference x^a_0..x^a_Ta for the steps t0..t0+Ta of
the set (x^a_0 its current state, or `x0`). The projection is the usual one (docs/method.md) on
the window of the set those steps cover, enforced every `frame_skip` steps of the window from
step 2 on (step 1's position is fixed by the current state); it is
solved by the engine's search (`natproj_core.projection.engine`) in this process, best bound first, and
stops at the deadline with the best trajectory found and the gap its bound proves by then.

Warm starts: the previous answer's hull sequence, shifted by the steps elapsed since, is the
first incumbent: one fixed-sequence QP, always feasible (the positions beyond step 1 are free)
and near optimal when the reference changed little. Steps the previous plan did not reach take
the hull nearest to where it was heading (its last state, driven on at constant velocity): a
jump to another hull at the plan's end would cost more than all the rest. What does not change between calls is shared: the cost's Hessian, its
factor and covariance (`projection.cost_structure`, one per horizon) and the set's hulls.

With rules (docs/rules.md, "In the planning loop") the projector also remembers the stops made:
the standstill before the stop line ahead, across calls, until it has lasted the dwell.

Given the other road users (`others`) and the sets of the interaction contexts
(`Projector.with_contexts`), each step of the window is held to the set of the ego's context
at that step among the others, predicted (`natproj_core.projection.interaction`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from natproj_core.common.errors import InputError
from natproj_core.data.context import UNDER_WAY
from natproj_core.projection import defaults
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.engine import solve_engine
from natproj_core.projection.interaction import (ContextSelector, InteractionSets, RoadUser, Situation, braking_rows,
                                                  headings)
from natproj_core.projection.problem import ProjectionProblem, ProjectionResult
from natproj_core.projection.rules import STOP_MARGIN, ProjectionRules, SetRules, StopLine
from natproj_core.projection.stops import solve_with_stop
from natproj_core.data.context import Context, ContextRules
from natproj_core.sets.conditioned import UNCONDITIONED
from natproj_core.sets.natset import NatSet

NO_DEADLINE = 60.0  # s: what a call without a deadline may take at most
# The position at step 1 is fixed by the current state: enforcing it would only make a call
# infeasible whenever a disturbance moved the vehicle off the plan's boundary point.
FIRST_ENFORCED = 2
# A plan keeps a stop line with room for the errors of its execution (the vehicle's disturbance):
PLAN_SETBACK = 0.2  # m before the line
PLAN_STANDSTILL = 0.1  # of the line's standstill speed, the most a plan stands at
RULES_RESERVE = 0.25  # share of a call's time kept for the rules alone, should the set and the rules conflict


@dataclass(frozen=True)
class Plan:
    """A previous answer: the set step its window started at, its window's hulls and its result."""

    t0: int
    result: ProjectionResult
    window: tuple = ()


@dataclass(frozen=True)
class _Engine:
    """The engine with a call's warm sequences and the projector's region cache."""

    warm: list
    regions: dict | None

    def __call__(self, problem: ProjectionProblem, time_limit: float, gap: float,
                 started: float | None = None, cutoff: float = float("inf"),
                 node_limit: int | None = None) -> ProjectionResult:
        return solve_engine(problem, time_limit, gap, warm=self.warm, started=started, regions=self.regions, cutoff=cutoff,
                            node_limit=node_limit)


class Projector:
    """`project(reference, x0, t0, deadline, gap)` for a vehicle at step t0 of `natset`.

    `warm=False` solves every call from scratch, with neither the shifted incumbent nor the
    regions of earlier calls (to measure what warm starts buy). `rules`: the rules of the road
    over the set's steps, kept by every answer. `interaction`: the sets of the interaction
    contexts, for calls given the other road users."""

    def __init__(self, natset: NatSet, dynamics: DoubleIntegrator = DoubleIntegrator(), *, frame_skip: int = 1,
                 gamma: float = defaults.GAMMA, gap: float = defaults.GAP, warm: bool = True,
                 rules: SetRules | None = None, interaction: InteractionSets | None = None):
        if frame_skip < 1:
            raise InputError(f"frame skip must be >= 1, got {frame_skip}")
        if natset.horizon < 2:
            raise InputError(f"the set has {natset.horizon} step(s): nothing to project into")
        self.natset, self.dynamics = natset, dynamics
        self.frame_skip, self.gamma, self.gap, self.warm, self.rules = frame_skip, gamma, gap, warm, rules
        self.interaction = interaction
        self.last: Plan | None = None
        self.regions: dict = {}  # the relaxed regions of the set's steps, shared by every call (engine.HullSearch)
        self.standing: dict[StopLine, int] = {}  # stop line -> the call's step from which the vehicle stood before it
        self.stopped: set[StopLine] = set()  # the stop lines the vehicle has stood before for the dwell
        self.heading: float | None = None  # rad: the vehicle's direction when it was last under way (calls with others)

    @classmethod
    def from_table(cls, halfspaces: pd.DataFrame, dynamics: DoubleIntegrator = DoubleIntegrator(),
                   context: str = UNCONDITIONED, **options) -> "Projector":
        """From one set's half-space table (`step, cluster, facet, g_x, g_y, h`; `experiment` and
        `method` columns, if there, must hold one value each): the rows of `context`, if the
        table has contexts (the unconditioned set unless told)."""
        if "context" in halfspaces.columns:
            halfspaces = halfspaces[halfspaces["context"] == context]
            if halfspaces.empty:
                raise InputError(f"the half-space table has no set for context {context!r}")
        for key in ("experiment", "method"):
            if key in halfspaces.columns and halfspaces[key].nunique() > 1:
                raise InputError(f"the half-space table holds several sets (column '{key}': "
                                 f"{', '.join(map(str, sorted(halfspaces[key].unique())[:5]))}); pass one")
        return cls(NatSet.from_tables(halfspaces), dynamics, **options)

    @classmethod
    def with_contexts(cls, halfspaces: pd.DataFrame, dynamics: DoubleIntegrator = DoubleIntegrator(),
                      context_rules: ContextRules = ContextRules(), paths: Sequence[np.ndarray] = (),
                      **options) -> "Projector":
        """From one set's half-space table with its contexts' sets (the natset stage's rows of
        one experiment and method): the unconditioned set, and per call given `others` the set
        of each step's context. `paths`: the set's humans' recorded paths (`ContextSelector`)."""
        if "context" not in halfspaces.columns or not (halfspaces["context"] != UNCONDITIONED).any():
            raise InputError("the half-space table holds no context's set (written before contexts?): "
                             "run the natset stage again")
        base = cls.from_table(halfspaces, dynamics, **options)
        known = {c.value for c in Context}
        sets = {str(c): NatSet.from_tables(rows) for c, rows in halfspaces.groupby("context") if c in known}
        base.interaction = InteractionSets(sets, ContextSelector(dynamics.dt, context_rules, paths=paths))
        return base

    def reset(self) -> None:
        """Forget the previous answer and the stops made (a new drive)."""
        self.last = None
        self.standing, self.stopped = {}, set()
        self.heading = None
        if self.interaction is not None:
            self.interaction.selector.reset()

    def observe(self, state: np.ndarray, t0: int) -> StopLine | None:
        """The stop line ahead that this call keeps (None once the vehicle has stood before it),
        and the standstill before it so far: a line is kept once the vehicle has stood before
        it at calls at least the dwell apart (each call alone would ask for a whole dwell again)."""
        line = self.rules.stop_ahead(state[[0, 2]], self.stopped) if self.rules is not None else None
        if line is None:
            return None
        if not line.stands(state):
            self.standing.pop(line, None)
            return line
        since = self.standing.setdefault(line, t0)
        if t0 - since < line.dwell_steps:
            return line
        self.stopped.add(line)
        return self.rules.stop_ahead(state[[0, 2]], self.stopped)

    def problem(self, reference: np.ndarray, t0: int, stop: StopLine | None = None,
                situations: list[Situation] | None = None) -> ProjectionProblem:
        """The projection of `reference` (its row 0 at step t0) into the window of the set from
        t0, keeping the rules' speed limits and the stop line `stop`. Given `situations`, each
        step is from its context's set, behind its line and within the vehicle's reach, the
        window starts earlier where the vehicle waited longer than the humans did
        (`InteractionSets.start`), and the plan brakes in time for each line."""
        if not 0 <= t0 < self.natset.horizon - 1:
            raise InputError(f"t0 = {t0} is outside the set's steps 0..{self.natset.horizon - 2} that have a next step")
        n = min(len(reference), self.natset.horizon - t0)
        if situations is not None:
            start = self.interaction.start(self.natset, t0, reference[0], FIRST_ENFORCED)
            window = self.interaction.window(self.natset, start, situations[:n], reference[0],
                                             float(headings(reference, self.heading)[0]), FIRST_ENFORCED)
        else:
            window = NatSet(self.natset.steps[t0:t0 + n])
        problem = ProjectionProblem(reference, window, self.frame_skip, self.gamma, self.dynamics, enforce_from=FIRST_ENFORCED)
        braking = braking_rows(situations[:n], reference[0], self.dynamics.dt) if situations is not None else None
        if self.rules is None and braking is None:
            return problem
        speed = self.rules.for_problem(problem.enforced, problem.n_steps, t0).speed if self.rules is not None else None
        planned = self.planned(stop, problem.reference[0]) if stop is not None else None
        return replace(problem, rules=ProjectionRules(speed, planned, braking=braking))

    def planned(self, line: StopLine, x0: np.ndarray) -> StopLine:
        """The stop line as this call's plan keeps it: PLAN_SETBACK before the line, or less when
        the positions at steps 0 and 1 (fixed by x0) are nearer to it, and standing still well
        below the line's threshold, so that the executed plan, disturbed, still keeps the line."""
        p0 = x0[[0, 2]]
        nearest = max(line.normal @ p0, line.normal @ (p0 + self.dynamics.dt * x0[[1, 3]]))
        room = line.offset - float(nearest) - 2 * STOP_MARGIN
        plan = line.planned(min(PLAN_SETBACK, max(room, 0.0)), PLAN_STANDSTILL * line.standstill)
        # Within the stop zone the plan must stand: staying behind alone, call after call, would
        # let it slide along the line and round its end.
        return replace(plan, must_stand=line.in_zone(p0))

    def project(self, reference: np.ndarray, x0: np.ndarray | None = None, t0: int = 0,
                deadline: float | None = None, gap: float | None = None,
                others: list[RoadUser] | None = None) -> ProjectionResult:
        """Project `reference` ((Ta + 1, 4) states [px, vx, py, vy]; row 0 is replaced by `x0` if
        given) for a vehicle at step `t0` of the set. `deadline`: seconds this call may take, from
        its start (the setup counts); the answer is the best found by then, its `lower_bound` and
        `gap` what is proven. States, controls and hulls are indexed from the window's start.
        `others`: the other road users now (an empty list: nobody there), each step then held
        to its context's set. `stats`: t0, whether a warm incumbent was offered and its cost,
        and given others, each step's context."""
        started = time.perf_counter()
        ref = np.array(reference, dtype=float)
        if x0 is not None:
            if ref.ndim != 2 or ref.shape[1] != 4:
                raise InputError(f"reference must be (Ta + 1, 4), got shape {ref.shape}")
            ref[0] = np.asarray(x0, dtype=float)
        situations = None
        if others is not None:
            if self.interaction is None:
                raise InputError("a call given the other road users needs the contexts' sets (Projector.with_contexts)")
            if np.hypot(ref[0, 1], ref[0, 3]) >= UNDER_WAY:
                self.heading = float(np.arctan2(ref[0, 3], ref[0, 1]))
            situations = self.interaction.selector.situations(self.expected(ref, t0), others,
                                                              float(headings(ref, self.heading)[0]))
        problem = self.problem(ref, t0, self.observe(ref[0], t0), situations)
        seq = self.shifted(problem, t0) if self.warm and self.last is not None else None
        warm = [seq] if seq else []
        limit = NO_DEADLINE if deadline is None else float(deadline)
        # Hulls cut to a line are the call's own, and the shared regions are keyed by the identity
        # of a step's hulls: a call with lines keeps its regions to itself.
        cut = situations is not None and any(s.limit is not None for s in situations)
        engine = _Engine(warm, self.regions if self.warm and not cut else None)
        gap = self.gap if gap is None else gap
        # With rules, a share of the call's time stays for the rules alone (`keep_rules`).
        own = limit * (1.0 - RULES_RESERVE) if problem.rules else limit
        result = self._solve(problem, engine, own, gap, started)
        if result.states is None and problem.rules:
            result = self.keep_rules(problem, result, limit, gap, started)
        result.stats.update(t0=t0, warm=bool(warm))
        if situations is not None:
            result.stats["contexts"] = [s.context.value for s in situations]
            result.stats["limited_steps"] = sum(s.limit is not None for s in situations)
        if result.states is not None:  # an answer without a trajectory leaves the last one to be warm from
            self.last = Plan(t0, result, problem.natset.steps)
        return result

    @staticmethod
    def _solve(problem: ProjectionProblem, engine: _Engine, limit: float, gap: float, started: float) -> ProjectionResult:
        if problem.rules.stop is not None:  # the stop rule's windows, each solved warm, on the call's clock
            return solve_with_stop(problem, engine, limit - (time.perf_counter() - started), gap, "engine")
        return engine(problem, limit, gap, started)

    def keep_rules(self, problem: ProjectionProblem, failed: ProjectionResult, limit: float, gap: float,
                   started: float) -> ProjectionResult:
        """The rules first: when no trajectory keeps both the set and the rules (or none was found
        in the call's share of time), the closest one that keeps the rules alone, marked
        `set_left` in its stats (the set's search's status and message in its message)."""
        free = replace(problem, enforce_from=problem.n_steps + 1)  # no step enforced: the rules only
        result = self._solve(free, _Engine([], None), limit, gap, started)
        if result.states is None:
            return failed
        result.message = (f"no trajectory keeping both the set and the {problem.rules.describe()} "
                          f"({failed.status}: {failed.message or 'no trajectory in time'}): this one keeps the rules "
                          "and leaves the set")
        result.stats["set_left"] = True
        return result

    def expected(self, reference: np.ndarray, t0: int) -> np.ndarray:
        """The states the vehicle is expected to drive over the reference's rows: the previous
        plan from now on (it keeps the set; the reference may not), held at its last velocity
        past its end; the reference where there is no previous plan."""
        last = self.last
        if last is None or not 0 <= t0 - last.t0 < len(last.result.states):
            return reference
        plan = last.result.states[t0 - last.t0:][: len(reference)].copy()
        plan[0] = reference[0]
        if len(plan) < len(reference):
            end = plan[-1]
            k = np.arange(1, len(reference) - len(plan) + 1)[:, None] * self.dynamics.dt
            more = np.column_stack([end[0] + k[:, 0] * end[1], np.full(len(k), end[1]), end[2] + k[:, 0] * end[3],
                                    np.full(len(k), end[3])])
            plan = np.vstack([plan, more])
        return plan

    def shifted(self, problem: ProjectionProblem, t0: int) -> dict[int, int]:
        """The previous answer's hull sequence moved to the window starting at t0 ({} if it
        cannot be: the vehicle went back in time or past the previous plan)."""
        last = self.last
        elapsed = t0 - last.t0
        previous = last.result.hulls
        if elapsed < 0 or elapsed > len(last.result.states) - 1:
            return {}
        states = last.result.states
        end = len(states) - 1  # the previous plan's last step (its own indexing)
        seq = {}
        for t in problem.enforced:
            if t + elapsed in previous and last.window[t + elapsed] is problem.hulls(t):  # the same step of one set
                seq[t] = previous[t + elapsed]
            else:  # past the previous plan: the hull nearest to where it was heading
                y = states[end, [0, 2]] + (t + elapsed - end) * problem.dynamics.dt * states[end, [1, 3]]
                seq[t] = int(np.argmin([h.violation(y) for h in problem.hulls(t)]))
        return seq

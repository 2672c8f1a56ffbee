"""The stop rule's disjunction (docs/rules.md): best bound first over windows of its alternatives.

Alternative tau stands still for the dwell from state tau and crosses after; the last one,
`StopLine.never`, stays behind the line. A window [first, last] of them is a relaxation: its QPs
hold only the rows all its alternatives share (`StopLine.rows`), so any formulation's solve of
the window problem bounds every alternative in it. A window whose optimum keeps the rule is
closed by it (the optimum of a relaxation that is feasible is optimal); one whose optimum breaks
it is split around where the optimum crossed the line (`_WindowSearch.split`). A single
alternative's rows are the alternative itself, so the search ends; the gap is the best kept
trajectory against the least bound of the windows still open.
"""

from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import replace
from typing import Callable

import numpy as np
import shapely
from shapely.geometry import Polygon

from natproj_core.common.kept import KeptByIdentity
from natproj_core.projection.problem import ProjectionProblem, ProjectionResult, relative_gap
from natproj_core.projection.rules import StateRows, StopLine, StopWindow
from natproj_core.projection.status import Status

STOP_MESSAGE = "the stop rule cannot be kept"  # how the search's own infeasibility messages begin
Solver = Callable[..., ProjectionResult]  # solver(problem, time_limit=..., gap=..., cutoff=..., node_limit=...)


def solve_with_stop(problem: ProjectionProblem, solver: Solver, time_limit: float, gap: float,
                    formulation: str, final: Solver | None = None) -> ProjectionResult:
    """`solver` (any formulation) on the window problems, until the gap closes; then, with
    `final`, the alternative the best trajectory keeps solved again by `final`, whose answer
    (and its own checks: SCIP's on its model with the alternative's rows) is the result."""
    search = _WindowSearch(problem, solver, gap, time_limit, formulation)
    result = search.run()
    return result if final is None else search.confirm(result, final)


class _WindowSearch:
    # A window's budget is in nodes, not seconds, so that the search takes the same path on
    # every machine: at first four times the first window's nodes, at least FIRST_NODES, and
    # GROWTH times more each time it comes back.
    FIRST_NODES = 32
    GROWTH = 4
    # A window split off another first gets its root alone, for a bound of its own: its parent's
    # is weaker, and windows far from the optimum, which cost the most, then wait behind it.
    PROBE = 1
    CONFIRM_TIME = 0.25  # s the final solve of the chosen alternative may take at least, past the limit if need be

    def __init__(self, problem: ProjectionProblem, solver: Solver, gap: float, time_limit: float, formulation: str):
        self.problem, self.stop, self.solver, self.gap = problem, problem.rules.stop, solver, gap
        self.start, self.time_limit, self.formulation = time.perf_counter(), time_limit, formulation
        self.n = problem.n_steps
        # Open windows by bound: (bound, tie, window, its relaxation's result if solved, node budget).
        self.heap: list[tuple[float, int, StopWindow, ProjectionResult | None, int | None]] = []
        self.counter = itertools.count()
        self.best: ProjectionResult | None = None  # the best trajectory that keeps the rule
        self.closed = np.inf  # the least bound of the windows closed
        self.nodes = self.windows = 0
        self.status = Status.OPTIMAL
        self.places = StandingPlaces(problem)
        self.possible = possible_alternatives(problem, self.places)

    def remaining(self) -> float:
        return self.time_limit - (time.perf_counter() - self.start)

    def solve(self, window: StopWindow, budget: int | None = None) -> ProjectionResult:
        """The window's relaxation, within `budget` nodes (the engine's; the other formulations
        solve to the time left): the incumbent if its trajectory keeps the rule, queued by its
        bound if it breaks it. If the budget ran out, back in the queue with its bound so far (a
        window that costs much is often one whose bound, once known, needs no more work): in
        halves, whose relaxations are tighter, or, for a single alternative, with a larger budget."""
        hulls = self.places.hulls_of(window, self.n)
        if hulls is not None and not all(hulls.values()):  # a shared standing state no hull can hold
            self.windows += 1
            return self.empty(Status.INFEASIBLE, np.inf, {}, "no hull holds the standstill")
        p = replace(self.problem, rules=self.problem.rules.within(window, self.places.cuts(window, self.n), hulls))
        left = max(self.remaining(), 0.0)
        # Only a trajectory better than the best kept one matters: the window's search prunes by it.
        known = self.best.objective if self.best is not None else np.inf
        r = self.solver(p, time_limit=left, gap=self.gap, cutoff=known, node_limit=budget)
        self.windows += 1
        self.nodes += r.nodes
        if r.status is Status.ERROR:
            return r
        if r.states is None and r.status is Status.INFEASIBLE:  # closed: nothing in it, or nothing better
            self.closed = min(self.closed, r.lower_bound)
            return r
        kept = r.states is not None and self.stop.kept_by(r.states)
        if kept and (self.best is None or r.objective < self.best.objective):
            self.best = r
        if r.status is Status.TIME_LIMIT:  # the search's own time is up
            self.status = Status.TIME_LIMIT
            self.push(r.lower_bound, window, None, budget)
        elif r.status is Status.NODE_LIMIT and budget == self.PROBE:  # bounded: back in the queue by it
            self.push(r.lower_bound, window, None, self.budget)
        elif r.status is Status.NODE_LIMIT and window.single:
            self.push(r.lower_bound, window, None, budget * self.GROWTH)
        elif r.status is Status.NODE_LIMIT:  # halves share more rows: their bounds are stronger
            for part in self.halves(window):
                self.push(r.lower_bound, part, None, budget)
        elif kept:
            self.closed = min(self.closed, r.lower_bound)
        else:
            self.push(r.lower_bound, window, r, budget)
        return r

    def push(self, bound: float, window: StopWindow, result: ProjectionResult | None, budget: int | None) -> None:
        heapq.heappush(self.heap, (bound, next(self.counter), window, result, budget))

    def lower(self) -> float:
        return min(self.closed, self.heap[0][0] if self.heap else np.inf)

    def halves(self, window: StopWindow) -> list[StopWindow]:
        """The window's two halves, each narrowed to its possible alternatives."""
        mid = (window.first + window.last) // 2
        parts = (self.trim(StopWindow(window.first, mid)), self.trim(StopWindow(mid + 1, window.last)))
        return [part for part in parts if part is not None]

    def trim(self, window: StopWindow) -> StopWindow | None:
        """The window narrowed to its possible alternatives (None if it has none): a narrower
        window shares more rows, so its bound is at least as strong, and it holds every
        alternative the set's hulls leave."""
        inside = np.flatnonzero(self.possible[window.first:window.last + 1])
        return StopWindow(window.first + int(inside[0]), window.first + int(inside[-1])) if len(inside) else None

    def run(self) -> ProjectionResult:
        window = self.trim(StopWindow(0, self.stop.never(self.n)))
        if window is None:  # no alternative meets the set's hulls
            return self.empty(Status.INFEASIBLE, np.inf, {"stop_windows": 0}, self.why_not())
        root = self.solve(window)
        if root.status is Status.ERROR:
            return root
        if root.status is Status.INFEASIBLE:  # even the weakest rows: the stop line's doing only if it cannot stop
            return root if self.crossed_by() is None else self.empty(Status.INFEASIBLE, np.inf, {}, self.why_not())
        self.budget = budget = max(self.FIRST_NODES, self.GROWTH * root.nodes)
        while self.heap and self.status is Status.OPTIMAL:
            if self.best is not None and relative_gap(self.best.objective, self.lower()) <= self.gap:
                break
            if self.remaining() <= 0:
                self.status = Status.TIME_LIMIT
                break
            bound, _, window, r, window_budget = heapq.heappop(self.heap)
            if self.best is not None and bound >= self.best.objective:
                self.closed = min(self.closed, bound)
                continue
            if r is None:  # queued with a bound only: solved now that it is the most promising
                got = self.solve(window, window_budget)
                if got.status is Status.ERROR:
                    return got
                continue
            for part, now in self.split(window, r.states):
                if now:
                    got = self.solve(part, budget)
                    if got.status is Status.ERROR:
                        return got
                else:
                    self.push(bound, part, None, self.PROBE)
        return self.result()

    def split(self, window: StopWindow, states: np.ndarray | None) -> list[tuple[StopWindow, bool]]:
        """The window's parts, each with whether to solve it now: the alternative that stands
        still just before the window's optimum crossed the line (now: the likely optimum, an
        incumbent early), and the rest in pieces no wider than the dwell, so that every piece's
        QPs hold a standstill (wider windows share none)."""
        if window.single or states is None:  # a single alternative's rows are the alternative: only the QP's
            return []  # tolerance gets here; no trajectory: the window ran out of time
        k = self.stop.crossing(states)
        guess = k - self.stop.dwell_steps if k is not None else window.first
        options = window.first + np.flatnonzero(self.possible[window.first:window.last + 1])
        guess = int(options[np.argmin(np.abs(options - guess))])  # the possible one of the window nearest it
        parts = [(StopWindow(guess, guess), True)]
        dwell = self.stop.dwell_steps
        for lo, hi in ((window.first, guess - 1), (guess + 1, window.last)):
            if lo <= hi:
                width = dwell if hi - lo + 1 > dwell else max((hi - lo + 2) // 2, 1)
                pieces = (self.trim(StopWindow(a, min(a + width - 1, hi))) for a in range(lo, hi + 1, width))
                parts += [(piece, False) for piece in pieces if piece is not None]
        return parts

    def result(self) -> ProjectionResult:
        seconds = time.perf_counter() - self.start
        stats = {"stop_windows": self.windows}
        lower = self.lower()
        if self.best is None:
            if self.status is Status.TIME_LIMIT:
                return self.empty(Status.TIME_LIMIT, lower, stats, f"no trajectory keeping the {self.stop.name} found in time")
            return self.empty(Status.INFEASIBLE, np.inf, stats, self.why_not())
        best = self.best
        lower = min(lower, best.objective)
        stats.update(best.stats, stop_windows=self.windows, stop_crossing=self.stop.crossing(best.states))
        return replace(best, status=self.status, lower_bound=lower, gap=relative_gap(best.objective, lower),
                       solve_seconds=seconds, nodes=self.nodes, stats=stats)

    def confirm(self, result: ProjectionResult, final: Solver) -> ProjectionResult:
        """The best trajectory's alternative (a single one: its rows are the alternative itself)
        solved by `final`; the bound is the least of the search's and `final`'s, each a proven
        bound of what it covers. Without a trajectory, or should `final` find none in the time
        left, the search's own result stands, marked as not confirmed."""
        if result.states is None or result.status is Status.ERROR:
            return result
        tau = self.stop.kept_as(result.states)
        single = StopWindow(tau, tau)
        alone = replace(self.problem, rules=self.problem.rules.within(single, self.places.cuts(single, self.n),
                                                                       self.places.hulls_of(single, self.n)))
        again = final(alone, time_limit=max(self.remaining(), self.CONFIRM_TIME), gap=self.gap)
        if again.states is None or not self.stop.kept_by(again.states):
            result.stats["confirmed"] = False
            return result
        lower = min(result.lower_bound, again.lower_bound)
        stats = {**again.stats, "stop_windows": result.stats.get("stop_windows"),
                 "stop_crossing": self.stop.crossing(again.states), "confirmed": True}
        status = result.status if again.status is Status.OPTIMAL else again.status
        return replace(again, status=status, lower_bound=lower, gap=relative_gap(again.objective, lower),
                       solve_seconds=time.perf_counter() - self.start, nodes=self.nodes + again.nodes,
                       formulation=self.formulation, stats=stats)

    def crossed_by(self) -> int | None:
        """The step by which the vehicle crosses the line whatever its controls (None if it can
        stop before it: with no bound on the controls it always can)."""
        if self.problem.u_max is None:
            return None
        never = self.stop.never(self.n)
        base = replace(self.problem, rules=self.problem.rules.within(StopWindow(never, never)))
        if base.qp.solve({}).ok:
            return None
        lo, hi = 0, self.n  # staying behind up to step lo is possible, up to hi is not
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if replace(base, reference=self.problem.reference[:mid + 1]).qp.solve({}).ok else (lo, mid)
        return hi

    def why_not(self) -> str:
        """Every alternative is infeasible: the dynamics alone cross the line (by which step),
        or the set's hulls are out of reach of every alternative."""
        k = self.crossed_by()
        if k is not None:
            speed = float(np.hypot(self.problem.reference[0, 1], self.problem.reference[0, 3]))
            gap = self.stop.offset - float(self.stop.normal @ self.problem.reference[0, [0, 2]])
            return (f"{STOP_MESSAGE} ({self.stop.name}): from x_0 ({speed:.2f} m/s, {gap:.2f} m before the line) "
                    f"the vehicle cannot stop before the line and crosses it by step {k}")
        return (f"{STOP_MESSAGE} ({self.stop.name}): no trajectory that stays behind the line, or stands still "
                "before it for the dwell, reaches the set's hulls at every enforced step")

    def empty(self, status: Status, lower: float, stats: dict, message: str) -> ProjectionResult:
        return ProjectionResult(status, float("nan"), lower, float("inf"), time.perf_counter() - self.start, self.nodes,
                                None, None, formulation=self.formulation, message=message, stats=stats)


PLACES_KEPT = 20000  # standing places (and the unions they come from) kept across problems
_places: KeptByIdentity[Polygon] = KeptByIdentity(PLACES_KEPT)


class StandingPlaces:
    """Where a vehicle standing at the stop line can be, given the set's hulls. Standing still,
    the position moves by at most the standstill speed times dt a step (the speed is below it at
    both ends of each step), so over the standing states first .. last every position lies in
    the stop zone within the drift of the whole standstill of the part of every enforced
    state's hulls in the zone: the standstill's *place*. A place that is empty rules the
    standstill out; one that is not gives a cut, the rows of its convex hull on every standing
    position. Both hold for every trajectory in the set's hulls that keeps the rule, so bounds
    stay proven bounds."""

    TOL = 1e-6  # m: the QPs' tolerance on hull and zone rows, and more
    # shapely's buffer is a polygon inside the true offset (16 segments a quarter circle); over
    # this factor it lies outside it
    CIRCUMSCRIBE = 1.0 / np.cos(np.pi / 64)

    def __init__(self, problem: ProjectionProblem):
        self.stop, self.dt = problem.rules.stop, problem.dynamics.dt
        self.zone = Polygon(self.stop.zone())
        self.enforced = set(problem.enforced)
        self.problem = problem
        # What the places depend on besides the hulls: shared by every problem with the same
        # line and step (an online projector's calls, whose sets are windows of one set's hulls).
        stop = self.stop
        self._key = (stop.a, stop.b, stop.direction, stop.distance, stop.standstill, self.dt)

    def _shared(self, what: str, hulls: tuple, build: Callable[[], Polygon]) -> Polygon:
        return _places.get((what, self._key, tuple(map(id, hulls))), hulls, build)

    def hulls(self, t: int):
        """The union of the hulls of enforced state t, grown by the QPs' tolerance."""
        hulls = self.problem.hulls(t)
        return self._shared("hulls", hulls, lambda: shapely.union_all([Polygon(h.vertices) for h in hulls]).buffer(self.TOL))

    def near(self, t: int, span: int):
        """State t's hulls in the zone, grown by what a standstill of `span` steps may drift."""
        drift = self.stop.standstill * self.dt * span * self.CIRCUMSCRIBE
        return self._shared(f"near {span}", self.problem.hulls(t),
                            lambda: self.hulls(t).intersection(self.zone).buffer(drift + self.TOL))

    def place(self, first: int, last: int):
        """The place of a standstill over the states first .. last."""
        states = sorted(self.enforced & set(range(first, last + 1)))
        return self._shared(f"place {last - first}", tuple(self.problem.hulls(t) for t in states),
                            lambda: self._place(states, last - first))

    def _place(self, states: list[int], span: int):
        place = self.zone
        for t in states:
            place = place.intersection(self.near(t, span))
            if place.is_empty:
                break
        return place

    def standing(self, window: StopWindow, n_steps: int) -> tuple[int, int] | None:
        """The standing states every alternative of `window` shares, first and last (None if none)."""
        still = self.stop.shared_standstill(n_steps, window)
        return (int(still[0]), int(still[-1])) if len(still) else None

    def hulls_of(self, window: StopWindow, n_steps: int) -> dict[int, tuple[int, ...]] | None:
        """For each enforced shared standing state, the hulls that meet the standstill's place:
        no other can hold a standing position."""
        states = self.standing(window, n_steps)
        if states is None:
            return None
        place = self.place(*states)
        return {t: tuple(j for j, h in enumerate(self.problem.hulls(t)) if Polygon(h.vertices).buffer(self.TOL).intersects(place))
                for t in sorted(self.enforced & set(range(states[0], states[1] + 1)))}

    def cuts(self, window: StopWindow, n_steps: int) -> StateRows | None:
        """The cut on the standing states every alternative of `window` shares (none if they share
        none, or the place is too thin to have an inside)."""
        states = self.standing(window, n_steps)
        if states is None:
            return None
        first, last = states
        hull = self.place(first, last).convex_hull
        if hull.geom_type != "Polygon" or hull.area <= 0:
            return None
        ring = shapely.geometry.polygon.orient(hull, 1.0).exterior.coords
        xy = np.asarray(ring)[:-1]
        edge = np.roll(xy, -1, axis=0) - xy
        normal = np.column_stack([edge[:, 1], -edge[:, 0]]) / np.linalg.norm(edge, axis=1, keepdims=True)  # outward
        rhs = np.einsum("ij,ij->i", normal, xy) + self.TOL
        m = last - first + 1  # the same rows at each standing state
        return StateRows(np.repeat(np.arange(first, last + 1), len(rhs)).astype(np.int64), np.tile(normal, (m, 1)),
                         np.zeros((m * len(rhs), 2)), np.tile(rhs, m), np.zeros(m * len(rhs), dtype=np.int64),
                         (self.stop.name,))


def possible_alternatives(problem: ProjectionProblem, places: StandingPlaces | None = None) -> np.ndarray:
    """For each alternative tau (0 .. never), whether the set's hulls leave it possible at all:
    standing still for the dwell from tau needs a place (`StandingPlaces`); staying behind the
    line needs a hull behind it at every enforced state, and a line the vehicle is at already
    rules it out (`StopLine.must_stand`). A necessary condition only (no QP, polygon tests per
    step): an impossible alternative's bound is infinite, so dropping it keeps every gap a
    certificate."""
    stop, n = problem.rules.stop, problem.n_steps
    never, dwell = stop.never(n), stop.dwell_steps
    places = places or StandingPlaces(problem)
    far, a, u, v = 1e5, np.asarray(stop.a), stop.tangent, stop.normal
    behind = Polygon([a - far * u, a + far * u, a + far * (u - v), a - far * (u + v)])  # the half-plane behind the line
    possible = np.zeros(never + 1, dtype=bool)
    for tau in range(never):
        possible[tau] = not places.place(tau, tau + dwell - 1).is_empty
    possible[never] = not stop.must_stand and all(places.hulls(t).intersects(behind) for t in places.enforced)
    return possible

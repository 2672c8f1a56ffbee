"""Rules of the road as constraints of the projection (docs/rules.md): linear rows on the states,
held at every node of the search, by every incumbent and in SCIP's model.

A speed limit v_max at state t becomes the rows of a regular polygon inscribed in the disc
|v_t| <= v_max: inside the polygon the speed is below the limit, whatever the direction, at the
price of the polygon's inradius (cos(pi / sides) of the limit) in the worst direction. Velocities
are differences of positions (v_t = (p_{t+1} - p_t) / dt), so each row couples two consecutive
positions and the QP stays banded.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field, replace
from enum import StrEnum
from functools import lru_cache

import numpy as np

SPEED_SIDES = 16  # sides of the polygon inside the speed disc (its inradius: 98 % of the limit)
SPEED_MARGIN = 1e-6  # m/s the polygon's corners stay below the limit: the QP's tolerance never breaks it


class RuleSet(StrEnum):
    """Which rules of the road a projection keeps."""

    NONE = "none"  # the paper's problem: wherever the humans were
    ROAD = "road"  # the map's speed limits (the recording's speedLimit where no sign says otherwise)


@lru_cache(maxsize=256)
def disc_polygon(radius: float, sides: int = SPEED_SIDES) -> tuple[np.ndarray, np.ndarray]:
    """Rows F v <= f of the regular polygon with its vertices on the circle |v| = radius (read
    only: one pair per radius is shared)."""
    angle = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    F = np.column_stack([np.cos(angle), np.sin(angle)])
    f = np.full(sides, radius * np.cos(np.pi / sides))
    F.flags.writeable = f.flags.writeable = False
    return F, f


@dataclass(frozen=True)
class StateRows:
    """Rows  pos . p_t + vel . v_t <= rhs  on the states x_t = (p_t, v_t); `rule` names each
    row's rule (an index into `names`)."""

    step: np.ndarray  # (m,) the state t of each row
    pos: np.ndarray  # (m, 2)
    vel: np.ndarray  # (m, 2)
    rhs: np.ndarray  # (m,)
    rule: np.ndarray  # (m,)
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.rhs)

    @staticmethod
    def concat(parts: list[StateRows]) -> StateRows:
        names, offset, rule = [], 0, []
        for p in parts:
            rule.append(p.rule + offset)
            names += p.names
            offset += len(p.names)
        if not parts:
            return StateRows(np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                             np.zeros(0, dtype=np.int64), ())
        return StateRows(np.concatenate([p.step for p in parts]), np.vstack([p.pos for p in parts]),
                         np.vstack([p.vel for p in parts]), np.concatenate([p.rhs for p in parts]),
                         np.concatenate(rule), tuple(names))

    @property
    def coefficients(self) -> np.ndarray:
        """(m, 4): each row's coefficients on its state [px, vx, py, vy]."""
        return np.column_stack([self.pos[:, 0], self.vel[:, 0], self.pos[:, 1], self.vel[:, 1]])

    def violations(self, states: np.ndarray) -> np.ndarray:
        """pos . p_t + vel . v_t - rhs per row, for states (N + 1, 4) [px, vx, py, vy]: <= 0 kept."""
        return np.einsum("ij,ij->i", self.coefficients, states[self.step]) - self.rhs


@dataclass(frozen=True)
class SpeedRule:
    """|v_t| <= limits[t] at every state t; past the end of `limits` its last value holds."""

    limits: tuple[float, ...]  # m/s, inf where no limit holds
    name: str = "speed limit"
    sides: int = SPEED_SIDES

    def limit(self, t: int) -> float:
        return self.limits[min(t, len(self.limits) - 1)]

    @property
    def label(self) -> str:
        """The rule in words, with its least limit."""
        finite = [v for v in self.limits if np.isfinite(v)]
        return f"{self.name} {min(finite):.2f} m/s" if finite else self.name

    def rows(self, n_steps: int) -> StateRows:
        return _speed_rows(self, n_steps)

    def _rows(self, n_steps: int) -> StateRows:
        steps = [t for t in range(n_steps + 1) if np.isfinite(self.limit(t))]
        parts = [disc_polygon(self.limit(t) - SPEED_MARGIN, self.sides) for t in steps]
        if not parts:
            return StateRows.concat([])
        F = np.vstack([p[0] for p in parts])
        return StateRows(np.repeat(np.array(steps, dtype=np.int64), self.sides), np.zeros_like(F), F,
                         np.concatenate([p[1] for p in parts]), np.zeros(len(F), dtype=np.int64), (self.label,))


@lru_cache(maxsize=64)
def _speed_rows(rule: SpeedRule, n_steps: int) -> StateRows:
    """A speed rule's rows, built once per horizon: every window of the stop rule's search has
    them (read only, like every StateRows)."""
    return rule._rows(n_steps)


STOP_MARGIN = 1e-4  # m the stop rows keep from the line and from the stop zone's edges: the monitor agrees


@dataclass(frozen=True)
class StopWindow:
    """The stop rule's alternatives a QP holds the common rows of: standing still from state
    tau for the dwell, then crossing, for every tau in [first, last]; tau = `StopLine.never(n)`
    is the alternative "the line is not crossed within the horizon"."""

    first: int
    last: int

    @property
    def single(self) -> bool:
        return self.first == self.last


@dataclass(frozen=True)
class StopLine:
    """A stop sign's line as the projection keeps it: a trajectory that crosses the line (the
    segment a-b, towards `direction`) must first stand still (speed below `standstill`) for
    `dwell_steps` states within `distance` before it; one that stays behind the line keeps it.

    The line's half-plane stands for the line: "behind" is n . p <= n . a with n the line's
    normal on the side the lane's traffic goes to. The rule is a disjunction over the start tau
    of the standstill (`StopWindow`); each alternative is linear rows on the states."""

    a: tuple[float, float]
    b: tuple[float, float]
    direction: tuple[float, float]  # the lane's way across the line
    dwell_steps: int
    standstill: float  # m/s
    distance: float  # m
    name: str = "stop sign"
    sides: int = SPEED_SIDES
    # The vehicle is at the line already: staying behind it without a standstill is no option
    # (a plan would slide along the line to its end instead of stopping at it).
    must_stand: bool = False

    @property
    def tangent(self) -> np.ndarray:
        t = np.subtract(self.b, self.a)
        return t / np.linalg.norm(t)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.subtract(self.b, self.a)))

    @property
    def normal(self) -> np.ndarray:
        t = self.tangent
        n = np.array([t[1], -t[0]])
        return n if n @ np.asarray(self.direction) > 0 else -n

    @property
    def offset(self) -> float:
        return float(self.normal @ np.asarray(self.a))

    def never(self, n_steps: int) -> int:
        """The alternative "not crossed within the horizon": one past the last standstill start."""
        return max(n_steps - self.dwell_steps + 2, 0)

    def ahead_of(self, p: np.ndarray, lateral_slack: float = 2.0) -> bool:
        """Whether a vehicle at p drives up to the line: behind it and beside the segment."""
        along = float(self.tangent @ (np.asarray(p) - np.asarray(self.a)))
        return (self.normal @ np.asarray(p) < self.offset - STOP_MARGIN
                and -lateral_slack <= along <= self.length + lateral_slack)

    def rows(self, n_steps: int, window: StopWindow) -> StateRows:
        """The rows every alternative of the window holds: behind the line up to the earliest
        crossing any of them allows, and standing still at the states all their standstills share."""
        behind_to = n_steps if window.first >= self.never(n_steps) else window.first + self.dwell_steps - 1
        return self._rows(np.arange(behind_to + 1), self.shared_standstill(n_steps, window))

    def shared_standstill(self, n_steps: int, window: StopWindow) -> np.ndarray:
        """The states every alternative of the window stands still at (none if they share none)."""
        if window.last >= self.never(n_steps):
            return np.arange(0)
        return np.arange(window.last, window.first + self.dwell_steps)

    def _rows(self, behind: np.ndarray, still: np.ndarray) -> StateRows:
        """Behind the line at the states `behind`; near it, beside the segment and standing at
        each state of `still` (the same rows at each, in that order)."""
        n, c, u = self.normal, self.offset, self.tangent
        a, b = np.asarray(self.a), np.asarray(self.b)
        F, f = disc_polygon(self.standstill - SPEED_MARGIN, self.sides)
        zero = np.zeros((1, 2))
        # per standing state: near the line, beside the segment, then the standstill polygon on v
        pos = np.vstack([-n, u, -u, np.zeros_like(F)])
        vel = np.vstack([zero, zero, zero, F])
        rhs = np.concatenate([np.array([-(c - self.distance), u @ b, -(u @ a)]) - STOP_MARGIN, f])
        k = len(rhs)
        return StateRows(np.concatenate([behind, np.repeat(still, k)]).astype(np.int64),
                         np.vstack([np.tile(n, (len(behind), 1)), np.tile(pos, (len(still), 1))]),
                         np.vstack([np.zeros((len(behind), 2)), np.tile(vel, (len(still), 1))]),
                         np.concatenate([np.full(len(behind), c - STOP_MARGIN), np.tile(rhs, len(still))]),
                         np.zeros(len(behind) + k * len(still), dtype=np.int64), (self.name,))

    def planned(self, setback: float, standstill: float) -> StopLine:
        """The line as a plan keeps it: `setback` m before the line itself, standing below
        `standstill` m/s, so that a plan executed with errors still keeps the line itself."""
        shift = -setback * self.normal
        return replace(self, a=tuple(np.add(self.a, shift)), b=tuple(np.add(self.b, shift)), standstill=standstill)

    def zone(self) -> np.ndarray:
        """Where a standstill counts: behind the line, within `distance` of it and beside the
        segment; (4, 2) corners, counter-clockwise or not."""
        shift = self.distance * self.normal
        return np.array([self.a, self.b, np.subtract(self.b, shift), np.subtract(self.a, shift)])

    def in_zone(self, p: np.ndarray) -> bool:
        """Whether the position p is where a standstill counts (`zone`)."""
        p = np.asarray(p)
        along = float(self.tangent @ (p - np.asarray(self.a)))
        behind = self.offset - float(self.normal @ p)
        return 0.0 <= behind <= self.distance and 0.0 <= along <= self.length

    def stands(self, state: np.ndarray, tol: float = 1e-7) -> bool:
        """Whether a state [px, vx, py, vy] stands still where a stop counts."""
        return bool(self._rows(np.arange(0), np.arange(1)).violations(np.asarray(state)[None]).max() <= tol)

    def crossing(self, states: np.ndarray, tol: float = 1e-7) -> int | None:
        """The first state past the line, as the rows see it (their margin included; None if
        the trajectory stays behind it)."""
        past = np.flatnonzero(states[:, [0, 2]] @ self.normal > self.offset - STOP_MARGIN + tol)
        return int(past[0]) if len(past) else None

    def kept_by(self, states: np.ndarray, tol: float = 1e-7) -> bool:
        """Whether the trajectory keeps the rule: some alternative's rows all hold, i.e. it
        stays behind the line, or stands still for the dwell before it first crosses."""
        return self.kept_as(states, tol) is not None

    def kept_as(self, states: np.ndarray, tol: float = 1e-7) -> int | None:
        """The alternative whose rows the trajectory keeps (`never` if it stays behind the line,
        else the latest standstill start before it first crosses), None if it keeps none."""
        k = self.crossing(states, tol)
        if k is None:
            return self.never(len(states) - 1)
        rows = self._rows(np.arange(0), np.arange(len(states)))
        standing = rows.violations(states).reshape(len(states), -1).max(axis=1) <= tol
        dwell = self.dwell_steps
        # a standstill run tau .. tau + dwell - 1 that ends before state k
        runs = np.convolve(standing[:k].astype(int), np.ones(dwell, dtype=int), mode="valid") if k >= dwell else []
        starts = np.flatnonzero(np.asarray(runs) == dwell)
        return int(starts[-1]) if len(starts) else None


@dataclass(frozen=True)
class ProjectionRules:
    """The rules a projection keeps (none by default: the paper's problem). With a stop line,
    `window` says which of its alternatives the QP holds the common rows of (all by default);
    `cuts` are rows the rules and the set's hulls imply for them, and `hulls` the hulls of a state
    that can hold it at all ({state: hull indices}; `stops.StandingPlaces`): no trajectory that
    keeps the rules in the set's hulls breaks them, and the searches are tighter."""

    speed: SpeedRule | None = None
    stop: StopLine | None = None
    window: StopWindow | None = None
    cuts: StateRows | None = None
    hulls: dict[int, tuple[int, ...]] | None = field(default=None, compare=False)
    # Braking for the lines of the other road users the vehicle keeps behind (a projection
    # among others: `interaction.braking_rows`), rows as they are.
    braking: StateRows | None = None
    _rows: dict = field(default_factory=dict, compare=False, repr=False)  # per horizon

    def __bool__(self) -> bool:
        return self.speed is not None or self.stop is not None or self.braking is not None

    def rows(self, n_steps: int) -> StateRows:
        if n_steps not in self._rows:
            parts = [self.speed.rows(n_steps)] if self.speed is not None else []
            if self.stop is not None:
                parts.append(self.stop.rows(n_steps, self.stop_window(n_steps)))
            if self.braking is not None:
                parts.append(self.braking)
            if self.cuts is not None:
                parts.append(self.cuts)
            self._rows[n_steps] = StateRows.concat(parts)
        return self._rows[n_steps]

    def stop_window(self, n_steps: int) -> StopWindow:
        return self.window or StopWindow(0, self.stop.never(n_steps))

    def within(self, window: StopWindow, cuts: StateRows | None = None,
               hulls: dict[int, tuple[int, ...]] | None = None) -> ProjectionRules:
        """The same rules with the stop line's alternatives narrowed to `window` (and the cuts
        and hulls that hold for those)."""
        return ProjectionRules(self.speed, self.stop, window, cuts, hulls, self.braking)

    def describe(self) -> str:
        parts = []
        if self.speed is not None:
            parts.append(self.speed.label)
        if self.stop is not None:
            parts.append(self.stop.name)
        if self.braking is not None:
            parts.append(self.braking.names[0])
        return " and ".join(parts) or "no rules"


@dataclass(frozen=True)
class SetRules:
    """The rules over a naturalistic set's steps, from which each projection into (a window of)
    the set gets its own: `step_limits[t]` is the most a vehicle in one of step t's hulls may
    drive (the least limit of the zones the hulls meet), `lowest` the least limit anywhere, for
    the states no hull confines (steps not enforced, steps past the set)."""

    step_limits: tuple[float, ...]
    lowest: float
    stops: tuple[StopLine, ...] = ()

    def for_problem(self, enforced: tuple[int, ...], n_steps: int, t0: int = 0,
                    start: np.ndarray | None = None) -> ProjectionRules:
        """The rules of a projection whose state t is the set's step t0 + t, from the position
        `start`: the stop line nearest ahead of it is the one it keeps (one per projection)."""
        on = set(enforced)
        limits = tuple(self.step_limits[t0 + t] if t in on and t0 + t < len(self.step_limits) else self.lowest
                       for t in range(n_steps + 1))
        speed = SpeedRule(limits) if any(np.isfinite(v) for v in limits) else None
        return ProjectionRules(speed, self.stop_ahead(start) if start is not None else None)

    def stop_ahead(self, position: np.ndarray, kept: Collection[StopLine] = ()) -> StopLine | None:
        """The nearest stop line the vehicle at `position` drives up to, of those not in `kept`."""
        ahead = [s for s in self.stops if s not in kept and s.ahead_of(position)]
        return min(ahead, key=lambda s: s.offset - s.normal @ position, default=None)

"""Rules of the road as constraints of the projection (docs/rules.md): linear rows on the states,
held at every node of the search, by every incumbent and in SCIP's model.

A speed limit v_max at state t becomes the rows of a regular polygon inscribed in the disc
|v_t| <= v_max: inside the polygon the speed is below the limit, whatever the direction, at the
price of the polygon's inradius (cos(pi / sides) of the limit) in the worst direction. Velocities
are differences of positions (v_t = (p_{t+1} - p_t) / dt), so each row couples two consecutive
positions and the QP stays banded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

SPEED_SIDES = 16  # sides of the polygon inside the speed disc (its inradius: 98 % of the limit)
SPEED_MARGIN = 1e-6  # m/s the polygon's corners stay below the limit: the QP's tolerance never breaks it


class RuleSet(StrEnum):
    """Which rules of the road a projection keeps."""

    NONE = "none"  # the paper's problem: wherever the humans were
    ROAD = "road"  # the map's speed limits (the recording's speedLimit where no sign says otherwise)


def disc_polygon(radius: float, sides: int = SPEED_SIDES) -> tuple[np.ndarray, np.ndarray]:
    """Rows F v <= f of the regular polygon with its vertices on the circle |v| = radius."""
    angle = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    F = np.column_stack([np.cos(angle), np.sin(angle)])
    return F, np.full(sides, radius * np.cos(np.pi / sides))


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

    def violations(self, states: np.ndarray) -> np.ndarray:
        """pos . p_t + vel . v_t - rhs per row, for states (N + 1, 4) [px, vx, py, vy]: <= 0 kept."""
        x = states[self.step]
        return (np.einsum("ij,ij->i", self.pos, x[:, [0, 2]]) + np.einsum("ij,ij->i", self.vel, x[:, [1, 3]])
                - self.rhs)


@dataclass(frozen=True)
class SpeedRule:
    """|v_t| <= limits[t] at every state t; past the end of `limits` its last value holds."""

    limits: tuple[float, ...]  # m/s, inf where no limit holds
    name: str = "speed limit"
    sides: int = SPEED_SIDES

    def limit(self, t: int) -> float:
        return self.limits[min(t, len(self.limits) - 1)]

    def rows(self, n_steps: int) -> StateRows:
        steps = [t for t in range(n_steps + 1) if np.isfinite(self.limit(t))]
        parts = [disc_polygon(self.limit(t) - SPEED_MARGIN, self.sides) for t in steps]
        if not parts:
            return StateRows.concat([])
        F = np.vstack([p[0] for p in parts])
        return StateRows(np.repeat(np.array(steps, dtype=np.int64), self.sides), np.zeros_like(F), F,
                         np.concatenate([p[1] for p in parts]), np.zeros(len(F), dtype=np.int64), (self.name,))


@dataclass(frozen=True)
class ProjectionRules:
    """The rules a projection keeps (none by default: the paper's problem)."""

    speed: SpeedRule | None = None
    _rows: dict = field(default_factory=dict, compare=False, repr=False)  # per horizon

    def __bool__(self) -> bool:
        return self.speed is not None

    def rows(self, n_steps: int) -> StateRows:
        if n_steps not in self._rows:
            parts = [self.speed.rows(n_steps)] if self.speed is not None else []
            self._rows[n_steps] = StateRows.concat(parts)
        return self._rows[n_steps]

    def describe(self) -> str:
        if self.speed is None:
            return "no rules"
        finite = [v for v in self.speed.limits if np.isfinite(v)]
        return f"{self.speed.name} {min(finite):.2f} m/s" if finite else "no rules"


@dataclass(frozen=True)
class SetRules:
    """The rules over a naturalistic set's steps, from which each projection into (a window of)
    the set gets its own: `step_limits[t]` is the most a vehicle in one of step t's hulls may
    drive (the least limit of the zones the hulls meet), `lowest` the least limit anywhere, for
    the states no hull confines (steps not enforced, steps past the set)."""

    step_limits: tuple[float, ...]
    lowest: float

    def for_problem(self, enforced: tuple[int, ...], n_steps: int, t0: int = 0) -> ProjectionRules:
        """The rules of a projection whose state t is the set's step t0 + t."""
        on = set(enforced)
        limits = tuple(self.step_limits[t0 + t] if t in on and t0 + t < len(self.step_limits) else self.lowest
                       for t in range(n_steps + 1))
        finite = [v for v in limits if np.isfinite(v)]
        if not finite:
            return ProjectionRules()
        return ProjectionRules(SpeedRule(limits, f"speed limit {min(finite):.2f} m/s"))

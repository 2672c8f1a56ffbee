"""The interaction context of a planned drive, from the other road users' current states
(docs/interaction.md, "In the planning loop").

The others are predicted at constant velocity over the plan and the critical gap after it; the
ego drives its expected way (its previous plan, or the reference at the first call), and on past
its end along the nearest human's recorded path; and each step of the plan gets the label the
recordings' humans got in the same situation (`natproj_core.data.context.Scene`, the same
rules). The projection then holds that step to the set of its context.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from natproj_core.common.errors import InputError
from natproj_core.data.context import UNDER_WAY, Context, ContextRules, Label, Scene
from natproj_core.sets.natset import NatSet

EGO = -1  # the ego's track id in the scene of a call
EGO_LENGTH = 4.5  # m: a passenger car, as long as most of the recordings' vehicles
YIELDS = (Context.YIELDING_PEDESTRIAN, Context.YIELDING_VEHICLE)
DEFAULT_LENGTH = {"pedestrian": 0.5, "bicycle": 1.8}  # m, for road users given without one; else EGO_LENGTH


@dataclass(frozen=True)
class RoadUser:
    """Another road user as the planner sees it now: `state` is [px, vx, py, vy]; `heading` (rad)
    where its velocity says too little (standing), else the velocity's direction."""

    id: int
    agent_class: str
    state: np.ndarray
    length: float | None = None
    heading: float | None = None

    def __post_init__(self):
        state = np.asarray(self.state, dtype=float)
        if state.shape != (4,) or not np.isfinite(state).all():
            raise InputError(f"road user {self.id}: state must be 4 finite numbers [px, vx, py, vy], got {self.state!r}")
        if self.id == EGO:
            raise InputError(f"road user id {EGO} is the ego's")
        object.__setattr__(self, "state", state)

    @property
    def size(self) -> float:
        return self.length if self.length is not None else DEFAULT_LENGTH.get(self.agent_class, EGO_LENGTH)

    def direction(self) -> float:
        vx, vy = self.state[1], self.state[3]
        if self.heading is not None and np.hypot(vx, vy) < 0.5:
            return self.heading
        return float(np.arctan2(vy, vx)) if np.hypot(vx, vy) > 0 else (self.heading or 0.0)


def _rows(track: int, agent_class: str, xy: np.ndarray, v: np.ndarray, heading: np.ndarray, length: float) -> pd.DataFrame:
    return pd.DataFrame({"track_id": track, "frame": np.arange(len(xy)), "agent_class": agent_class, "x": xy[:, 0],
                         "y": xy[:, 1], "vx": v[:, 0], "vy": v[:, 1], "heading": np.degrees(heading), "length": length})


def headings(states: np.ndarray, hint: float | None = None) -> np.ndarray:
    """The direction of travel at each row of (n, 4) states: the velocity's, and where standing
    the last moving row's before it (the first's after it, or `hint` if none moves)."""
    v = states[:, [1, 3]]
    heading = np.arctan2(v[:, 1], v[:, 0])
    moving = np.hypot(v[:, 0], v[:, 1]) > 0.1
    if not moving.any():
        return np.full(len(states), hint if hint is not None else heading[0])
    heading = heading[np.maximum.accumulate(np.where(moving, np.arange(len(v)), 0))]
    heading[: np.argmax(moving)] = heading[np.argmax(moving)]
    return heading


class ContextSelector:
    """Each step's context of a planned drive among predicted road users. `paths`: the
    recorded paths of the set's humans, (n, 2) each, along which the ego's way goes on past its
    plan (else on a straight line, which on a bend runs across other lanes)."""

    def __init__(self, dt: float, rules: ContextRules = ContextRules(), ego_length: float = EGO_LENGTH,
                 paths: Sequence[np.ndarray] = ()):
        self.dt, self.rules, self.ego_length = dt, rules, ego_length
        self.paths = [np.asarray(p, dtype=float) for p in paths if len(p) >= 2]
        if self.paths:
            self._points = np.vstack(self.paths)
            self._owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(self.paths)])
            self._index = np.concatenate([np.arange(len(p)) for p in self.paths])
            ahead = [np.gradient(p, axis=0) for p in self.paths]
            self._direction = np.arctan2(*np.vstack(ahead).T[::-1])

    def beyond(self, end: np.ndarray, heading: float) -> np.ndarray | None:
        """The way on from `end` heading `heading`: the rest of the nearest recorded path going
        that way, as far as conflicts are looked for."""
        if not self.paths:
            return None
        same = np.cos(self._direction - heading) >= np.cos(np.radians(self.rules.same_way))
        if not same.any():
            return None
        d = np.where(same, np.linalg.norm(self._points - end, axis=1), np.inf)
        i = int(np.argmin(d))
        path = self.paths[self._owner[i]][self._index[i] + 1:]
        s = np.cumsum(np.linalg.norm(np.diff(np.vstack([end, path]), axis=0), axis=1))
        return path[s <= self.rules.conflict_ahead + self.ego_length]

    def scene(self, reference: np.ndarray, others: Sequence[RoadUser], hint: float | None = None) -> Scene:
        """The call's scene: the ego along `reference` (its expected states) and on past it, the
        others at constant velocity for as long and the critical gap more."""
        n = len(reference) + int(np.ceil(self.rules.critical_gap / self.dt))
        xy, v = reference[:, [0, 2]], reference[:, [1, 3]]
        heading = headings(reference, hint)
        parts = [_rows(EGO, "car", xy, v, heading, self.ego_length)]
        t = np.arange(n)[:, None] * self.dt
        for u in others:
            p, vel = u.state[[0, 2]], u.state[[1, 3]]
            parts.append(_rows(u.id, u.agent_class, p + t * vel, np.repeat(vel[None], n, axis=0),
                               np.full(n, u.direction()), u.size))
        beyond = self.beyond(xy[-1], float(heading[-1]))
        return Scene(pd.concat(parts, ignore_index=True), 1.0 / self.dt, self.rules,
                     None if beyond is None else {EGO: beyond}, lag=self.rules.plan_lag)

    def contexts(self, reference: np.ndarray, others: Sequence[RoadUser], hint: float | None = None) -> list[Context]:
        """The context at each row of `reference` ((n, 4) expected states, row 0 now; `hint`:
        the heading where none of them moves). A yield holds on the rows after it while its road
        user is still in the way: a way that runs on past a pedestrian the ego would stop for
        would call it free there."""
        if not others:
            return [Context.FREE] * len(reference)
        scene = self.scene(reference, others, hint)
        labels = [scene.label(EGO, k) for k in range(len(reference))]
        by_id = {u.id: u for u in others}
        out, held, since = [], None, 0
        for k, label in enumerate(labels):
            if label.context in YIELDS:
                held, since = label, k
            elif held is not None and self._in_the_way(held, by_id[held.other], reference, since, k):
                label = held
            else:
                held = None
            out.append(label.context)
        return out

    def _in_the_way(self, held: Label, other: RoadUser, reference: np.ndarray, since: int, k: int) -> bool:
        """Whether the road user the ego yielded to at row `since` is still in its way at row k:
        a pedestrian on the ego's path ahead of where it yielded, a vehicle not yet past the
        conflict (its time to arrive, then its length and the clearance either side at its speed)."""
        later = (k - since) * self.dt
        if held.context is Context.YIELDING_PEDESTRIAN:
            at = other.state[[0, 2]] + (k * self.dt) * other.state[[1, 3]]
            return bool(np.min(np.linalg.norm(reference[since:, [0, 2]] - at, axis=1)) <= self.rules.path_half_width)
        speed = max(float(np.hypot(other.state[1], other.state[3])), UNDER_WAY)
        return later <= held.time_to_arrive + (other.size + 2 * self.rules.conflict_clearance) / speed


BEHIND = 1.0  # m: a context's hull wholly this far behind the ego (along its heading) is a place it has passed


class InteractionSets:
    """The sets a projector picks from per step: each context's set over the unconditioned
    set's steps (a context without one uses the unconditioned set), and the labels' rules.

    A context's hulls wholly behind the ego are left out of a call: the humans in that context
    at that time stood where the ego has already passed (it is on the ring while they still
    waited at the entry), and holding it there would pull it back. Where none is left, the step
    is the unconditioned set's."""

    def __init__(self, sets: Mapping[str, NatSet], selector: ContextSelector):
        self.sets, self.selector = dict(sets), selector
        # Each kept subset of a step's hulls is one tuple for good: the engine caches relaxed
        # regions by the identity of a step's hull tuple, and warm starts compare it.
        self._kept: dict[tuple[str, int, bytes], tuple] = {}

    def window(self, base: NatSet, t0: int, contexts: Sequence[Context], position: np.ndarray,
               heading: float) -> NatSet:
        """The steps t0 .. t0 + len(contexts) - 1, each from its context's set, for an ego at
        `position` heading `heading` (rad)."""
        d = np.array([np.cos(heading), np.sin(heading)])
        steps = []
        for k, c in enumerate(contexts):
            t = t0 + k
            own = self.sets.get(c.value)
            if own is None or t >= own.horizon:
                steps.append(base.steps[t])
                continue
            hulls = own.steps[t]
            ahead = np.array([float(((h.vertices - position) @ d).max()) >= -BEHIND for h in hulls])
            if ahead.all():
                steps.append(hulls)
            elif not ahead.any():
                steps.append(base.steps[t])
            else:
                key = (c.value, t, ahead.tobytes())
                steps.append(self._kept.setdefault(key, tuple(h for h, a in zip(hulls, ahead) if a)))
        return NatSet(tuple(steps))

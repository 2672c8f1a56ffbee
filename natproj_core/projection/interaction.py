"""The interaction context of a planned drive, from the other road users' current states
(docs/interaction.md, "In the planning loop").

The others are predicted at constant velocity over the plan and the critical gap after it; the
ego drives its expected way (its previous plan, or the reference at the first call), and on past
its end along the nearest human's recorded path; and each step of the plan gets the label the
recordings' humans got in the same situation (`natproj_core.data.context.Scene`, the same
rules). The projection then holds that step to the set of its context, cut to the near side of
a line before the road user behind it (`Situation`, `Limit`): the sets say where humans in that
situation were, the line where this one road user is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from natproj_core.common.errors import InputError
from natproj_core.data.context import ROAD_VEHICLES, UNDER_WAY, Context, ContextRules, Label, Scene, Track
from natproj_core.projection.rules import StateRows
from natproj_core.sets.hulls import Hull, from_vertices
from natproj_core.sets.natset import NatSet

EGO = -1  # the ego's track id in the scene of a call
EGO_LENGTH = 4.5  # m: a passenger car, as long as most of the recordings' vehicles
YIELDS = (Context.YIELDING_PEDESTRIAN, Context.YIELDING_VEHICLE)
LABEL_EVERY = 0.25  # s between the labelled rows of a plan; a row between takes the label before it
STANDSTILL_GAP = 2.0  # m bumper to bumper behind a leader: the gap people keep in a queue
PEDESTRIAN_ROOM = 1.0  # m between a pedestrian's side of the ego's path and its front
HOLD_SLACK = 0.1  # m an ego past a line, short of what it keeps clear of, may still creep (its disturbance)
DEFAULT_LENGTH = {"pedestrian": 0.5, "bicycle": 1.8}  # m, for road users given without one; else EGO_LENGTH
BRAKING = 3.0  # m/s^2 the ego brakes at, at most, to stop behind a line: a comfortable stop, as people make at a crossing
# m/s: the speeds at which the braking rows touch the curve v = sqrt(2 BRAKING d); between and
# below them the rows allow a little more (at the line itself, half the least of them).
BRAKING_TANGENTS = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
MIN_ROOM = 0.05  # m: the least distance to a line the braking to it is reckoned over
PULL_AWAY = 3.0  # m/s^2 the ego speeds up at, at most, where it keeps behind a line: as people pull away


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


@dataclass(frozen=True)
class Limit:
    """A line across the ego's way its centre keeps behind at one step: normal . y <= offset;
    `edge` is the normal's offset of what it keeps clear of (the conflict area's near edge, the
    pedestrian's side of the path, the leader's rear)."""

    normal: np.ndarray
    offset: float
    edge: float
    clears: bool = True  # an ego already at the edge goes on (a conflict); a leader's rear is never passed
    speed: float = 0.0  # m/s the line itself moves along its normal (a leader's rear moves with it)

    @classmethod
    def behind(cls, edge: np.ndarray, ahead: np.ndarray, room: float, clears: bool = True, speed: float = 0.0) -> "Limit":
        at = float(edge @ ahead)
        return cls(ahead, at - room, at, clears, speed)

    def keeps(self, y: np.ndarray) -> bool:
        return float(self.normal @ y) <= self.offset

    def from_here(self, y: np.ndarray, half: float) -> "Limit | None":
        """This line for an ego at the positions `y` ((m, 2): now, and at the next step, which
        the current state fixes; `half` its half length): itself if the ego stays behind it;
        where the ego gets to if it passes the line but its front is not yet at the edge, or
        behind a leader at all (it stands there: a line behind the next step's position would
        have it drive backwards); None once its front is at a conflict's edge (it is in the
        conflict: it clears it)."""
        here = float((np.atleast_2d(y) @ self.normal).max())
        if here <= self.offset:
            return self
        if here + half < self.edge or not self.clears:
            return Limit(self.normal, here + HOLD_SLACK, self.edge, self.clears, self.speed)
        return None

    def braking_rows(self, braking: float, at_most: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, rhs) of the rows that keep the ego behind the line, its speed towards the
        line within what braking at `braking` takes off before it, and within `at_most`:
        n . p <= offset, n . v <= speed + sqrt(2 braking d) (d the distance to the line, as the
        tangents of that concave curve at `BRAKING_TANGENTS`) and n . v <= at_most."""
        v = np.asarray(BRAKING_TANGENTS)
        slope = braking / v
        pos = np.vstack([self.normal, slope[:, None] * self.normal, np.zeros(2)])
        vel = np.vstack([np.zeros(2), np.tile(self.normal, (len(v) + 1, 1))])
        return pos, vel, np.concatenate([[self.offset], self.speed + 0.5 * v + slope * self.offset, [at_most]])

    def braking_from(self, x0: np.ndarray, ahead: float) -> float:
        """The deceleration (m/s^2) the ego at state x0 brakes at for this line, `ahead` s from
        now: BRAKING, or harder if it comes too fast to stop so (a plan then brakes evenly from
        now on, instead of all at once at its first step)."""
        towards = float(self.normal @ x0[[1, 3]]) - self.speed
        room = self.offset - ahead * self.speed - float(self.normal @ x0[[0, 2]])
        if towards <= 0:
            return BRAKING
        return max(BRAKING, towards**2 / (2 * max(room, MIN_ROOM)))


@dataclass(frozen=True)
class Situation:
    """One step of a planned drive: its context, and the line the ego keeps behind (None: none)."""

    context: Context
    limit: Limit | None = None


def braking_rows(situations: Sequence[Situation], x0: np.ndarray, dt: float) -> StateRows | None:
    """The braking rows (`Limit.braking_rows`) of every state from 1 on whose situation has a
    line, for an ego at state x0 (state 0 is the ego's own: nothing can change it): a plan that
    must stop behind a line brakes for it in time, instead of tracking its reference up to the
    line and stopping dead there, and gains speed towards it at PULL_AWAY at most, instead of
    leaping ahead first (the dynamics bound no acceleration: a plan that keeps to the braking
    curve alone comes as near the line as soon as it can). The lines are rows too, so that a
    plan that keeps the rules alone (the set and the lines conflict) still keeps them. None if
    no state has a line."""
    parts = [(k, s.limit.braking_rows(s.limit.braking_from(x0, k * dt),
                                      max(float(s.limit.normal @ x0[[1, 3]]), 0.0) + PULL_AWAY * k * dt))
             for k, s in enumerate(situations) if k >= 1 and s.limit is not None]
    if not parts:
        return None
    n = len(BRAKING_TANGENTS) + 2
    return StateRows(np.repeat(np.array([k for k, _ in parts], dtype=np.int64), n),
                     np.vstack([p[0] for _, p in parts]), np.vstack([p[1] for _, p in parts]),
                     np.concatenate([p[2] for _, p in parts]), np.zeros(n * len(parts), dtype=np.int64),
                     ("braking for a line",))


def _unit(heading: float) -> np.ndarray:
    return np.array([np.cos(heading), np.sin(heading)])


def _arc(way: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(way, axis=0), axis=1))])


def _along(way: np.ndarray, s: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
    """The point of the polyline `way` (arc lengths `s`) at arc length `at` (clamped), and its direction."""
    at = float(np.clip(at, 0.0, s[-1]))
    i = int(np.clip(np.searchsorted(s, at, side="right") - 1, 0, len(way) - 2))
    seg = way[i + 1] - way[i]
    length = float(np.linalg.norm(seg))
    if length == 0:
        return way[i], np.array([1.0, 0.0])
    return way[i] + (at - s[i]) / length * seg, seg / length


def headings(states: np.ndarray, hint: float | None = None) -> np.ndarray:
    """The direction of travel at each row of (n, 4) states: the velocity's, and where slower
    than UNDER_WAY the last row's under way before it (the first's after it, or `hint` if none
    is under way). A car creeps where it points; the double integrator's creep may go sideways
    (a plan braked along a line's normal keeps its speed across it), and that creep's direction
    would turn the labels' view of who is ahead."""
    v = states[:, [1, 3]]
    heading = np.arctan2(v[:, 1], v[:, 0])
    moving = np.hypot(v[:, 0], v[:, 1]) >= UNDER_WAY
    if not moving.any():
        return np.full(len(states), hint if hint is not None else heading[0])
    heading = heading[np.maximum.accumulate(np.where(moving, np.arange(len(v)), 0))]
    heading[: np.argmax(moving)] = heading[np.argmax(moving)]
    return heading


class ContextSelector:
    """Each step's context of a planned drive among predicted road users. `paths`: the
    recorded paths of the set's humans, (n, 2) each, along which the ego's way goes on past its
    plan (else on a straight line, which on a bend runs across other lanes).

    A drive keeps to the path it went on along at the call before while that still passes by
    its plan's end (`route`; `reset` forgets it): where paths part (an intersection's entry,
    which the humans left straight on or turning) the nearest alone would switch from call to
    call, and with it where a pedestrian crosses the way ahead."""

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
        self.route: int | None = None  # the path the drive's way went on along at the last call

    def reset(self) -> None:
        """Forget the route (a new drive)."""
        self.route = None

    def beyond(self, end: np.ndarray, heading: float) -> np.ndarray | None:
        """The way on from `end` heading `heading`: the rest of the route's recorded path if it
        passes within a lane's half width of `end` going that way, else of the nearest path
        that does go that way within a lane's width (the new route), as far as conflicts are
        looked for; None if no path does."""
        if not self.paths:
            return None
        same = np.cos(self._direction - heading) >= np.cos(np.radians(self.rules.same_way))
        if not same.any():
            self.route = None
            return None
        d = np.where(same, np.linalg.norm(self._points - end, axis=1), np.inf)
        if self.route is not None:
            kept = np.where(self._owner == self.route, d, np.inf)
            if kept.min() <= self.rules.lane_half_width:
                d = kept
        i = int(np.argmin(d))
        if d[i] > 2 * self.rules.lane_half_width:
            self.route = None
            return None
        self.route = int(self._owner[i])
        path = self.paths[self._owner[i]][self._index[i] + 1:]
        s = np.cumsum(np.linalg.norm(np.diff(np.vstack([end, path]), axis=0), axis=1))
        return path[s <= self.rules.conflict_ahead + self.ego_length]

    def scene(self, reference: np.ndarray, others: Sequence[RoadUser], hint: float | None = None) -> Scene:
        """The call's scene: the ego along `reference` (its expected states) and on past it, the
        others at constant velocity for as long and the critical gap more."""
        n = len(reference) + int(np.ceil(self.rules.critical_gap / self.dt))
        xy, v = reference[:, [0, 2]], reference[:, [1, 3]]
        heading = headings(reference, hint)
        beyond = self.beyond(xy[-1], float(heading[-1]))
        vehicles = {EGO: Track(0, xy, heading, np.hypot(v[:, 0], v[:, 1]), self.ego_length, beyond)}
        t = np.arange(n)[:, None] * self.dt
        walkers = []
        for u in others:
            p, vel = u.state[[0, 2]], u.state[[1, 3]]
            if u.agent_class in ROAD_VEHICLES:
                vehicles[u.id] = Track(0, p + t * vel, np.full(n, u.direction()), np.full(n, float(np.hypot(*vel))), u.size)
            elif u.agent_class == "pedestrian":
                walkers.append(np.column_stack([np.full(n, u.id), p + t * vel, np.repeat(vel[None], n, axis=0)]))
        pedestrians = {f: rows for f, rows in enumerate(np.stack(walkers, axis=1))} if walkers else {}
        return Scene.planned(vehicles, pedestrians, 1.0 / self.dt, self.rules, lag=self.rules.plan_lag)

    def contexts(self, reference: np.ndarray, others: Sequence[RoadUser], hint: float | None = None) -> list[Context]:
        """The context at each row of `reference` ((n, 4) expected states, row 0 now; `hint`:
        the heading where none of them moves)."""
        return [s.context for s in self.situations(reference, others, hint)]

    def situations(self, reference: np.ndarray, others: Sequence[RoadUser], hint: float | None = None) -> list[Situation]:
        """Each row's context and the line the ego keeps behind then. A yield holds on the rows
        after it while its road user is still in the way: a way that runs on past a pedestrian
        the ego would stop for would call it free there."""
        if not others:
            return [Situation(Context.FREE)] * len(reference)
        scene = self.scene(reference, others, hint)
        way = scene.way_ahead(EGO, 0)
        every = max(int(round(LABEL_EVERY / self.dt)), 1)
        labelled = {k: scene.label(EGO, k) for k in range(0, len(reference), every)}
        # Every vehicle the ego yields to keeps it out of its conflict area, not the soonest alone.
        entries = {k: min(c.entry for c in scene.yields(EGO, k)) for k, lb in labelled.items()
                   if lb.context is Context.YIELDING_VEHICLE}
        labels = [labelled[k - k % every] for k in range(len(reference))]
        by_id = {u.id: u for u in others}
        half = 0.5 * self.ego_length
        now = np.vstack([reference[0, [0, 2]], reference[0, [0, 2]] + self.dt * reference[0, [1, 3]]])
        s = _arc(way)
        # A yield to a vehicle keeps one line while it holds (its conflict area's edge): made once.
        lines: dict[tuple[int, int], Limit | None] = {}
        out, hold = [], None  # hold: the label that holds, the row it was made at, the yield's entry
        for k, raw in enumerate(labels):
            if raw.context in YIELDS:
                if hold is None or hold[0] is not raw:
                    hold = (raw, k, entries.get(k - k % every, raw.entry))
            elif raw.context is Context.FOLLOWING:
                if hold is None or (hold[0] is not raw and not self._holds(hold, by_id, reference, k, yields_only=True)):
                    hold = (raw, k, np.nan)
            elif hold is not None and not self._holds(hold, by_id, reference, k):
                hold = None
            label, at, entry = hold if hold is not None else (raw, k, np.nan)
            if label.context is Context.YIELDING_VEHICLE:
                key = (id(label), at)
                if key not in lines:
                    lines[key] = self._limit(label, by_id.get(label.other), reference, way, s, at, k, entry)
                limit = lines[key]
            else:
                limit = self._limit(label, by_id.get(label.other), reference, way, s, at, k, entry)
            out.append(Situation(label.context, None if limit is None else limit.from_here(now, half)))
        return out

    def _holds(self, hold: tuple, by_id: dict, reference: np.ndarray, k: int, yields_only: bool = False) -> bool:
        """Whether a label made at an earlier row still holds at row k: a leader for the rest of
        the plan (the reference may run past it), a yield while its road user is in the way."""
        label, at, _ = hold
        if label.context is Context.FOLLOWING:
            return not yields_only
        return self._in_the_way(label, by_id[label.other], reference, at, k)

    def _limit(self, label: Label, other: RoadUser | None, reference: np.ndarray, way: np.ndarray, s: np.ndarray,
               at: int, k: int, entry: float) -> Limit | None:
        """The line the ego's centre keeps behind at row k for the road user of `label` (as
        labelled at row `at`; `s`: the arc length along `way`): a leader's rear and the
        standstill gap; a pedestrian's place and room for them; the conflict area (where the
        other's way comes within the clearance of the ego's; of every vehicle yielded to,
        `entry` the nearest) with the ego's front, the same at every row."""
        if other is None or label.context is Context.FREE:
            return None
        half = 0.5 * self.ego_length
        if label.context is Context.FOLLOWING:
            d = _unit(other.direction())
            p = other.state[[0, 2]] + (k * self.dt) * other.state[[1, 3]]
            return Limit.behind(p - 0.5 * other.size * d, d, STANDSTILL_GAP + half, clears=False,
                                speed=max(float(d @ other.state[[1, 3]]), 0.0))
        here = float(s[int(np.argmin(np.linalg.norm(way - reference[at, [0, 2]], axis=1)))])
        if label.context is Context.YIELDING_PEDESTRIAN:
            p = other.state[[0, 2]] + (k * self.dt) * other.state[[1, 3]]
            c, d = _along(way, s, float(s[int(np.argmin(np.linalg.norm(way - p, axis=1)))]))
            return Limit.behind(c - self.rules.path_half_width * d, d, PEDESTRIAN_ROOM + half)
        at_conflict = here + half + (entry if np.isfinite(entry) else label.distance)  # the conflict area's near edge
        if at_conflict > s[-1]:
            return None  # past the way the labels looked at: far off
        c, d = _along(way, s, at_conflict)
        return Limit.behind(c, d, half)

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
# Where the ego can be t s from now: within REACH_MARGIN + REACH_ACCEL t^2 / 2 of where it gets to coasting.
REACH_MARGIN = 0.25  # m
REACH_ACCEL = 4.0  # m/s^2: brisk but ordinary speeding up or braking


@dataclass(frozen=True)
class Reach:
    """Where an ego at `state` [px, vx, py, vy] can be `later` s on (`REACH_ACCEL`)."""

    state: np.ndarray
    later: float

    @property
    def centre(self) -> np.ndarray:
        return self.state[[0, 2]] + self.later * self.state[[1, 3]]

    @property
    def radius(self) -> float:
        return REACH_MARGIN + 0.5 * REACH_ACCEL * self.later**2

    def any(self, hulls: Sequence[Hull]) -> bool:
        return any(h.distance(self.centre) <= self.radius for h in hulls)

    def hull(self) -> Hull:
        """The octagon round the disc of reach."""
        angles = np.arange(8) * (np.pi / 4) + np.pi / 8
        r = self.radius / np.cos(np.pi / 8)
        return from_vertices(self.centre + r * np.column_stack([np.cos(angles), np.sin(angles)]))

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

    def start(self, base: NatSet, t0: int, x0: np.ndarray, ahead: int) -> int:
        """The step of the set a call at step t0 starts its window at: t0, or if the ego at state
        x0 cannot reach the set `ahead` steps on, the latest step before t0 from which it can
        (t0 if none): an ego that waited longer than the humans did is where they were earlier;
        held to the set of the clock, it would leap to where they had got by then."""
        reach = Reach(x0, ahead * self.selector.dt)
        for s in range(min(t0, base.horizon - 1 - ahead), -1, -1):
            if reach.any(base.steps[s + ahead]):
                return s
        return t0

    def window(self, base: NatSet, t0: int, situations: Sequence[Situation], x0: np.ndarray,
               heading: float, ahead: int = 0) -> NatSet:
        """The steps t0 .. t0 + len(situations) - 1 for an ego at state `x0` heading `heading`
        (rad), each from its context's set and cut to the side of its line the ego keeps (where
        nothing is left, the step before's).

        From `ahead` steps on (the first enforced), the projection's dynamics bound no
        acceleration, so a step out of the ego's `Reach` would have the plan leap there: a
        context whose set is out of reach at its first step in the call takes the
        unconditioned set at all its steps (its humans waited at a crosswalk the ego is still
        coming up to, or went on while it waited), and a step still out of reach holds the ego
        to its reach alone (cut to the line): it rejoins the set where it can."""
        d = np.array([np.cos(heading), np.sin(heading)])
        position = x0[[0, 2]]
        usable: dict[Context, bool] = {}
        steps: list[tuple] = []
        for k, situation in enumerate(situations):
            context, reach = situation.context, Reach(x0, max(k, ahead) * self.selector.dt)
            if context not in usable:
                own, at = self.sets.get(context.value), t0 + max(k, ahead)
                usable[context] = own is None or at >= own.horizon or reach.any(own.steps[at])
            hulls = self._hulls(base, t0 + k, context, position, d) if usable[context] else base.steps[t0 + k]
            if k >= ahead and not reach.any(hulls):
                hulls = (reach.hull(),)
            if situation.limit is not None:
                kept = tuple(c for h in hulls if (c := h.clipped(situation.limit.normal, situation.limit.offset)) is not None)
                if len(kept) != len(hulls) or any(a is not b for a, b in zip(kept, hulls)):
                    hulls = kept or (steps[-1] if steps else hulls)
            steps.append(hulls)
        return NatSet(tuple(steps))

    def _hulls(self, base: NatSet, t: int, context: Context, position: np.ndarray, d: np.ndarray) -> tuple:
        own = self.sets.get(context.value)
        if own is None or t >= own.horizon:
            return base.steps[t]
        hulls = own.steps[t]
        ahead = np.array([float(((h.vertices - position) @ d).max()) >= -BEHIND for h in hulls])
        if ahead.all():
            return hulls
        if not ahead.any():
            return base.steps[t]
        return self._kept.setdefault((context.value, t, ahead.tobytes()), tuple(h for h, a in zip(hulls, ahead) if a))

"""Interaction contexts from a recording alone: for a vehicle at a frame, the road user that
constrains it, if any, and what kind of constraint that is (docs/interaction.md).

The recording holds where everyone went next (real data too), so the vehicle's own path ahead
is its recorded path, and another road user's way over the next seconds is its recorded way.
In the order they are tested:

* `following` — a vehicle ahead on the ego's path, driving its way, closer than
  `queue_gap` (a queue), or closer than `headway` seconds at the ego's speed;
* `yielding_pedestrian` — a pedestrian on the ego's path ahead, or walking into it from the
  side, within `crossing_ahead` of the ego's front;
* `yielding_vehicle` — a vehicle that reaches a conflict area of the ego's path ahead (within
  `conflict_clearance` of it, its centre or its rear end) within `critical_gap` seconds, and
  before the ego gets there;
* `free` — none of these.

Nothing here reads a simulator's record; the twin's stop causes are checked against it
(tests/test_context.py).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial.distance import cdist

from natproj_core.data.levelx import VEHICLE_CLASSES


class Context(enum.StrEnum):
    FREE = "free"
    FOLLOWING = "following"
    YIELDING_VEHICLE = "yielding_vehicle"
    YIELDING_PEDESTRIAN = "yielding_pedestrian"


@dataclass(frozen=True)
class ContextRules:
    """The thresholds of the labels (params.yaml's `context` section overrides them)."""

    # m bumper to bumper: a leader this close is followed whatever the speed (the standstill gap
    # people keep is 1.5 to 3 m; a queue's next car comes up at walking pace)
    queue_gap: float = 12.0
    headway: float = 3.0  # s: a leader within this time gap at the ego's speed is followed
    path_half_width: float = 1.5  # m either side of the ego's path that a pedestrian on it stands in
    # m either side of the ego's path within which a vehicle's centre is in the ego's lane: half
    # a lane and a little (drivers in one lane keep different lines, most on bends); the next
    # lane's traffic is a lane width away
    lane_half_width: float = 2.0
    same_way: float = 30.0  # deg; a vehicle heading within this of the ego (or of its path there) drives its way
    crossing_ahead: float = 16.0  # m ahead of the ego's front where a pedestrian it yields to may be
    crossing_reach: float = 20.0  # m to the side from which a pedestrian walking into the path counts
    walking: float = 0.3  # m/s towards the path above which a pedestrian is walking into it
    # Critical gaps people accept are at most about 7 s (a left turn from a minor road across a
    # two-way major road, HCM 2010); roundabout entries need less (docs/twin.md).
    critical_gap: float = 7.0  # s
    conflict_ahead: float = 50.0  # m of the ego's path ahead past its front where conflict areas lie
    conflict_clearance: float = 2.0  # m from the ego's path to another vehicle's centre or rear within which it is in the conflict area
    # s: online only (a planned drive's labels, natproj_core.projection.interaction): a plan's
    # arrival is not a recorded one, so a vehicle arriving up to this much after the plan still
    # counts as first; a recording's labels compare the arrivals as they were (0)
    plan_lag: float = 1.5
    step: float = 0.2  # s between the compared positions of another vehicle's way


UNDER_WAY = 1.0  # m/s; a vehicle faster than this is under way
ROAD_VEHICLES = VEHICLE_CLASSES | {"trailer", "bicycle"}  # what a vehicle follows or yields to on the road
LABEL_COLUMNS = ("context", "other_id", "distance", "time_to_arrive")


@dataclass(frozen=True)
class Track:
    """A vehicle as the labels see it: its poses frame by frame from frame0."""

    frame0: int
    xy: np.ndarray  # (n, 2) centre per frame from frame0
    heading: np.ndarray  # (n,) rad
    speed: np.ndarray  # (n,) m/s
    length: float
    beyond: np.ndarray | None = None  # (m, 2) the way on past the track's end, if known (a plan's)

    def at(self, frame: int) -> int | None:
        k = frame - self.frame0
        return k if 0 <= k < len(self.xy) else None


@dataclass(frozen=True)
class _Others:
    """The other vehicles on the map at one frame: their tracks, rows and poses."""

    ids: np.ndarray
    tracks: list[Track]
    at: list[int]
    xy: np.ndarray  # (m, 2)
    heading: np.ndarray  # (m,) rad
    length: np.ndarray  # (m,)


@dataclass(frozen=True)
class _Nearest:
    """For each of some points, the nearest point of a path: its index and distance."""

    index: np.ndarray
    distance: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray, path: np.ndarray) -> _Nearest:
        if not len(points):
            return cls(np.zeros(0, int), np.zeros(0))
        d = cdist(points, path)
        index = d.argmin(axis=1)
        return cls(index, d[np.arange(len(points)), index])


@dataclass(frozen=True)
class Label:
    """A vehicle's context at one frame and the road user behind it."""

    context: Context
    other: int = -1
    distance: float = np.nan  # m: the gap to the leader, or the ego's way to the conflict
    time_to_arrive: float = np.nan  # s: the leader's time headway, or the other's time to the conflict
    # m: a vehicle yielded to: the ego's way from its front to where the other's way (over the
    # critical gap) first comes within the clearance, the conflict area's near edge
    entry: float = np.nan


class Scene:
    """One recording as the labels look at it: every vehicle's recorded path and the
    pedestrians frame by frame."""

    def __init__(self, tracks: pd.DataFrame, frame_rate: float, rules: ContextRules = ContextRules(),
                 beyond: dict[int, np.ndarray] | None = None, lag: float = 0.0):
        """`beyond`: for some tracks, the way they go on past their last frame (else a straight
        line); `lag`: s after the ego's arrival that another's still counts as first (a plan's)."""
        self.rules, self.frame_rate, self.lag = rules, frame_rate, lag
        self._yields: dict[tuple[int, int], list[Label]] = {}
        t = tracks.sort_values(["track_id", "frame"])
        vehicles = t[t["agent_class"].isin(ROAD_VEHICLES)]
        beyond = beyond or {}
        self.vehicles = {int(k): Track(int(g["frame"].iloc[0]), g[["x", "y"]].to_numpy(float), np.radians(g["heading"].to_numpy(float)),
                                        np.hypot(g["vx"].to_numpy(float), g["vy"].to_numpy(float)),
                                        float(g["length"].iloc[0]), beyond.get(int(k)))
                         for k, g in vehicles.groupby("track_id")}
        self._peds = _by_frame(t[t["agent_class"] == "pedestrian"], ["track_id", "x", "y", "vx", "vy"])
        self._present = {f: rows[:, 0].astype(int) for f, rows in _by_frame(vehicles, ["track_id"]).items()}

    @classmethod
    def planned(cls, vehicles: dict[int, Track], pedestrians: dict[int, np.ndarray], frame_rate: float,
                rules: ContextRules = ContextRules(), lag: float = 0.0) -> Scene:
        """A scene made up, not recorded (a planned drive among predicted road users), from
        its vehicles and, per frame, its pedestrians' rows [track_id, x, y, vx, vy]."""
        scene = cls.__new__(cls)
        scene.rules, scene.frame_rate, scene.lag = rules, frame_rate, lag
        scene._yields = {}
        scene.vehicles, scene._peds = dict(vehicles), pedestrians
        ids = np.array(list(vehicles), dtype=int)
        first = np.array([t.frame0 for t in vehicles.values()])
        last = first + np.array([len(t.xy) for t in vehicles.values()])
        frames = range(int(first.min()), int(last.max())) if len(ids) else range(0)
        scene._present = {f: ids[(first <= f) & (f < last)] for f in frames}
        return scene

    def _at(self, track: int, frame: int) -> tuple[Track, int]:
        me = self.vehicles[track]
        k = me.at(frame)
        if k is None:
            raise KeyError(f"track {track} is not in the recording at frame {frame}")
        return me, k

    def label(self, ego: int, frame: int) -> Label:
        me, k = self._at(ego, frame)
        path, s, arrive = self._path_ahead(me, k)
        others = self._others(ego, frame)
        near = _Nearest.of(others.xy, path)
        leader = self._leader(me, k, others, near, s)
        if leader is not None and leader.distance < self.rules.queue_gap:
            return leader
        pedestrian = self._pedestrian(me, k, frame)
        if pedestrian is not None:
            return pedestrian
        found = self._found(ego, frame, me, k, others, near, path, s, arrive)
        if found:
            return found[0]
        return leader if leader is not None else Label(Context.FREE)

    def stop_label(self, ego: int, frame: int) -> Label:
        """A full stop's context (`frame`: its first standing frame): the label when the vehicle
        comes to rest, or, if that is free, when its driver decided to stop (the last frame before
        it under way, faster than UNDER_WAY): a vehicle that made a slow braker stop may have
        passed by the time they stand."""
        label = self.label(ego, frame)
        decided = self.decided(ego, frame)
        return self.label(ego, decided) if label.context is Context.FREE and decided is not None else label

    def decided(self, ego: int, frame: int) -> int | None:
        """The last frame before `frame` at which the vehicle was under way (faster than
        UNDER_WAY), None if it never was."""
        me = self.vehicles[ego]
        k = me.at(frame)
        moving = np.flatnonzero(me.speed[:k] > UNDER_WAY)
        return me.frame0 + int(moving[-1]) if len(moving) else None

    def way_ahead(self, track: int, frame: int) -> np.ndarray:
        """The centre points a vehicle drives over from `frame` on, as its labels see them."""
        return self._path_ahead(*self._at(track, frame))[0]

    def _path_ahead(self, me: Track, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The centre points the ego drives over from frame k on, up to conflict_ahead past its
        front, with their arc length from its centre and the frames after k it gets there (inf past
        the track's end: on its `beyond`, then on a straight line)."""
        later = me.xy[k:]
        arrive = np.arange(len(later), dtype=float)
        if me.beyond is not None and len(me.beyond):
            later, arrive = np.vstack([later, me.beyond]), np.concatenate([arrive, np.full(len(me.beyond), np.inf)])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(later, axis=0), axis=1))])
        reach = self.rules.conflict_ahead + 0.5 * me.length
        if s[-1] < reach:
            more = np.arange(0.5, reach - s[-1] + 0.5, 0.5)
            h = me.heading[-1] if me.beyond is None or len(me.beyond) < 2 else np.arctan2(*(me.beyond[-1] - me.beyond[-2])[::-1])
            later = np.vstack([later, later[-1] + more[:, None] * np.array([np.cos(h), np.sin(h)])])
            s, arrive = np.concatenate([s, s[-1] + more]), np.concatenate([arrive, np.full(len(more), np.inf)])
        keep = s <= reach
        # Points closer than 0.25 m say nothing more (a standing vehicle repeats its position).
        keep &= np.concatenate([[True], np.diff(np.floor(s / 0.25)) > 0])
        return later[keep], s[keep], arrive[keep]

    def _others(self, ego: int, frame: int) -> _Others:
        ids = self._present.get(frame, np.zeros(0, int))
        ids = ids[ids != ego]
        tracks = [self.vehicles[int(i)] for i in ids]
        at = [t.at(frame) for t in tracks]
        return _Others(ids, tracks, at, np.array([t.xy[j] for t, j in zip(tracks, at)]).reshape(-1, 2),
                       np.array([t.heading[j] for t, j in zip(tracks, at)]), np.array([t.length for t in tracks]))

    def _leader(self, me: Track, k: int, others: _Others, near: _Nearest, s: np.ndarray) -> Label | None:
        r = self.rules
        # Across or into the ego's path (a ring vehicle passing an entry) is yielded to, not followed.
        ok = (near.distance <= r.lane_half_width) & (s[near.index] > 0.0) & (np.cos(others.heading - me.heading[k]) >= np.cos(np.radians(r.same_way)))
        gap = s[near.index] - 0.5 * (me.length + others.length)
        headway = gap / me.speed[k] if me.speed[k] > 0.1 else np.full(len(gap), np.inf)
        ok &= (gap < r.queue_gap) | (headway < r.headway)
        if not ok.any():
            return None
        i = np.flatnonzero(ok)[np.argmin(gap[ok])]
        return Label(Context.FOLLOWING, int(others.ids[i]), max(float(gap[i]), 0.0), float(headway[i]))

    def _pedestrian(self, me: Track, k: int, frame: int) -> Label | None:
        r = self.rules
        peds = self._peds.get(frame)
        if peds is None:
            return None
        h = me.heading[k]
        ahead, left = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
        front = me.xy[k] + 0.5 * me.length * ahead
        rel = peds[:, 1:3] - front
        along, side = rel @ ahead, rel @ left
        towards = -np.sign(side) * (peds[:, 3:5] @ left)
        entering = (np.abs(side) <= r.path_half_width) | ((towards > r.walking) & (np.abs(side) < r.crossing_reach))
        hit = (along > -r.path_half_width) & (along < r.crossing_ahead) & entering
        if not hit.any():
            return None
        i = np.flatnonzero(hit)[np.argmin(np.hypot(*rel[hit].T))]
        speed = max(float(towards[i]), 0.0)
        return Label(Context.YIELDING_PEDESTRIAN, int(peds[i, 0]), float(max(along[i], 0.0)),
                      float(max(abs(side[i]) - r.path_half_width, 0.0) / speed) if speed > 0 else np.inf)

    def yields(self, ego: int, frame: int) -> list[Label]:
        """Every vehicle the ego would yield to at `frame` (`_candidates`), soonest first."""
        if (ego, frame) in self._yields:
            return self._yields[(ego, frame)]
        me, k = self._at(ego, frame)
        path, s, arrive = self._path_ahead(me, k)
        others = self._others(ego, frame)
        return self._found(ego, frame, me, k, others, _Nearest.of(others.xy, path), path, s, arrive)

    def _found(self, ego: int, frame: int, *args) -> list[Label]:
        """`_candidates(*args)` for the ego at `frame`, once: a label and the yields of a
        planned drive both ask for them."""
        if (ego, frame) not in self._yields:
            self._yields[(ego, frame)] = self._candidates(*args)
        return self._yields[(ego, frame)]

    def _candidates(self, me: Track, k: int, others: _Others, near: _Nearest, path: np.ndarray, s: np.ndarray,
                    arrive: np.ndarray) -> list[Label]:
        """The vehicles that come within conflict_clearance of the ego's path ahead within the
        critical gap, before the ego gets to that place, soonest first; a follower behind the ego
        on its lane and a vehicle ahead driving its way are left out (they are behind it or ahead
        of it in one queue, not across its path)."""
        r = self.rules
        n, step = round(r.critical_gap * self.frame_rate), max(round(r.step * self.frame_rate), 1)
        h = me.heading[k]
        left = np.array([-np.sin(h), np.cos(h)])
        same_way = np.cos(np.radians(r.same_way))
        in_lane = (np.cos(others.heading - h) > same_way) & (np.abs((others.xy - me.xy[k]) @ left) < r.lane_half_width)
        ahead = path[np.minimum(near.index + 1, len(path) - 1)] - path[np.maximum(near.index - 1, 0)]
        along = (near.distance <= r.lane_half_width) & (np.cos(others.heading - np.arctan2(ahead[:, 1], ahead[:, 0])) > same_way)
        keep = np.flatnonzero(~in_lane & ~along)  # the ego's lane and the stream ahead on its path: a queue, not a conflict
        if not len(keep):
            return []
        width = n // step + 1
        ways = np.full((len(keep), width, 2), np.nan)
        rears = np.full((len(keep), width, 2), np.nan)  # its rear end: one that has just passed is still there
        for row, i in enumerate(keep):
            track, at = others.tracks[i], others.at[i]
            way = track.xy[at:at + n + 1:step]
            h = track.heading[at:at + n + 1:step]
            ways[row, :len(way)] = way
            rears[row, :len(way)] = way - 0.5 * track.length * np.column_stack([np.cos(h), np.sin(h)])
        front_s = 0.5 * me.length
        on_path = s >= front_s
        d = np.fmin(*(cdist(p.reshape(-1, 2), path[on_path]).reshape(len(keep), width, -1) for p in (ways, rears)))
        close = (d < r.conflict_clearance).any(axis=2)  # (others, times); nan positions are never close
        hit = close.any(axis=1)
        t_idx = np.argmax(close, axis=1)
        p_idx = np.argmin(np.nan_to_num(d[np.arange(len(keep)), t_idx], nan=np.inf), axis=1)
        t_other = t_idx * step / self.frame_rate
        t_ego = arrive[on_path][p_idx] / self.frame_rate
        ok = hit & (t_other < t_ego + self.lag)  # else the ego gets there first
        entry = np.argmax((d < r.conflict_clearance).any(axis=1), axis=1)  # (others,) the first path point near its way
        ahead_s = s[on_path] - front_s
        return [Label(Context.YIELDING_VEHICLE, int(others.ids[keep[i]]), float(ahead_s[p_idx[i]]), float(t_other[i]),
                      float(ahead_s[entry[i]])) for i in sorted(np.flatnonzero(ok), key=lambda i: (t_other[i], i))]


def _by_frame(rows: pd.DataFrame, columns: list[str]) -> dict[int, np.ndarray]:
    """The rows' `columns` per frame."""
    rows = rows.sort_values("frame", kind="stable")
    frames, start = np.unique(rows["frame"].to_numpy(), return_index=True)
    return dict(zip(frames.tolist(), np.split(rows[columns].to_numpy(float), start[1:])))


def stop_contexts(tracks: pd.DataFrame, stops: pd.DataFrame, frame_rate: float,
                  rules: ContextRules = ContextRules()) -> pd.DataFrame:
    """The context of each full stop in `stops` (dataset, recording_id, track_id, frame: the
    first standing frame), as `Scene.stop_label` gives it, in LABEL_COLUMNS."""
    return _per_recording(tracks, stops, frame_rate, rules, Scene.stop_label)


def label_contexts(tracks: pd.DataFrame, queries: pd.DataFrame, frame_rate: float,
                   rules: ContextRules = ContextRules()) -> pd.DataFrame:
    """`queries` (dataset, recording_id, track_id, frame) with each one's context, the road user
    behind it (other_id, -1 for none), the distance and the time to arrive (LABEL_COLUMNS).
    `tracks` are the recordings' canonical tracks (schemas.tables.TRACKS' columns)."""
    return _per_recording(tracks, queries, frame_rate, rules, Scene.label)


def _per_recording(tracks: pd.DataFrame, rows: pd.DataFrame, frame_rate: float, rules: ContextRules,
                   label: Callable[[Scene, int, int], Label]) -> pd.DataFrame:
    """`rows` with the label of each (track_id, frame), one scene per recording."""
    parts = []
    for key, q in rows.groupby(["dataset", "recording_id"], sort=False):
        scene = Scene(tracks[(tracks["dataset"] == key[0]) & (tracks["recording_id"] == key[1])], frame_rate, rules)
        parts.append(_with_labels(q, [label(scene, int(t), int(f)) for t, f in zip(q["track_id"], q["frame"])]))
    return pd.concat(parts, ignore_index=True) if parts else _with_labels(rows, [])


def _with_labels(rows: pd.DataFrame, labels: list[Label]) -> pd.DataFrame:
    return rows.assign(context=pd.Series([lb.context.value for lb in labels], index=rows.index, dtype=str),
                       other_id=np.array([lb.other for lb in labels], np.int64),
                       distance=np.array([lb.distance for lb in labels], float),
                       time_to_arrive=np.array([lb.time_to_arrive for lb in labels], float))

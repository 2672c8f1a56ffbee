"""The closed loop among other road users (docs/interaction.md, "The closed loop among others"):
the road users of a recording replayed around the driven vehicle, which takes the place of one
of its humans, and what the drive did with them.

The replayed road users do not react to the driven vehicle: they do what they did around the
human it replaces. So the figures that count are the driven vehicle's own: whether it entered
a crossing a pedestrian was on, and its post-encroachment time against the vehicles that had
priority over it (which, replayed, drive on as if it were not there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely
from scipy.spatial.distance import cdist

from natproj_core.data.context import ROAD_VEHICLES, ContextRules
from natproj_core.data.lanelet import LaneletMap
from natproj_core.projection.interaction import EGO_LENGTH, RoadUser

COLUMNS = ["track_id", "agent_class", "x", "vx", "y", "vy", "heading", "length"]


@dataclass(frozen=True)
class Replay:
    """A recording's road users from frame `start` on, one row set per step (`rate` frames)."""

    by_step: tuple[pd.DataFrame, ...]
    dt: float

    @classmethod
    def of(cls, tracks: pd.DataFrame, ego: int, start: int, rate: int, steps: int, dt: float) -> "Replay":
        """`tracks`: one recording's canonical tracks; `ego`: the track the driven vehicle replaces."""
        others = tracks[tracks["track_id"] != ego]
        frames = dict(tuple(others.groupby("frame")))
        empty = others.iloc[:0]
        return cls(tuple(frames.get(start + rate * k, empty)[COLUMNS].reset_index(drop=True) for k in range(steps + 1)), dt)

    def users(self, step: int) -> list[RoadUser]:
        rows = self.by_step[min(step, len(self.by_step) - 1)]
        return [RoadUser(int(r.track_id), str(r.agent_class), np.array([r.x, r.vx, r.y, r.vy]), float(r.length),
                         float(np.radians(r.heading))) for r in rows.itertuples()]

    def track(self, track_id: int) -> np.ndarray:
        """(steps + 1, 2) positions of one road user, nan where it is not there."""
        out = np.full((len(self.by_step), 2), np.nan)
        for k, rows in enumerate(self.by_step):
            hit = rows["track_id"].to_numpy() == track_id
            if hit.any():
                out[k] = rows.loc[hit, ["x", "y"]].to_numpy()[0]
        return out

    def ids(self, classes: frozenset[str]) -> list[int]:
        seen: set[int] = set()
        for rows in self.by_step:
            seen |= set(rows.loc[rows["agent_class"].isin(classes), "track_id"].astype(int))
        return sorted(seen)


HEADING_OVER = 1.0  # m: the stretch of a driven path its last heading is taken over
LANE_WIDTH = 3.5  # m: a pedestrian this far past the path's half width is on the crossing's other lane


@dataclass(frozen=True)
class CrossingCheck:
    """Pedestrians on the driven path: the steps the vehicle's body covered the place where one
    of them stood on it, and the least gap from its front to such a place ahead (m); and the
    pedestrians walking into its path, a lane away at most, that it passed in front of."""

    entries: int
    least_gap: float
    pedestrians: int  # how many stood on the driven path while the vehicle came up to them
    passed_ahead: int = 0  # how many walking in it drove across the way of before they got there


def crossing_check(driven: np.ndarray, replay: Replay, rules: ContextRules = ContextRules(),
                   length: float = EGO_LENGTH) -> CrossingCheck:
    """`driven`: (steps + 1, 2) positions of the driven vehicle, one per replay step. Its path
    runs on past its last position, `crossing_ahead` along its last heading (over its last metre
    driven: a vehicle standing creeps either way): a pedestrian it stood back for stood on its
    way, not on where it drove."""
    away = np.flatnonzero(np.linalg.norm(driven - driven[-1], axis=1) >= HEADING_OVER)
    if len(away):
        d = driven[-1] - driven[away[-1]]
        more = driven[-1] + np.arange(0.5, rules.crossing_ahead + 0.5, 0.5)[:, None] * (d / np.linalg.norm(d))
        path = np.vstack([driven, more])
    else:
        path = driven
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    entries, gap, met, passed = 0, np.inf, set(), set()
    for k in range(len(driven)):
        rows = replay.by_step[min(k, len(replay.by_step) - 1)]
        peds = rows[rows["agent_class"] == "pedestrian"]
        if peds.empty:
            continue
        xy = peds[["x", "y"]].to_numpy()
        d = cdist(xy, path)
        nearest = d.argmin(axis=1)
        dist = d[np.arange(len(xy)), nearest]
        on = dist <= rules.path_half_width
        where = s[nearest]
        front, rear = s[k] + 0.5 * length, s[k] - 0.5 * length
        ids = peds["track_id"].to_numpy().astype(int)
        to_path = (path[nearest] - xy) / np.maximum(dist, 1e-9)[:, None]
        walking_in = (~on & (dist <= rules.path_half_width + LANE_WIDTH)
                      & ((peds[["vx", "vy"]].to_numpy() * to_path).sum(axis=1) > rules.walking))
        passed |= set(ids[walking_in & (where >= rear) & (where <= front)])
        ahead = on & (where >= rear)
        if not ahead.any():
            continue
        met |= set(ids[ahead])
        entries += int(((where <= front) & ahead).any())
        gap = min(gap, float((where[ahead] - front).min()))
    return CrossingCheck(entries, gap, len(met), len(passed))


@dataclass(frozen=True)
class Conflict:
    """A vehicle whose way crossed or merged into the driven path: who came first and the
    post-encroachment time between the two at the conflict (s)."""

    other: int
    pet: float
    other_first: bool
    priority: bool  # the other had priority over the driven vehicle there


def conflicts(driven: np.ndarray, replay: Replay, priority: Callable[[np.ndarray, np.ndarray], bool],
              rules: ContextRules = ContextRules()) -> list[Conflict]:
    """Every vehicle whose positions came within `conflict_clearance` of the driven vehicle's
    (at any two times), coming from across or beside its way (not along it, as a leader or
    follower does, in the second before): the least time between their passages.
    `priority(ego_before, other_before)` says from their positions a second before the conflict
    whether the other had priority."""
    out = []
    lead = max(int(round(1.0 / replay.dt)), 1)
    for other in replay.ids(ROAD_VEHICLES):
        way = replay.track(other)
        there = np.flatnonzero(np.isfinite(way[:, 0]))
        if len(there) < 2:
            continue
        d = cdist(driven, way[there])
        close = np.argwhere(d < rules.conflict_clearance)
        if not len(close):
            continue
        i, j = close[:, 0], there[close[:, 1]]
        k = int(np.argmin(np.abs(i - j)))
        a, b = int(i[k]), int(j[k])
        o = way[there]
        jj = int(close[k, 1])
        # Their directions a second before each got there: a leader or follower in the ego's lane
        # came its way, a vehicle merging or crossing came from elsewhere.
        ego_dir, other_dir = _heading_in(driven, a, lead), _heading_in(o, jj, lead)
        norms = np.linalg.norm(ego_dir) * np.linalg.norm(other_dir)
        if norms > 0 and ego_dir @ other_dir / norms >= np.cos(np.radians(rules.same_way)):
            continue  # its way: a leader or a follower, not a conflict
        before_ego, before_other = driven[max(a - lead, 0)], o[max(jj - lead, 0)]
        out.append(Conflict(other, abs(a - b) * replay.dt, b < a, bool(priority(before_ego, before_other))))
    return out


def _heading_in(path: np.ndarray, at: int, lead: int) -> np.ndarray:
    """Where a path went over the `lead` steps before index `at` (after it, near its start)."""
    if at >= lead:
        return path[at] - path[at - lead]
    return path[min(at + lead, len(path) - 1)] - path[at]


class MapPriority:
    """Who has priority, from the map: a vehicle on a roundabout's ring over one not on it, and
    one on a lanelet without a yield sign or stop line over one on a lanelet with them."""

    def __init__(self, lmap: LaneletMap):
        self.lmap = lmap
        self.ids = list(lmap.drivable)
        self.tree = shapely.STRtree([lmap.drivable[i].polygon for i in self.ids])

    def lanelets(self, p: np.ndarray) -> set[int]:
        return {self.ids[k] for k in self.tree.query(shapely.Point(*p), predicate="intersects")}

    def __call__(self, ego: np.ndarray, other: np.ndarray) -> bool:
        mine, theirs = self.lanelets(ego), self.lanelets(other)
        ring = self.lmap.ring
        if theirs & ring and not mine & ring:
            return True
        yields = any(self.lmap.drivable[i].yields for i in mine)
        return yields and bool(theirs) and not any(self.lmap.drivable[i].yields for i in theirs)

"""What a recording says about its road users' interaction: overlapping boxes, gaps and
headways, full stops and their causes, and the human ranges of speed and acceleration."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from natproj_core.common.geometry import box_corners
from natproj_core.data.levelx import VEHICLE_CLASSES

MOVING = 1.0  # m/s; a vehicle faster than this is under way
STANDING = 0.05  # m/s; slower than this is standing
FULL_STOP = 0.5  # s standing that makes a full stop (a simulator step at zero speed is none)
QUEUE_GAP = 10.0  # m; a standing vehicle this close behind its leader waits in a queue
CROSSING_AHEAD = 16.0  # m ahead of a vehicle's front where the crossing it waits at may lie
PATH_HALF_WIDTH = 1.5  # m either side of a vehicle's path ahead that a pedestrian on it stands in
CROSSING_REACH = 20.0  # m to the side of a vehicle's path that a crossing over its arm reaches
WALKING = 0.3  # m/s towards a vehicle's path above which a pedestrian is walking into it
JUNCTION_REACH = 6.0  # m before its lane's end a vehicle stands at the junction
# A vehicle with priority makes a driver wait if it reaches the waiting driver's conflict area
# (on the path the driver goes on to drive) within the critical gap. The largest critical gaps
# people accept are those of a left turn from a minor road across a two-way major road (HCM
# 2010: about 7 s); roundabout entries need less (about 4 s, docs/twin.md).
CRITICAL_GAP = 7.0  # s
CONFLICT_AHEAD = 50.0  # m of the driver's own path ahead: the far side of the widest junctions, merges included
CONFLICT_CLEARANCE = 3.0  # m from that path within which another road user is in the conflict area
CONFLICT_STEP = 0.2  # s between the positions compared with a waiting vehicle's path
SAME_WAY = 30.0  # deg; vehicles heading within this of each other drive the same way
BOXED = VEHICLE_CLASSES | {"trailer", "bicycle"}


class StopCause(enum.Enum):
    LEADER = "leader"
    PEDESTRIAN = "pedestrian"
    PRIORITY_VEHICLE = "priority_vehicle"
    STOP_SIGN = "stop_sign"
    CAUTIOUS = "cautious"
    NONE = "none"


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test for pairs of convex quadrilaterals, (n, 4, 2) each -> (n,) bool."""
    overlap = np.ones(len(a), bool)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=1) - poly
        axes = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)  # (n, 4, 2)
        pa = np.einsum("nkd,njd->nkj", axes, a)
        pb = np.einsum("nkd,njd->nkj", axes, b)
        separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
        overlap &= ~separated.any(axis=1)
    return overlap


def overlap_frames(tracks: pd.DataFrame, meta: pd.DataFrame) -> tuple[int, int]:
    """Frames in which two vehicles' boxes overlap, and in which a vehicle's box covers a
    pedestrian (their centre: a walker's own box is a shoulder's width)."""
    t = tracks.merge(meta[["trackId", "class"]], on="trackId")
    t = t[t["class"].isin(BOXED | {"pedestrian"})]
    ped = (t["class"] == "pedestrian").to_numpy()
    length = np.where(ped, 0.0, t["length"].to_numpy())
    width = np.where(ped, 0.0, t["width"].to_numpy())
    x, y, frame = t["xCenter"].to_numpy(), t["yCenter"].to_numpy(), t["frame"].to_numpy()
    corners = box_corners(x, y, np.radians(t["heading"].to_numpy()), length, width)
    a, b = _near_pairs(x, y, frame, 0.5 * np.hypot(length, width))
    keep = ~(ped[a] & ped[b])
    a, b = a[keep], b[keep]
    hit = boxes_overlap(corners[a], corners[b])
    with_ped = ped[a[hit]] | ped[b[hit]]
    frames = frame[a[hit]]
    return len(np.unique(frames[~with_ped])), len(np.unique(frames[with_ped]))


def _near_pairs(x: np.ndarray, y: np.ndarray, frame: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row pairs (a < b) of one frame whose circles of `radius` around the centres meet: the
    only pairs whose boxes can overlap. One k-d tree over (x, y, frame), the frames spread so far
    apart that no search reaches from one into the next."""
    if len(x) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    reach = 2.0 * float(radius.max()) + 1.0
    spread = frame.astype(float) * 10.0 * (reach + np.ptp(x) + np.ptp(y))
    pairs = cKDTree(np.column_stack([x, y, spread])).query_pairs(reach, output_type="ndarray")  # rows i < j
    a, b = pairs[:, 0], pairs[:, 1]
    near = np.hypot(x[a] - x[b], y[a] - y[b]) < radius[a] + radius[b]
    return a[near], b[near]


@dataclass(frozen=True)
class StopCauses:
    """Every full stop of a vehicle under way, with its cause."""

    stops: pd.DataFrame  # trackId, frame, cause (StopCause value), other (the road user's trackId, -1 for none)

    def counts(self) -> dict[str, int]:
        return {c.value: int((self.stops["cause"] == c.value).sum()) for c in StopCause}

    @property
    def caused_share(self) -> float:
        """Share of the stops of drivers who are not cautious that have a cause."""
        rest = self.stops[self.stops["cause"] != StopCause.CAUTIOUS.value]
        return float((rest["cause"] != StopCause.NONE.value).mean()) if len(rest) else 1.0


def stop_causes(fcd: pd.DataFrame, tracks: pd.DataFrame, meta: pd.DataFrame, planned: pd.DataFrame,
                lane_length: dict[str, float], stop_sign_lanes: frozenset[str], frame_rate: float) -> StopCauses:
    """Each full stop's cause and the road user behind it, from what was around the vehicle
    when it came to rest."""
    fcd = fcd.sort_values(["trackId", "frame"])
    rows = _stop_starts(fcd["trackId"].to_numpy(), fcd["speed"].to_numpy(), round(FULL_STOP * frame_rate))
    events = fcd.iloc[rows].assign(decided=fcd["frame"].to_numpy()[_last_under_way(fcd["speed"].to_numpy(), rows)])
    scene = _Scene.of(tracks, meta, frame_rate)
    plan = dict(zip(planned["trackId"], planned["lane"]))
    found = [_cause(ev, scene, plan, lane_length, stop_sign_lanes) for ev in events.itertuples(index=False)]
    return StopCauses(pd.DataFrame({
        "trackId": events["trackId"].to_numpy(), "frame": events["frame"].to_numpy(),
        "cause": [c.value for c, _ in found], "other": np.array([o for _, o in found], dtype=np.int64),
    }))


def _last_under_way(speed: np.ndarray, rows: list[int]) -> np.ndarray:
    """For each stop's first row, the last row before it of a vehicle under way (faster than
    MOVING): where its driver was when they decided to stop. `_stop_starts` guarantees one on the
    same track."""
    moving = np.flatnonzero(speed > MOVING)
    return moving[np.searchsorted(moving, np.asarray(rows, dtype=int)) - 1] if len(rows) else np.zeros(0, int)


def _stop_starts(track: np.ndarray, speed: np.ndarray, min_rows: int = 1) -> list[int]:
    """Rows (sorted by track, then frame) where a vehicle under way comes to a full stop: below
    STANDING for at least `min_rows` rows, after having driven faster than MOVING since its last
    stop (a queue creeping forward and stopping again is one wait, not many)."""
    standing = speed < STANDING
    same = np.concatenate([[False], track[1:] == track[:-1]])
    starts = np.flatnonzero(standing & same & ~np.roll(standing, 1))
    breaks = np.union1d(np.flatnonzero(~standing), np.flatnonzero(~same))
    ends = np.append(breaks, len(speed))[np.searchsorted(breaks, starts, side="right")]
    moving = np.cumsum(speed > MOVING)
    out, last_track, last_moving = [], None, None
    for k, end in zip(starts, ends):
        first = np.searchsorted(track, track[k])
        since = last_moving if track[k] == last_track else (moving[first - 1] if first else 0)
        if moving[k] > since and end - k >= min_rows:
            out.append(int(k))
            last_track, last_moving = track[k], moving[k]
    return out


@dataclass(frozen=True)
class _Path:
    """One vehicle's recorded poses, frame by frame from its first frame."""

    frame0: int
    xy: np.ndarray  # (n, 2) centre
    heading: np.ndarray  # (n,) rad
    length: float

    def at(self, frame: int) -> int | None:
        k = frame - self.frame0
        return k if 0 <= k < len(self.xy) else None


@dataclass(frozen=True)
class _Scene:
    """The recording as the cause tests look at it: the pedestrians per frame, and every
    vehicle's recorded path (a recording holds where everyone went next, real data too)."""

    peds: object  # pedestrians' rows grouped by frame
    paths: dict[int, _Path]
    frame_rate: float

    @classmethod
    def of(cls, tracks: pd.DataFrame, meta: pd.DataFrame, frame_rate: float) -> _Scene:
        t = tracks.assign(cls=tracks["trackId"].map(meta.set_index("trackId")["class"]))
        peds = t[t["cls"] == "pedestrian"].groupby("frame")[["trackId", "xCenter", "yCenter", "xVelocity", "yVelocity"]]
        paths = {int(k): _Path(int(g["frame"].iloc[0]), g[["xCenter", "yCenter"]].to_numpy(),
                               np.radians(g["heading"].to_numpy()), float(g["length"].iloc[0]))
                 for k, g in t[t["cls"].isin(BOXED)].sort_values(["trackId", "frame"]).groupby("trackId")}
        return cls(peds, paths, frame_rate)

    def path_ahead(self, track_id: int, frame: int) -> np.ndarray:
        """The centre points the vehicle drives over from `frame` on, for CONFLICT_AHEAD metres
        past its front: where its conflict areas are."""
        p = self.paths[track_id]
        later = p.xy[p.at(frame):]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(later, axis=0), axis=1))])
        half = 0.5 * p.length
        if s[-1] < CONFLICT_AHEAD + half:  # the recording ends first: on straight ahead from there
            more = np.arange(0.5, CONFLICT_AHEAD + half - s[-1], 0.5)
            later = np.vstack([later, later[-1] + more[:, None] * np.array([np.cos(p.heading[-1]), np.sin(p.heading[-1])])])
            s = np.concatenate([s, s[-1] + more])
        return later[(s >= half) & (s <= CONFLICT_AHEAD + half)]

    def futures(self, frame: int, ego: int) -> dict[int, np.ndarray]:
        """Where each other vehicle on the map at `frame` drives over the next CRITICAL_GAP, in
        steps of CONFLICT_STEP; a follower on the ego's lane behind it is left out (it can only
        reach the ego's path after the ego)."""
        me = self.paths[ego]
        k = me.at(frame)
        h = me.heading[k]
        ahead, left = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
        n, step = round(CRITICAL_GAP * self.frame_rate), max(round(CONFLICT_STEP * self.frame_rate), 1)
        out = {}
        for tid, p in self.paths.items():
            j = p.at(frame)
            if tid == ego or j is None:
                continue
            rel = p.xy[j] - me.xy[k]
            if rel @ ahead < 0 and abs(rel @ left) < PATH_HALF_WIDTH and np.cos(p.heading[j] - h) > np.cos(np.radians(SAME_WAY)):
                continue
            out[tid] = p.xy[j:j + n + 1:step]
        return out

    def queued_behind(self, track_id: int, other: int, frame: int) -> bool:
        """Whether `other` is ahead of the vehicle and drives its way (a queue), not across
        or into its path (SUMO names a vehicle on the ring its leader from the entry)."""
        me, it = self.paths[track_id], self.paths.get(other)
        if it is None or it.at(frame) is None:
            return False
        k, j = me.at(frame), it.at(frame)
        h = me.heading[k]
        return bool((it.xy[j] - me.xy[k]) @ np.array([np.cos(h), np.sin(h)]) > 0
                    and np.cos(it.heading[j] - h) > np.cos(np.radians(SAME_WAY)))


def _at(groups, frame: int) -> pd.DataFrame | None:
    """The rows of one frame of a grouped table, None if it has none."""
    try:
        return groups.get_group(frame)
    except KeyError:
        return None


def _pedestrian_ahead(peds, frame: int, front: np.ndarray, heading: float) -> int:
    """The pedestrian on or entering a crossing of the vehicle's path ahead (standing in the
    path, or walking towards it from the side: SUMO's drivers yield to anyone on the crossing
    who will walk past their lane), nearest first; -1 for none."""
    g = _at(peds, frame)
    if g is None:
        return -1
    rel = g[["xCenter", "yCenter"]].to_numpy() - front
    ahead_dir = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-ahead_dir[1], ahead_dir[0]])
    along, side = rel @ ahead_dir, rel @ left
    towards = -np.sign(side) * (g[["xVelocity", "yVelocity"]].to_numpy() @ left)  # speed towards the path
    entering = (np.abs(side) <= PATH_HALF_WIDTH) | ((towards > WALKING) & (np.abs(side) < CROSSING_REACH))
    hit = (along > -PATH_HALF_WIDTH) & (along < CROSSING_AHEAD) & entering
    return int(g["trackId"].to_numpy()[hit][np.argmin(np.hypot(*rel[hit].T))]) if hit.any() else -1


def _first_to_conflict(futures: dict[int, np.ndarray], path: np.ndarray) -> int:
    """The vehicle in, or heading for, a conflict area on a waiting vehicle's path ahead: of
    the others' paths over the next CRITICAL_GAP (`futures`), the one that comes within
    CONFLICT_CLEARANCE of `path` soonest; -1 for none."""
    best, soonest = -1, np.inf
    for tid, xy in futures.items():
        near = np.linalg.norm(xy[:, None, :] - path[None, :, :], axis=-1).min(axis=1) < CONFLICT_CLEARANCE
        if near.any() and near.argmax() < soonest:
            best, soonest = tid, near.argmax()
    return best


def _cause(ev, scene: _Scene, plan, lane_length, stop_sign_lanes) -> tuple[StopCause, int]:
    """A stop's cause and the road user behind it (-1 for none), under the strict definition
    of docs/twin.md: a leader queued ahead, a pedestrian on or entering the crossing ahead, a
    vehicle reaching the driver's conflict area within the critical gap."""
    queued = ev.leader >= 0 and 0 <= ev.leader_gap < QUEUE_GAP
    if queued and scene.queued_behind(ev.trackId, int(ev.leader), ev.frame):
        return StopCause.LEADER, int(ev.leader)
    if plan.get(ev.trackId) == ev.lane:
        return StopCause.CAUTIOUS, -1
    me = scene.paths[ev.trackId]
    k = me.at(ev.frame)
    heading = me.heading[k]
    front = me.xy[k] + 0.5 * me.length * np.array([np.cos(heading), np.sin(heading)])
    pedestrian = _pedestrian_ahead(scene.peds, ev.frame, front, heading)
    if pedestrian >= 0:
        return StopCause.PEDESTRIAN, pedestrian
    at_junction = ev.lane.startswith(":") or lane_length.get(ev.lane, np.inf) - ev.pos < JUNCTION_REACH
    if at_junction and ev.lane in stop_sign_lanes:
        return StopCause.STOP_SIGN, -1
    # The driver yields to a vehicle heading for their conflict area within the critical gap,
    # seen when they come to rest or when they decided to: one that has passed by the time a
    # slow braker stands still still made them stop.
    for frame in (ev.frame, ev.decided) if me.at(ev.decided) is not None else (ev.frame,):
        vehicle = _first_to_conflict(scene.futures(frame, ev.trackId), scene.path_ahead(ev.trackId, frame))
        if vehicle >= 0:
            return (StopCause.LEADER if scene.queued_behind(ev.trackId, vehicle, frame) else StopCause.PRIORITY_VEHICLE), vehicle
    if queued:  # close behind a leader on a bend, where headings part
        return StopCause.LEADER, int(ev.leader)
    return StopCause.NONE, -1


@dataclass(frozen=True)
class InteractionReport:
    overlap_frames_vehicles: int
    overlap_frames_pedestrian: int
    gap_m: dict[str, float]  # bumper-to-bumper gap to the leader, quantiles
    headway_s: dict[str, float]  # time headway of vehicles under way, quantiles
    stops: int
    stop_causes: dict[str, int]
    caused_share: float
    pedestrians_crossed: int
    speed_limit: float
    speed_max: float
    speed_p99: float
    lon_accel_p99: float
    lat_accel_p99: float
    waiting_s: dict[str, dict[str, float]] = field(default_factory=dict)  # approach -> vehicles, p50, p90, max standing time
    delay_s: dict[str, dict[str, float]] = field(default_factory=dict)  # approach -> vehicles, p50, p90, max delay


def _quantiles(values: np.ndarray) -> dict[str, float]:
    if not len(values):
        return {}
    return {"min": float(values.min()), **{f"p{q}": float(np.percentile(values, q)) for q in (1, 5, 50)}}


def waiting_by_approach(fcd: pd.DataFrame, frame_rate: float) -> dict[str, dict[str, float]]:
    """Each vehicle's time standing (below STANDING), summarised per approach (the lanelet its
    route enters the map on): how long drivers wait at the junctions, crossings and queues."""
    if "approach" not in fcd or fcd.empty:
        return {}
    still = fcd.assign(still=fcd["speed"] < STANDING).groupby(["approach", "trackId"], observed=True)["still"].sum()
    out = {}
    for approach, per_vehicle in still.groupby(level="approach", observed=True):
        if not approach:
            continue
        w = per_vehicle.to_numpy() / frame_rate
        out[str(approach)] = {"vehicles": int(len(w)), "p50": float(np.median(w)), "p90": float(np.percentile(w, 90)),
                              "max": float(w.max())}
    return dict(sorted(out.items()))


def _cruising(speed: pd.Series) -> float:
    moving = speed[speed > MOVING]
    return float(np.percentile(moving, 85)) if len(moving) else 0.0


def delay_by_approach(fcd: pd.DataFrame, frame_rate: float) -> dict[str, dict[str, float]]:
    """Each vehicle's delay, the time it lost against its own cruising speed (the 85th
    percentile of its speeds under way): time on the map less the distance it drove at that speed (slowing for bends
    counts too), summarised per approach (vehicles, p50, p90, max). Trips cut off by the
    recording's start or end are left out."""
    if "approach" not in fcd or fcd.empty:
        return {}
    first, last = fcd["frame"].min(), fcd["frame"].max()
    f = fcd[fcd["approach"].astype(str) != ""]
    trips = f.groupby("trackId", observed=True).agg(
        approach=("approach", "first"), start=("frame", "min"), end=("frame", "max"),
        distance=("speed", "sum"), cruise=("speed", _cruising))
    trips = trips[(trips["start"] > first) & (trips["end"] < last) & (trips["cruise"] > MOVING)]
    delay = (trips["end"] - trips["start"]) / frame_rate - trips["distance"] / frame_rate / trips["cruise"]
    out = {}
    for approach, d in delay.groupby(trips["approach"].astype(str)):
        w = np.maximum(d.to_numpy(), 0.0)
        out[approach] = {"vehicles": int(len(w)), "p50": float(np.median(w)), "p90": float(np.percentile(w, 90)),
                         "max": float(w.max())}
    return dict(sorted(out.items()))


def interaction_report(tracks: pd.DataFrame, meta: pd.DataFrame, fcd: pd.DataFrame, causes: StopCauses,
                       pedestrians_crossed: int, speed_limit: float, frame_rate: float) -> InteractionReport:
    vv, vp = overlap_frames(tracks, meta)
    following = fcd[(fcd["leader"] >= 0) & (fcd["leader_gap"] >= 0)]
    under_way = following[following["speed"] > MOVING]
    t = tracks.merge(meta[["trackId", "class"]], on="trackId")
    veh = t[t["class"].isin(VEHICLE_CLASSES)]
    speed = np.hypot(veh["xVelocity"], veh["yVelocity"]).to_numpy()
    moving = speed > MOVING
    return InteractionReport(
        overlap_frames_vehicles=vv, overlap_frames_pedestrian=vp,
        gap_m=_quantiles(following["leader_gap"].to_numpy()),
        headway_s=_quantiles((under_way["leader_gap"] / under_way["speed"]).to_numpy()),
        stops=len(causes.stops), stop_causes=causes.counts(), caused_share=causes.caused_share,
        pedestrians_crossed=pedestrians_crossed, speed_limit=speed_limit,
        speed_max=float(speed.max()) if len(speed) else 0.0,
        speed_p99=float(np.percentile(speed[moving], 99)) if moving.any() else 0.0,
        lon_accel_p99=float(np.percentile(np.abs(veh["lonAcceleration"]), 99)) if len(veh) else 0.0,
        lat_accel_p99=float(np.percentile(np.abs(veh["latAcceleration"]), 99)) if len(veh) else 0.0,
        waiting_s=waiting_by_approach(fcd, frame_rate), delay_s=delay_by_approach(fcd, frame_rate),
    )

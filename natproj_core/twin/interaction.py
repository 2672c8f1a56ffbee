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
STANDING = 0.05  # m/s; slower than this is a full stop
QUEUE_GAP = 10.0  # m; a standing vehicle this close behind its leader waits in a queue
PEDESTRIAN_REACH = 10.0  # m from a vehicle's front within which a pedestrian makes it wait
CROSSING_AHEAD = 16.0  # m ahead of a vehicle's front where the crossing it waits at may lie
PATH_HALF_WIDTH = 1.5  # m either side of a vehicle's path ahead that a pedestrian on it stands in
CROSSING_REACH = 20.0  # m to the side of a vehicle's path that a crossing over its arm reaches
WALKING = 0.3  # m/s towards a vehicle's path above which a pedestrian is walking into it
FOE_REACH = 40.0  # m; a moving vehicle this near a vehicle standing at a junction is its foe
JUNCTION_REACH = 6.0  # m before its lane's end a vehicle stands at the junction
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

    stops: pd.DataFrame  # trackId, frame, cause (StopCause value)

    def counts(self) -> dict[str, int]:
        return {c.value: int((self.stops["cause"] == c.value).sum()) for c in StopCause}

    @property
    def caused_share(self) -> float:
        """Share of the stops of drivers who are not cautious that have a cause."""
        rest = self.stops[self.stops["cause"] != StopCause.CAUTIOUS.value]
        return float((rest["cause"] != StopCause.NONE.value).mean()) if len(rest) else 1.0


def stop_causes(fcd: pd.DataFrame, tracks: pd.DataFrame, meta: pd.DataFrame, planned: pd.DataFrame,
                lane_length: dict[str, float], stop_sign_lanes: frozenset[str]) -> StopCauses:
    """Each full stop's cause, from what was around the vehicle when it came to rest."""
    fcd = fcd.sort_values(["trackId", "frame"])
    standing = fcd["speed"].to_numpy() < STANDING
    same = fcd["trackId"].to_numpy()
    start = standing & np.concatenate([[False], ~standing[:-1] & (same[1:] == same[:-1])])
    moved = fcd.groupby("trackId")["speed"].cummax().to_numpy() > MOVING
    events = fcd[start & moved]
    classes = meta.set_index("trackId")["class"]
    t = tracks.assign(cls=tracks["trackId"].map(classes))
    peds = t[t["cls"] == "pedestrian"].groupby("frame")[["xCenter", "yCenter", "xVelocity", "yVelocity"]]
    movers = t[t["cls"].isin(BOXED) & (np.hypot(t["xVelocity"], t["yVelocity"]) > MOVING)]
    movers = movers.groupby("frame")
    pose = tracks.set_index(["trackId", "frame"])[["xCenter", "yCenter", "heading", "length"]]
    plan = dict(zip(planned["trackId"], planned["lane"]))
    causes = []
    for ev in events.itertuples(index=False):
        x, y, heading, length = pose.loc[(ev.trackId, ev.frame)]
        front = np.array([x, y]) + 0.5 * length * np.array([np.cos(np.radians(heading)), np.sin(np.radians(heading))])
        causes.append(_cause(ev, front, np.radians(heading), plan, peds, movers, lane_length, stop_sign_lanes).value)
    return StopCauses(pd.DataFrame({"trackId": events["trackId"].to_numpy(), "frame": events["frame"].to_numpy(), "cause": causes}))


def _at(groups, frame: int) -> pd.DataFrame | None:
    """The rows of one frame of a grouped table, None if it has none."""
    try:
        return groups.get_group(frame)
    except KeyError:
        return None


def _near(groups, frame: int, point: np.ndarray, reach: float, exclude: int | None = None) -> bool:
    g = _at(groups, frame)
    if g is None:
        return False
    if exclude is not None and "trackId" in g:
        g = g[g["trackId"] != exclude]
    return bool((np.hypot(g["xCenter"] - point[0], g["yCenter"] - point[1]) < reach).any())


def _pedestrian_ahead(peds, frame: int, front: np.ndarray, heading: float) -> bool:
    """A pedestrian near the front, or on or entering a crossing of the vehicle's path ahead:
    standing in the path, or walking towards it from the side (SUMO's drivers yield to anyone on
    the crossing who will walk past their lane)."""
    g = _at(peds, frame)
    if g is None:
        return False
    rel = g[["xCenter", "yCenter"]].to_numpy() - front
    ahead_dir = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-ahead_dir[1], ahead_dir[0]])
    along, side = rel @ ahead_dir, rel @ left
    towards = -np.sign(side) * (g[["xVelocity", "yVelocity"]].to_numpy() @ left)  # speed towards the path
    entering = (np.abs(side) <= PATH_HALF_WIDTH) | ((towards > WALKING) & (np.abs(side) < CROSSING_REACH))
    near = np.hypot(rel[:, 0], rel[:, 1]) < PEDESTRIAN_REACH
    return bool((near | ((along > 0) & (along < CROSSING_AHEAD) & entering)).any())


def _cause(ev, front, heading, plan, peds, movers, lane_length, stop_sign_lanes) -> StopCause:
    if ev.leader >= 0 and 0 <= ev.leader_gap < QUEUE_GAP:
        return StopCause.LEADER
    if plan.get(ev.trackId) == ev.lane:
        return StopCause.CAUTIOUS
    if _pedestrian_ahead(peds, ev.frame, front, heading):
        return StopCause.PEDESTRIAN
    at_junction = ev.lane.startswith(":") or lane_length.get(ev.lane, np.inf) - ev.pos < JUNCTION_REACH
    if at_junction and ev.lane in stop_sign_lanes:
        return StopCause.STOP_SIGN
    if at_junction and _near(movers, ev.frame, front, FOE_REACH, exclude=ev.trackId):
        return StopCause.PRIORITY_VEHICLE
    return StopCause.NONE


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
        waiting_s=waiting_by_approach(fcd, frame_rate),
    )

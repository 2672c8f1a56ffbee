"""The rule monitor: any trajectory (a human track, a reference, a projection) checked against
the rules of the road, independently of any solver. Each rule gives a pass or fail and a signed
margin: positive by how much the trajectory keeps it, negative by how much it breaks it.

Speed limit: the largest speed over the limit while inside the limit's lanelets, and the time
spent over it. Stop sign: a trajectory that crosses the stop line in the lane's direction must
first stand still (below `standstill`) for at least `dwell` within `stop_distance` before the
line; one that never crosses it is not under the rule."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

from natproj_core.data.lanelet import LaneletMap
from natproj_core.rules.road_rules import RoadRules, SpeedLimit, StopRule

ALONG_LANE = np.radians(45)  # a crossing of a stop line within this of the lane's direction is the lane's traffic
NAMED_LANELETS = 8  # a rule on more lanelets than this is named by their number


class RuleKind(enum.Enum):
    SPEED_LIMIT = "speed_limit"
    STOP = "stop"


@dataclass(frozen=True)
class MonitorConfig:
    """What counts as standing still before a stop line (docs/rules.md says why)."""

    standstill: float = 0.1  # m/s; below this a vehicle stands (above the tracks' noise, below a rolling stop)
    dwell: float = 1.0  # s of standing still that makes a full stop
    stop_distance: float = 12.0  # m from the stop line to the vehicle's centre within which the stop counts
    line_slack: float = 1.0  # m past each end of a stop line that still crosses it (drawn lines stop short of the lane)


@dataclass(frozen=True)
class RuleCheck:
    kind: RuleKind
    rule: str  # which rule, in words
    applies: bool  # the trajectory came under the rule
    passed: bool
    margin: float  # m/s below the limit, or s of standing beyond the dwell; negative: broken by that much
    time_over: float = 0.0  # s over the speed limit
    at: int = -1  # the sample that decides it: the top speed in the zone, or the last before the line (-1: none)


@dataclass(frozen=True)
class Trajectory:
    """Positions and velocities at a fixed time step."""

    xy: np.ndarray  # (n, 2) m
    velocity: np.ndarray  # (n, 2) m/s
    dt: float  # s

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.velocity, axis=1)


def check_speed(traj: Trajectory, limit: SpeedLimit, zone: Polygon) -> RuleCheck:
    inside = shapely.contains_xy(zone, traj.xy[:, 0], traj.xy[:, 1])
    where = (f"lanelets {', '.join(map(str, limit.lanelets))}" if len(limit.lanelets) <= NAMED_LANELETS
             else f"{len(limit.lanelets)} lanelets")
    name = f"speed limit {limit.value:.2f} m/s on {where} ({limit.source})"
    if not inside.any():
        return RuleCheck(RuleKind.SPEED_LIMIT, name, False, True, float("nan"))
    excess = traj.speed[inside] - limit.value
    worst = float(excess.max())
    return RuleCheck(RuleKind.SPEED_LIMIT, name, True, worst <= 1e-9, -worst, float((excess > 1e-9).sum() * traj.dt),
                     int(np.flatnonzero(inside)[np.argmax(excess)]))


def check_stop(traj: Trajectory, rule: StopRule, config: MonitorConfig = MonitorConfig()) -> RuleCheck:
    name = f"stop (sign {rule.sign}) on lanelet {rule.lanelet}"
    k = _first_crossing(traj.xy, rule, config.line_slack)
    if k is None:
        return RuleCheck(RuleKind.STOP, name, False, True, float("nan"))
    a, b = rule.line
    near = shapely.distance(shapely.linestrings([a, b]), shapely.points(traj.xy[:k + 1])) <= config.stop_distance
    standing = (traj.speed[:k + 1] < config.standstill) & near
    longest = _longest_run(standing) * traj.dt
    margin = longest - config.dwell
    return RuleCheck(RuleKind.STOP, name, True, margin >= -1e-9, float(margin), at=int(k))


@dataclass(frozen=True)
class Monitor:
    """A map's rules ready to check trajectories against: each speed limit with the area of its
    lanelets (built once, not per trajectory)."""

    limits: tuple[tuple[SpeedLimit, Polygon], ...]
    stops: tuple[StopRule, ...]
    config: MonitorConfig = MonitorConfig()

    @classmethod
    def of(cls, rules: RoadRules, lmap: LaneletMap, default_limit: float | None = None,
           config: MonitorConfig = MonitorConfig()) -> Monitor:
        """`default_limit` (the recording's speedLimit) holds on every drivable lanelet no
        speed sign covers."""
        limits = list(rules.speed_limits)
        signed = {i for s in limits for i in s.lanelets}
        rest = tuple(sorted(i for i in lmap.drivable if i not in signed))
        if default_limit is not None and rest:
            limits.append(SpeedLimit(rest, default_limit, "the recording's speedLimit"))
        zones = tuple((s, unary_union([lmap.lanelets[i].polygon for i in s.lanelets])) for s in limits)
        return cls(zones, rules.stops, config)

    def limit_on(self, polygons: list[np.ndarray]) -> float:
        """The least speed limit of the zones any of these polygons (vertex arrays) meets: the
        most a vehicle anywhere in them may drive (inf where no limit's zone meets them)."""
        area = unary_union([Polygon(v) for v in polygons])
        return min((s.value for s, zone in self.limits if zone.intersects(area)), default=float("inf"))

    @property
    def lowest(self) -> float:
        """The least speed limit of the map (inf without any)."""
        return min((s.value for s, _ in self.limits), default=float("inf"))

    def check(self, traj: Trajectory) -> list[RuleCheck]:
        """Every rule on one trajectory."""
        return ([check_speed(traj, s, zone) for s, zone in self.limits]
                + [check_stop(traj, r, self.config) for r in self.stops])

    def violation_rates(self, tracks, meta, frame_rate: float, classes: frozenset[str]) -> dict[str, dict]:
        """Per rule, over the recording's road users of `classes`: its kind, how many came under
        it, how many broke it, and the share."""
        counts: dict[str, list] = {}
        t = tracks.merge(meta[["trackId", "class"]], on="trackId")
        for _, g in t[t["class"].isin(classes)].groupby("trackId"):
            traj = Trajectory(g[["xCenter", "yCenter"]].to_numpy(), g[["xVelocity", "yVelocity"]].to_numpy(),
                              1.0 / frame_rate)
            for c in self.check(traj):
                if c.applies:
                    n = counts.setdefault(c.rule, [c.kind, 0, 0])
                    n[1] += 1
                    n[2] += not c.passed
        return {rule: {"kind": kind.value, "vehicles": n, "violations": v, "rate": v / n}
                for rule, (kind, n, v) in sorted(counts.items())}


def _first_crossing(xy: np.ndarray, rule: StopRule, slack: float = 0.0) -> int | None:
    """The last step before the trajectory first crosses the line (`slack` longer at each end)
    the lane's way, if it does."""
    a, b = rule.extended(slack)
    side = _cross(b - a, xy - a)  # sign: which side of the line each position is on
    ahead = _cross(b - a, rule.direction)  # the sign of the side the lane's traffic goes to
    before, after = side[:-1] * ahead < 0, side[1:] * ahead >= 0
    for k in np.flatnonzero(before & after):
        p, q = xy[k], xy[k + 1]
        # along the lane: a vehicle crossing the line's ends at an angle drives another lane
        along = float((q - p) @ rule.direction) > np.cos(ALONG_LANE) * float(np.linalg.norm(q - p))
        if along and _segments_meet(p, q, a, b):
            return int(k)
    return None


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[0] * np.asarray(v)[..., 1] - u[1] * np.asarray(v)[..., 0]


def _segments_meet(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    d1, d2 = _cross(q - p, a - p), _cross(q - p, b - p)
    return bool(d1 * d2 <= 0)


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best

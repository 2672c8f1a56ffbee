"""Parked cars on the lane edge, and how passing drivers deal with them: SUMO slows them down
(a waypoint beside each car), the driver's own line swerves around it.

A parked car stands a little into the curb lane (never into another lane), well away from the
lane's ends, so away from junctions and zebra crossings. The lane keeps room for the widest
vehicle to pass it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d
from shapely import STRtree
from shapely.geometry import LineString, Polygon

from natproj_core.common.geometry import box_corners
from natproj_core.data.lanelet import LaneletMap
from natproj_core.twin.sumo_net import LEAD_IN, SumoNetwork

WIDEST = 2.5  # m; the widest vehicle the lane must let past (a truck or bus)
INTRUSION = 0.5  # m a parked car stands into its lane, where the lane is wide enough
MIN_INTRUSION = 0.2  # m; a lane too narrow for this much keeps no parked cars
PASSING_GAP = 0.8  # m a passing driver keeps from a parked car's side where the lane allows
MIN_PASSING_GAP = 0.3  # m the widest vehicle keeps at the least
END_CLEARANCE = 8.0  # m from either end of the lane: clear of junctions and crossings
SLOWDOWN = 0.7  # share of their speed drivers keep while passing a parked car
SLOW_BEFORE = 6.0  # m before a parked car's rear where drivers have slowed down
SWERVE_TIME = 1.0  # s over which a driver moves out before passing and back in after
LANE_MARGIN = 0.25  # m a body keeps from its lane's left border while swerving
STRAIGHT_REACH = 6.0  # m before and after a parked car over which its lane is straight
STRAIGHT_BEND = 0.15  # m; how far that stretch of lane may bow from its chord


@dataclass(frozen=True)
class Waypoint:
    """A stretch of a lane that a vehicle drives at `speed` or slower (SUMO's stop with a speed)."""

    lane: str
    start: float
    end: float
    speed: float

    @property
    def pos(self) -> float:
        return self.end

    def xml(self) -> str:
        return f'<stop lane="{self.lane}" startPos="{self.start:.2f}" endPos="{self.end:.2f}" speed="{self.speed:.2f}"/>'


@dataclass(frozen=True)
class ParkedCar:
    """A car standing at the edge of a SUMO lane, `intrusion` metres into it."""

    lane: str
    rear: float  # m along the lane
    front: float
    centre: np.ndarray
    heading: float  # rad
    length: float
    width: float
    intrusion: float
    lane_width: float

    def waypoint(self, speed: float) -> Waypoint:
        """The stretch beside this car, driven at `speed` or slower."""
        return Waypoint(self.lane, max(self.rear - SLOW_BEFORE, 0.0), self.front, speed)

    def offset_to_pass(self, width: float) -> float:
        """The lateral offset from the lane centre (+ left) at which a body `width` wide keeps
        PASSING_GAP from this car, at most what the lane's left side allows."""
        needed = -0.5 * self.lane_width + self.intrusion + PASSING_GAP + 0.5 * width
        return min(needed, 0.5 * self.lane_width - 0.5 * width - LANE_MARGIN)


def park(lmap: LaneletMap, net: SumoNetwork, rng: np.random.Generator, n: int) -> list[ParkedCar]:
    """Up to `n` parked cars on the curb side of lanes outside junctions."""
    entry_lanelets = set(lmap.entries())
    entries = {f"{edges[0]}_0" for i, edges in net.edges_of.items() if i in entry_lanelets}
    lanes = sorted(lane for lane, shape in net.lane_shape.items()
                   if _intrusion(net.lane_width[lane]) >= MIN_INTRUSION
                   and net.lane_length[lane] - (LEAD_IN if lane in entries else 0.0) >= 2 * END_CLEARANCE + 5.0)
    ids = list(lmap.lanelets)
    tree = STRtree([lmap.lanelets[i].polygon for i in ids])
    out: list[ParkedCar] = []
    for _ in range(50 * n if lanes else 0):
        if len(out) == n:
            break
        lane = lanes[rng.integers(len(lanes))]
        car = _place(net, lane, rng, LEAD_IN if lane in entries else 0.0)
        if _bend(net.lane_shape[lane], car.rear - STRAIGHT_REACH, car.front + STRAIGHT_REACH) > STRAIGHT_BEND:
            continue  # a long vehicle cuts the inside of a bend: cars park on straight stretches
        own = lmap.lanelets[net.lanelet_of[lane.rsplit("_", 1)[0]]]
        allowed = {own.id, *own.successors, *own.predecessors}
        foot = Polygon(box_corners(*car.centre[:, None], np.array([car.heading]), np.array([car.length + 1.0]),
                                   np.array([car.width]))[0])
        if any(ids[j] not in allowed for j in tree.query(foot, predicate="intersects")):
            continue  # it would stand in another lane
        if any(np.linalg.norm(car.centre - other.centre) < 0.5 * (car.length + other.length) + 2.0 for other in out):
            continue
        out.append(car)
    return out


def swerve(lane: np.ndarray, pos: np.ndarray, travelled: np.ndarray, length: float, width: float,
           cars: list[ParkedCar], dt: float) -> np.ndarray:
    """Per frame, the smallest lateral offset (+ left) the driver takes to pass the parked cars,
    -inf where none is near; `lane` and `pos` are SUMO's for the driver's front bumper and
    `travelled` the distance it has driven. A long body is still beside a car when its front
    has left the car's lane."""
    need = np.full(len(pos), -np.inf)
    for car in cars:
        on = np.flatnonzero(lane == car.lane)
        if not len(on):
            continue
        along = travelled - (travelled[on[0]] - pos[on[0]])  # the front's arc length on the car's lane
        beside = (along > car.rear - 2.0) & (along - length < car.front + 2.0)
        need[beside] = np.maximum(need[beside], car.offset_to_pass(width))
    if not np.isfinite(need).any():
        return need
    return maximum_filter1d(need, size=2 * int(SWERVE_TIME / dt) + 1, mode="nearest")


def _intrusion(lane_width: float) -> float:
    return min(INTRUSION, lane_width - WIDEST - LANE_MARGIN - MIN_PASSING_GAP)


def _place(net: SumoNetwork, lane: str, rng: np.random.Generator, lead_in: float) -> ParkedCar:
    shape, width = net.lane_shape[lane], net.lane_width[lane]
    length = float(rng.uniform(4.0, 4.8))
    rear = float(rng.uniform(lead_in + END_CLEARANCE, net.lane_length[lane] - END_CLEARANCE - length))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
    at = np.array([np.interp(x, s, shape[:, k]) for x in (rear, rear + length) for k in (0, 1)]).reshape(2, 2)
    t = (at[1] - at[0]) / max(float(np.linalg.norm(at[1] - at[0])), 1e-9)
    intrusion, car_width = _intrusion(width), 1.8
    right = np.array([t[1], -t[0]])
    centre = at.mean(axis=0) + (0.5 * width - intrusion + 0.5 * car_width) * right
    return ParkedCar(lane, rear, rear + length, centre, float(np.arctan2(t[1], t[0])), length, car_width,
                     intrusion, width)


def _bend(shape: np.ndarray, start: float, end: float) -> float:
    """How far the lane's centre line between arc lengths `start` and `end` bows from its chord."""
    line = LineString(shape)
    points = np.array([line.interpolate(x).coords[0] for x in np.linspace(max(start, 0.0), min(end, line.length), 9)])
    t = (points[-1] - points[0]) / max(float(np.linalg.norm(points[-1] - points[0])), 1e-9)
    rel = points - points[0]
    return float(np.abs(rel[:, 0] * t[1] - rel[:, 1] * t[0]).max())

"""CommonRoad lanelet maps: parsing, the lane graph, routes and conflict points.

Everything the simulator needs is derived from the graph (successors, types, stop lines), so it
works on any CommonRoad 2020a map, not only the shipped ones.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Point

from natproj_core.errors import InputError

# Lanelet types that a motor vehicle never drives on.
NON_DRIVABLE_TYPES = frozenset(
    {"sidewalk", "crosswalk", "border", "bicycleLane", "busLane", "restricted", "parking"}
)
PEDESTRIAN_TYPES = frozenset({"sidewalk", "crosswalk"})
VEHICLE_USERS = frozenset({"vehicle", "car"})
MIN_ROUTE_LENGTH = 20.0  # m; shorter dead-end stubs are map artefacts, not routes
STOP_GAP = 2.5  # m from a stop line or lanelet start to where a car's centre stops
CROSSWALK_AFTER_JUNCTION = 3.0  # m into the lane leaving a junction, for maps without crosswalks
CROSSWALK_GAP = 3.5  # m from a crosswalk to where a car's centre stops


class MapError(InputError):
    """A lanelet map that cannot be read; the message names the file and element."""


@dataclass(frozen=True)
class Lanelet:
    id: int
    left: np.ndarray  # (n, 2) left border, in driving direction
    right: np.ndarray  # (n, 2) right border
    successors: tuple[int, ...]
    predecessors: tuple[int, ...]
    types: frozenset[str]
    users: frozenset[str]
    stop_line: np.ndarray | None  # (2, 2) or None

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.left + self.right)

    @property
    def width(self) -> float:
        return float(np.median(np.linalg.norm(self.left - self.right, axis=1)))

    @property
    def drivable(self) -> bool:
        if self.types & NON_DRIVABLE_TYPES:
            return False
        return not self.users or bool(self.users & VEHICLE_USERS)

    @property
    def is_intersection(self) -> bool:
        return "intersection" in self.types


@dataclass(frozen=True)
class ConflictPoint:
    """A place on a route where a driver may stop: stop line, junction entry, crosswalk, merge."""

    s: float  # arc length along the route where the vehicle's centre stops
    kind: str


@dataclass(frozen=True)
class Route:
    lanelets: tuple[int, ...]
    center: np.ndarray  # (n, 2), resampled at a fixed spacing
    s: np.ndarray  # (n,) arc length
    half_width: np.ndarray  # (n,) half the lane width
    conflicts: tuple[ConflictPoint, ...]

    @property
    def length(self) -> float:
        return float(self.s[-1])


@dataclass
class LaneletMap:
    name: str
    lanelets: dict[int, Lanelet]
    _routes: dict[int, list[Route]] = field(default_factory=dict, repr=False)

    @cached_property
    def drivable(self) -> dict[int, Lanelet]:
        return {i: ll for i, ll in self.lanelets.items() if ll.drivable}

    def entries(self) -> list[int]:
        """Drivable lanelets with no drivable predecessor: where traffic comes into the map."""
        drv = self.drivable
        # An intersection lanelet is never where traffic appears, whatever its neighbours say.
        return sorted(
            i for i, ll in drv.items()
            if not ll.is_intersection and not any(p in drv for p in ll.predecessors)
        )

    def routes_from(self, entry: int, max_lanelets: int = 40) -> list[Route]:
        """Every simple path through the drivable graph from `entry` to a lanelet with no successor."""
        if entry not in self._routes:
            drv = self.drivable
            paths: list[tuple[int, ...]] = []
            stack: list[tuple[int, ...]] = [(entry,)]
            while stack:
                path = stack.pop()
                succ = [s for s in drv[path[-1]].successors if s in drv]
                if not succ:  # a real exit; paths cut short by a cycle are not routes
                    paths.append(path)
                elif len(path) < max_lanelets:
                    stack.extend(path + (s,) for s in succ if s not in path)
            routes = [self._build_route(p) for p in sorted(set(paths))]
            self._routes[entry] = [r for r in routes if r.length > MIN_ROUTE_LENGTH]
        return self._routes[entry]

    def all_routes(self) -> list[Route]:
        return [r for e in self.entries() for r in self.routes_from(e)]

    def pedestrian_paths(self) -> list[np.ndarray]:
        """Lines people walk along: sidewalk/crosswalk lanelets, else inferred crosswalks and roadsides."""
        walks = [ll.center for ll in self.lanelets.values() if ll.types & PEDESTRIAN_TYPES]
        if walks:
            return walks
        # No pedestrian lanelets: walkways 1.5 m outside the right border of longer lanes.
        roadside = []
        for ll in self.drivable.values():
            c, s = _resample(ll.right, 0.5)
            if s[-1] > 20.0 and not ll.is_intersection:
                t = np.gradient(c, axis=0)
                t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
                roadside.append(c + 1.5 * np.column_stack([t[:, 1], -t[:, 0]]))
        return list(self._inferred_crosswalks.values()) + roadside

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.vstack([np.vstack([ll.left, ll.right]) for ll in self.lanelets.values()])
        return pts.min(axis=0), pts.max(axis=0)

    # -- construction -----------------------------------------------------------------------

    @cached_property
    def _has_pedestrian_lanelets(self) -> bool:
        return any(ll.types & PEDESTRIAN_TYPES for ll in self.lanelets.values())

    @cached_property
    def _inferred_crosswalks(self) -> dict[int, np.ndarray]:
        """Maps without crosswalk lanelets: assume one across each lane leaving a junction.

        Returns, per lanelet that leaves a junction, a segment across it 3 m after its start.
        """
        drv = self.drivable
        out: dict[int, np.ndarray] = {}
        for i, ll in drv.items():
            if ll.is_intersection or not any(drv.get(p) and drv[p].is_intersection for p in ll.predecessors):
                continue
            c, s = _resample(ll.center, 0.25)
            if s[-1] < 4.0:
                continue
            k = int(np.searchsorted(s, CROSSWALK_AFTER_JUNCTION))
            tangent = _unit(c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)])
            normal = np.array([-tangent[1], tangent[0]])
            half = 0.5 * ll.width + 1.0
            out[i] = np.array([c[k] - half * normal, c[k] + half * normal])
        return out

    def _build_route(self, ids: tuple[int, ...], spacing: float = 0.5) -> Route:
        drv = self.lanelets
        pieces, widths = [], []
        for i in ids:
            c = drv[i].center
            w = np.linalg.norm(drv[i].left - drv[i].right, axis=1)
            if pieces:  # consecutive lanelets share their joining point
                c, w = c[1:], w[1:]
            pieces.append(c)
            widths.append(w)
        raw = np.vstack(pieces)
        raw_w = np.concatenate(widths)
        center, s = _resample(raw, spacing)
        raw_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))])
        half_width = 0.5 * np.interp(s, raw_s, raw_w)
        conflicts = self._conflicts(ids, raw, raw_s)
        return Route(ids, center, s, half_width, conflicts)

    def _conflicts(self, ids: tuple[int, ...], raw: np.ndarray, raw_s: np.ndarray) -> tuple[ConflictPoint, ...]:
        lls = self.lanelets
        crosswalks = {} if self._has_pedestrian_lanelets else self._inferred_crosswalks
        starts = _lanelet_start_s(ids, lls)
        points: list[ConflictPoint] = []
        for k, i in enumerate(ids):
            ll = lls[i]
            if ll.stop_line is not None:
                s_line = float(_project(raw, ll.stop_line.mean(axis=0)))
                points.append(ConflictPoint(s_line - STOP_GAP, "stop_line"))
            elif k > 0 and ll.is_intersection and not any(lls[j].is_intersection for j in ids[:k]):
                # Only the first junction: a car on a roundabout ring does not stop at each arm.
                points.append(ConflictPoint(starts[k] - STOP_GAP, "junction"))
            if k > 0 and len([p for p in ll.predecessors if p in self.drivable]) > 1:
                if _turn_angle(lls[ids[k - 1]], ll) > np.radians(10):
                    points.append(ConflictPoint(starts[k] - STOP_GAP, "merge"))
            if i in crosswalks:
                points.append(ConflictPoint(starts[k] + CROSSWALK_AFTER_JUNCTION - CROSSWALK_GAP, "crosswalk"))
        for walk in (ll.center for ll in lls.values() if ll.types & PEDESTRIAN_TYPES):
            for s_cross in _crossings(raw, walk):
                points.append(ConflictPoint(s_cross - CROSSWALK_GAP, "crosswalk"))
        length = raw_s[-1]
        kept = sorted((p for p in points if 3.0 < p.s < length - 3.0), key=lambda p: p.s)
        merged: list[ConflictPoint] = []
        for p in kept:  # two stops within a car length are one stop
            if not merged or p.s - merged[-1].s > 5.0:
                merged.append(p)
        return tuple(merged)


def load_map(path: str | Path) -> LaneletMap:
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise MapError(f"{path}: not a readable CommonRoad XML file ({exc})") from exc
    lanelets: dict[int, Lanelet] = {}
    for el in root.iter("lanelet"):
        lid = el.get("id")
        try:
            left = _points(el.find("leftBound"))
            right = _points(el.find("rightBound"))
        except (TypeError, ValueError, AttributeError) as exc:
            raise MapError(f"{path}: lanelet {lid}: bad bound points ({exc})") from exc
        if len(left) != len(right):
            # Some converters emit bounds of different resolution: resample both to the longer.
            n = max(len(left), len(right))
            left, right = _resample_n(left, n), _resample_n(right, n)
        if len(left) < 2:
            raise MapError(f"{path}: lanelet {lid}: a bound needs at least 2 points")
        stop = el.find("stopLine")
        stop_pts = _points(stop) if stop is not None and stop.find("point") is not None else None
        lanelets[int(lid)] = Lanelet(
            id=int(lid),
            left=left,
            right=right,
            successors=tuple(int(e.get("ref")) for e in el.findall("successor")),
            predecessors=tuple(int(e.get("ref")) for e in el.findall("predecessor")),
            types=frozenset(e.text.strip() for e in el.findall("laneletType") if e.text),
            users=frozenset(e.text.strip() for e in el.findall("userOneWay") + el.findall("userBidirectional") if e.text),
            stop_line=stop_pts,
        )
    if not lanelets:
        raise MapError(f"{path}: no lanelet elements")
    m = LaneletMap(path.stem, lanelets)
    if not m.entries():
        raise MapError(f"{path}: no drivable lanelet without a predecessor, so no route into the map")
    return m


# -- geometry helpers ------------------------------------------------------------------------


def _points(el: ET.Element | None) -> np.ndarray:
    if el is None:
        raise ValueError("missing element")
    return np.array([(float(p.findtext("x")), float(p.findtext("y"))) for p in el.findall("point")], dtype=float)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([1.0, 0.0])


def _resample(poly: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline at (about) fixed arc-length spacing; returns points and arc length."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    poly = poly[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    n = max(int(np.ceil(s[-1] / spacing)) + 1, 2)
    s_new = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(s_new, s, poly[:, 0]), np.interp(s_new, s, poly[:, 1])]), s_new


def _resample_n(poly: np.ndarray, n: int) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])])


def _project(poly: np.ndarray, p: np.ndarray) -> float:
    """Arc length of the point of `poly` closest to `p`."""
    return float(LineString(poly).project(Point(p)))


def _crossings(poly: np.ndarray, other: np.ndarray) -> list[float]:
    """Arc lengths along `poly` where it crosses the polyline `other`."""
    line = LineString(poly)
    hit = line.intersection(LineString(other))
    return [float(line.project(g)) for g in getattr(hit, "geoms", [hit]) if isinstance(g, Point)]


def _lanelet_start_s(ids: tuple[int, ...], lls: dict[int, Lanelet]) -> list[float]:
    starts, acc = [], 0.0
    for i in ids:
        starts.append(acc)
        c = lls[i].center
        acc += float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())
    return starts


def _turn_angle(a: Lanelet, b: Lanelet) -> float:
    ta = _unit(a.center[-1] - a.center[-2])
    tb = _unit(b.center[1] - b.center[0])
    return float(np.arccos(np.clip(ta @ tb, -1.0, 1.0)))

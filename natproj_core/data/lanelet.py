"""CommonRoad lanelet maps, read by commonroad-io: the lane graph, its junctions, ring and routes.

commonroad-io parses the file. This module keeps only the lane-graph logic it has no notion of:
which lanelets form a junction (typed so, or crossing another lane), the roundabout ring, the
approach priorities its signs give, and every route from an entry to an exit. It works on any
CommonRoad map, not only the shipped ones.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from xml.etree.ElementTree import ParseError

import networkx as nx
import numpy as np
import shapely
from commonroad.common.reader.file_reader_xml import XMLFileReader
from commonroad.scenario.lanelet import Lanelet as CrLanelet
from commonroad.scenario.lanelet import LaneletType, RoadUser
from commonroad.scenario.traffic_sign import TrafficSignIDGermany as SignId
from scipy.ndimage import gaussian_filter1d
from shapely.geometry import LineString, Polygon

from natproj_core.common.errors import InputError

# Lanelet types that a motor vehicle never drives on.
NON_DRIVABLE_TYPES = frozenset({
    LaneletType.SIDEWALK, LaneletType.CROSSWALK, LaneletType.BORDER, LaneletType.BICYCLE_LANE,
    LaneletType.BUS_LANE, LaneletType.RESTRICTED, LaneletType.RESTRICTED_AREA, LaneletType.PARKING,
})
PEDESTRIAN_TYPES = frozenset({LaneletType.SIDEWALK, LaneletType.CROSSWALK})
VEHICLE_USERS = frozenset({RoadUser.VEHICLE, RoadUser.CAR})
YIELDING_SIGNS = frozenset({SignId.YIELD, SignId.STOP})
MIN_ROUTE_LENGTH = 20.0  # m; shorter dead-end stubs are map artefacts, not routes
LANE_DROP_WIDTH = 1.5  # m; a lane narrower than a car at its end with nowhere to go is a lane drop
U_TURN = np.radians(150)  # a route whose heading turns by more than this within U_TURN_REACH turns back
U_TURN_REACH = 40.0  # m
U_TURN_WIDTH = 12.0  # m
RETURN_REACH = 30.0  # m between a route's ends below which it leaves by the arm it came in on
GAP_JOIN = 8.0  # m; a dead end this close behind a lane that starts straight ahead leads into it
GAP_ANGLE = np.radians(20)
MERGE_OVERLAP = 1.0  # m^2; two lanes that merge or fork and overlap more than this meet in a junction
MIN_PIECE = 2.0  # m; neither piece of a lanelet cut in two is shorter
SLIVER = 0.25  # m; an overlap no thicker than twice this is where two lanes side by side share a border
# An entry whose centre line runs within RIDE_OFFSET of a ring lane's for the last RIDE_LENGTH
# metres or more before they merge is on the ring's lane there (a merge's taper is shorter):
# it joins the ring where it starts riding on it, not where the map ends the two lanelets.
RIDE_OFFSET = 1.0  # m
RIDE_LENGTH = 8.0  # m


class MapError(InputError):
    """A lanelet map that cannot be read; the message names the file and element."""


@dataclass(frozen=True)
class Lanelet:
    id: int
    left: np.ndarray  # (n, 2) left border, in driving direction
    right: np.ndarray  # (n, 2) right border
    successors: tuple[int, ...]
    predecessors: tuple[int, ...]
    types: frozenset[LaneletType]
    users: frozenset[RoadUser]
    stop_line: np.ndarray | None  # (2, 2) or None
    signs: frozenset[SignId] = frozenset()

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.left + self.right)

    @property
    def width(self) -> float:
        return float(np.median(np.linalg.norm(self.left - self.right, axis=1)))

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.center, axis=0), axis=1).sum())

    @cached_property
    def polygon(self) -> Polygon:
        """The area between the borders."""
        return Polygon(np.vstack([self.left, self.right[::-1]])).buffer(0)

    @property
    def drivable(self) -> bool:
        if self.types & NON_DRIVABLE_TYPES:
            return False
        return not self.users or bool(self.users & VEHICLE_USERS)

    @property
    def drops(self) -> bool:
        """A lane drop: it tapers to less than a car's width at its end, and traffic on it merges
        into the lane beside it before then (the map has no lane change), so no route ends on it."""
        return not self.successors and float(np.linalg.norm(self.left[-1] - self.right[-1])) < LANE_DROP_WIDTH

    @property
    def yields(self) -> bool:
        """Traffic on this lanelet gives way where it ends: a yield or stop sign, or a stop line."""
        return self.stop_line is not None or bool(self.signs & YIELDING_SIGNS)


@dataclass(frozen=True)
class Route:
    lanelets: tuple[int, ...]
    center: np.ndarray  # (n, 2), resampled at a fixed spacing
    s: np.ndarray  # (n,) arc length
    half_width: np.ndarray  # (n,) half the lane width

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def returns(self) -> bool:
        """It leaves the map where it came in, by the exit of its own arm: a U-turn round a ring."""
        return float(np.linalg.norm(self.center[-1] - self.center[0])) < RETURN_REACH

    @property
    def turns_back(self) -> bool:
        """A U-turn on the spot: the heading reverses within U_TURN_REACH metres of arc while the
        line comes back within U_TURN_WIDTH of where it turned (a roundabout's ring turns as far,
        but round a wide island)."""
        d = np.diff(self.center, axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        k = max(int(U_TURN_REACH / max(self.s[1] - self.s[0], 1e-6)), 1)
        if len(heading) <= k:
            return False
        turned = np.abs(heading[k:] - heading[:-k]) > U_TURN
        close = np.linalg.norm(self.center[k:-1] - self.center[:-k - 1], axis=1) < U_TURN_WIDTH
        return bool((turned & close).any())


@dataclass(frozen=True)
class GeoLocation:
    """Where a map lies on Earth, as far as the map says; NaN where it does not."""

    latitude: float = float("nan")  # deg, WGS84
    longitude: float = float("nan")
    utm_origin: tuple[float, float] = (float("nan"), float("nan"))  # m: the map frame's origin in UTM

    @classmethod
    def of(cls, location) -> GeoLocation:
        """From a commonroad-io Location. CommonRoad writes 999 for an unknown latitude and
        longitude; a UTM geo-reference with no translation (the maps' placeholder, their
        coordinates being local) gives no origin."""
        if location is None:
            return cls()
        lat, lon = float(location.gps_latitude), float(location.gps_longitude)
        known = abs(lat) <= 90.0 and abs(lon) <= 180.0
        geo = location.geo_transformation
        utm = geo is not None and "+proj=utm" in (geo.geo_reference or "") and (geo.x_translation or geo.y_translation)
        return cls(lat if known else float("nan"), lon if known else float("nan"),
                   (float(geo.x_translation), float(geo.y_translation)) if utm else (float("nan"), float("nan")))


@dataclass
class LaneletMap:
    name: str
    lanelets: dict[int, Lanelet]
    location: GeoLocation = GeoLocation()
    _routes: dict[int, list[Route]] = field(default_factory=dict, repr=False)
    _off_tracking: dict[tuple, float] = field(default_factory=dict, repr=False)

    @cached_property
    def drivable(self) -> dict[int, Lanelet]:
        return {i: ll for i, ll in self.lanelets.items() if ll.drivable}

    @cached_property
    def graph(self) -> nx.DiGraph:
        """The drivable lane graph: an arc from each lanelet to each of its successors."""
        g = nx.DiGraph()
        g.add_nodes_from(self.drivable)
        g.add_edges_from((i, s) for i, ll in self.drivable.items() for s in ll.successors if s in self.drivable)
        return g

    @cached_property
    def junction(self) -> frozenset[int]:
        """Drivable lanelets inside a junction: typed as intersection, crossing another lane, or
        the minor one of two lanes that overlap (as merging and forking lanes do before they meet).

        Lanes that fork from or merge into the same lanelet touch where they split, which is not
        a crossing; any other pair whose centre lines cross must share a junction's right of way.
        Where two lanes overlap, vehicles on them would drive through each other (before a merge
        point, say), so the minor lane (not the ring's; else the shorter) joins a junction.
        """
        drv = self.drivable
        # A ring lanelet typed `intersection` where an entry merges just before an exit leaves
        # stays on the ring: a vehicle that enters and leaves there follows the ring's traffic.
        typed = {i for i, ll in drv.items() if LaneletType.INTERSECTION in ll.types and i not in self.ring}
        crossing = {i for pair in self.crossing_pairs for i in pair}
        overlapping = self.overlapping_pairs
        inside = typed | crossing
        grown = True
        while grown:  # a lane overlapping a junction's lane is in that junction too
            grown = False
            for a, b in overlapping:  # in id order, so the result does not depend on set order
                if a in inside and b in inside:
                    continue
                add = self._minor(a, b) if a not in inside and b not in inside else a if b in inside else b
                if add in self.ring:  # the ring stays a ring; its entries and exits join junctions
                    continue
                inside.add(add)
                grown = True
        return frozenset(inside)

    @cached_property
    def crossing_pairs(self) -> tuple[tuple[int, int], ...]:
        """Pairs of drivable lanelets (a < b) whose centre lines cross, neighbours apart."""
        return self._pairs[0]

    @cached_property
    def overlapping_pairs(self) -> tuple[tuple[int, int], ...]:
        """Pairs of drivable lanelets (a < b), not consecutive and not crossing, that overlap by
        more than MERGE_OVERLAP."""
        return self._pairs[1]

    @cached_property
    def _pairs(self) -> tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]]:
        drv = self.drivable
        lines = {i: LineString(ll.center) for i, ll in drv.items()}
        ids = sorted(drv)
        crossing, overlapping = [], []
        for k, a in enumerate(ids):
            for b in ids[k + 1:]:
                if not self._neighbours(a, b) and lines[a].crosses(lines[b]):
                    crossing.append((a, b))
                elif not self._consecutive(a, b) and _overlap(drv[a], drv[b]):
                    overlapping.append((a, b))
        return tuple(crossing), tuple(overlapping)

    @cached_property
    def ring(self) -> frozenset[int]:
        """Lanelets on a cycle of the lane graph: a roundabout's circulating lanes."""
        cycles = [c for c in nx.strongly_connected_components(self.graph) if len(c) > 1]
        return frozenset().union(*cycles) if cycles else frozenset()

    def off_tracking(self, route: Route, length: float, width: float) -> float:
        """How much further a rigid body `length` by `width`, its front and rear on the route's
        centre line, reaches out of the route's own lanelets than a short one of its width, at
        worst: a long body cuts the inside of bends. Sizes are rounded up (to 0.5 m and 0.1 m) and
        the answers kept: every driver asks for every route."""
        length, width = np.ceil(2.0 * length) / 2.0, np.ceil(10.0 * width - 1e-9) / 10.0
        key = (route.lanelets, float(length), float(width))
        if key not in self._off_tracking:
            self._off_tracking[key] = self._measure_off_tracking(route, length, width)
        return self._off_tracking[key]

    def _measure_off_tracking(self, route: Route, length: float, width: float) -> float:
        n = int(round(length / max(float(route.s[1] - route.s[0]), 1e-6))) if len(route.s) > 1 else 0
        if n < 1 or n >= len(route.center):
            return 0.0
        # The centre line's own narrowest corridor bridges any gap between lanelets of the route.
        corridor = LineString(route.center).buffer(float(route.half_width.min()))
        area = shapely.union_all([self.lanelets[i].polygon for i in route.lanelets] + [corridor])
        shapely.prepare(area)
        front, rear = route.center[n:], route.center[:-n]
        middle = route.center[n // 2: n // 2 + len(front)]

        def reach(ahead: np.ndarray, behind: np.ndarray) -> np.ndarray:
            along = (ahead - behind) / np.maximum(np.linalg.norm(ahead - behind, axis=1, keepdims=True), 1e-9)
            across = 0.5 * width * np.column_stack([-along[:, 1], along[:, 0]])
            corners = np.stack([ahead + across, ahead - across, behind + across, behind - across,
                                0.5 * (ahead + behind) + across, 0.5 * (ahead + behind) - across])
            flat = corners.reshape(-1, 2)
            out = ~shapely.contains_xy(area, flat[:, 0], flat[:, 1])  # most corners are inside: 0 m out
            distance = np.zeros(len(flat))
            distance[out] = shapely.distance(area, shapely.points(flat[out]))
            return distance.reshape(corners.shape[:2]).max(axis=0)

        step = np.roll(route.center, -1, axis=0)[n // 2: n // 2 + len(front)] - middle  # a short body on the line
        return float(np.max(reach(front, rear) - reach(middle + 0.5 * step, middle - 0.5 * step)))

    def entries(self) -> list[int]:
        """Drivable lanelets with no drivable predecessor: where traffic comes into the map."""
        # A junction lanelet is never where traffic appears, whatever its neighbours say.
        return sorted(i for i in self.drivable if i not in self.junction and self.graph.in_degree(i) == 0)

    def routes_from(self, entry: int, max_lanelets: int = 40) -> list[Route]:
        """Every simple path through the drivable graph from `entry` to a lanelet with no successor."""
        if entry not in self._routes:
            paths: list[tuple[int, ...]] = []
            stack: list[tuple[int, ...]] = [(entry,)]
            while stack:
                path = stack.pop()
                succ = list(self.graph.successors(path[-1]))
                if not succ:  # a real exit; paths cut short by a cycle are not routes
                    paths.append(path)
                elif len(path) < max_lanelets:
                    stack.extend(path + (s,) for s in succ if s not in path)
            routes = [self._build_route(p) for p in sorted(set(paths))]
            self._routes[entry] = [r for r in routes if r.length > MIN_ROUTE_LENGTH and r.lanelets[-1] not in self.junction
                                   and not r.turns_back and not self.lanelets[r.lanelets[-1]].drops]
        return self._routes[entry]

    def all_routes(self) -> list[Route]:
        return [r for e in self.entries() for r in self.routes_from(e)]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.vstack([np.vstack([ll.left, ll.right]) for ll in self.lanelets.values()])
        return pts.min(axis=0), pts.max(axis=0)

    # -- construction -----------------------------------------------------------------------

    def _consecutive(self, a: int, b: int) -> bool:
        return b in self.drivable[a].successors or a in self.drivable[b].successors

    def _minor(self, a: int, b: int) -> int:
        if (a in self.ring) != (b in self.ring):
            return b if a in self.ring else a
        return a if self.drivable[a].length < self.drivable[b].length else b

    def _neighbours(self, a: int, b: int) -> bool:
        la, lb = self.drivable[a], self.drivable[b]
        return (b in la.successors or a in lb.successors or bool(set(la.predecessors) & set(lb.predecessors))
                or bool(set(la.successors) & set(lb.successors)))

    def _build_route(self, ids: tuple[int, ...], spacing: float = 0.5) -> Route:
        pieces, widths = [], []
        for i in ids:
            ll = self.lanelets[i]
            c, w = ll.center, np.linalg.norm(ll.left - ll.right, axis=1)
            if pieces:  # consecutive lanelets share their joining point
                c, w = c[1:], w[1:]
            pieces.append(c)
            widths.append(w)
        raw = np.vstack(pieces)
        raw_w = np.concatenate(widths)
        center, s = resample(raw, spacing)
        raw_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))])
        return Route(ids, center, s, 0.5 * np.interp(s, raw_s, raw_w))


@contextmanager
def _quiet_reader() -> Iterator[None]:
    """commonroad-io logs a warning for every 2020a-style successor; the shipped maps have many."""
    logger = logging.getLogger("commonroad.common.reader.file_reader_xml")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():  # and warns of intersections it has already added
            warnings.simplefilter("ignore", UserWarning)
            yield
    finally:
        logger.setLevel(level)


def _overlap(a: Lanelet, b: Lanelet) -> bool:
    """Two lanes overlap where vehicles on them would drive through each other: by more than
    MERGE_OVERLAP, and thicker than a sliver along a shared border (lanes side by side on a map
    drawn a little wide are still two lanes of one road)."""
    common = a.polygon.intersection(b.polygon)
    return common.area > MERGE_OVERLAP and not common.buffer(-SLIVER).is_empty


def read_network(path: str | Path):
    """The map's commonroad-io LaneletNetwork (lanelets, traffic signs, location)."""
    path = Path(path)
    if not path.is_file():
        raise MapError(f"{path}: no such map file")
    try:
        with _quiet_reader():
            scenario, _ = XMLFileReader(str(path)).open(lanelet_assignment=False)
    except (ParseError, OSError, ValueError, KeyError, AttributeError, TypeError) as exc:
        raise MapError(f"{path}: not a readable CommonRoad XML file ({type(exc).__name__}: {exc})") from exc
    return scenario.lanelet_network


def load_map(path: str | Path) -> LaneletMap:
    path = Path(path)
    network = read_network(path)
    signs = {s.traffic_sign_id: {e.traffic_sign_element_id for e in s.traffic_sign_elements} for s in network.traffic_signs}
    lanelets = {ll.lanelet_id: _lanelet(path, ll, signs) for ll in network.lanelets}
    if not lanelets:
        raise MapError(f"{path}: no lanelet elements")
    m = _join_ring_riders(LaneletMap(path.stem, _join_gaps(lanelets), GeoLocation.of(network.location)))
    if not m.entries():
        raise MapError(f"{path}: no drivable lanelet without a predecessor, so no route into the map")
    return m


def _join_gaps(lanelets: dict[int, Lanelet]) -> dict[int, Lanelet]:
    """Join a dead end to the lane that starts a few metres straight ahead of it: the map lost
    their succession (left alone, the one's traffic would vanish beside the other's lead-in)."""
    drivable = {i: ll for i, ll in lanelets.items() if ll.drivable}
    ends = [ll for ll in drivable.values() if not any(s in drivable for s in ll.successors)]
    starts = [ll for ll in drivable.values() if not any(p in drivable for p in ll.predecessors)]
    out = dict(lanelets)
    for a in ends:
        ta = _unit(a.center[-1] - a.center[-2])
        for b in starts:
            gap = b.center[0] - a.center[-1]
            along, across = float(gap @ ta), abs(float(gap[0] * ta[1] - gap[1] * ta[0]))
            if (0.0 < along < GAP_JOIN and across < 0.5 * min(a.width, b.width)
                    and float(ta @ _unit(b.center[1] - b.center[0])) > np.cos(GAP_ANGLE)):
                out[a.id] = replace(out[a.id], successors=out[a.id].successors + (b.id,))
                out[b.id] = replace(out[b.id], predecessors=out[b.id].predecessors + (a.id,))
    return out


def _join_ring_riders(m: LaneletMap) -> LaneletMap:
    """Where an entry rides on a ring lanelet before the map merges them (both end at one ring
    lanelet), the entry ends where it starts riding and leads into the ring lanelet's rest, a
    lanelet of its own: the entry joins the ring's traffic there, upstream of any entry that
    merges where the map merges them, and two merges the map drew at one point become two."""
    drv, out = m.drivable, dict(m.lanelets)
    fresh = max(m.lanelets) + 1
    split: set[int] = set()
    for j in sorted(drv):
        if j in m.ring:
            continue
        for r in sorted({p for s in m.graph.successors(j) if s in m.ring for p in m.graph.predecessors(s)} & m.ring - split):
            at = _riding_from(drv[j], drv[r])
            if at is None:
                continue
            ring_at = float(LineString(drv[r].center).project(shapely.Point(_point_at(drv[j].center, at))))
            if not MIN_PIECE <= ring_at <= drv[r].length - MIN_PIECE:
                continue
            head, tail = _cut(drv[r], ring_at)
            rest = replace(tail, id=fresh, predecessors=(r, j))
            merged = set(drv[r].successors) & set(drv[j].successors)
            out[r] = replace(head, successors=(fresh,), stop_line=None)
            out[j] = replace(_cut(drv[j], at)[0], successors=tuple(fresh if s in merged else s for s in drv[j].successors))
            out[fresh] = rest
            for s in drv[r].successors:
                preds = [fresh if p == r else p for p in out[s].predecessors if not (p == j and s in merged)]
                out[s] = replace(out[s], predecessors=tuple(dict.fromkeys(preds)))
            split.add(r)
            fresh += 1
            break
    return m if not split else LaneletMap(m.name, out, m.location)


def _riding_from(entry: Lanelet, ring: Lanelet) -> float | None:
    """The arc length on `entry` from which it stays within RIDE_OFFSET of `ring`, if that
    leaves at least RIDE_LENGTH of riding."""
    pts, s = resample(entry.center, 0.5)
    line = LineString(ring.center)
    far = np.nonzero(np.array([line.distance(shapely.Point(p)) for p in pts]) > RIDE_OFFSET)[0]
    start = float(s[far[-1] + 1]) if len(far) else 0.0
    return start if s[-1] - start >= RIDE_LENGTH and start >= MIN_PIECE else None


def _point_at(line: np.ndarray, at: float) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    return np.array([np.interp(at, s, line[:, 0]), np.interp(at, s, line[:, 1])])


def _cut(ll: Lanelet, at: float) -> tuple[Lanelet, Lanelet]:
    """A lanelet cut in two where its centre line is `at` metres long; the pieces share the cut."""
    c = ll.center
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    k = int(np.clip(np.searchsorted(s, at), 1, len(s) - 1))
    t = (at - s[k - 1]) / max(s[k] - s[k - 1], 1e-9)
    left_cut, right_cut = ll.left[k - 1] + t * (ll.left[k] - ll.left[k - 1]), ll.right[k - 1] + t * (ll.right[k] - ll.right[k - 1])
    head = replace(ll, left=np.vstack([ll.left[:k], left_cut]), right=np.vstack([ll.right[:k], right_cut]))
    tail = replace(ll, left=np.vstack([left_cut, ll.left[k:]]), right=np.vstack([right_cut, ll.right[k:]]))
    return head, tail


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _lanelet(path: Path, ll: CrLanelet, signs: dict[int, set[SignId]]) -> Lanelet:
    left, right = np.asarray(ll.left_vertices, float), np.asarray(ll.right_vertices, float)
    if len(left) < 2 or len(right) < 2:
        raise MapError(f"{path}: lanelet {ll.lanelet_id}: a bound needs at least 2 points")
    if len(left) != len(right):  # some converters emit bounds of different resolution
        n = max(len(left), len(right))
        left, right = resample_n(left, n), resample_n(right, n)
    stop = ll.stop_line
    stop_pts = None if stop is None or stop.start is None else np.array([stop.start, stop.end], float)
    return Lanelet(
        id=ll.lanelet_id, left=left, right=right,
        successors=tuple(ll.successor), predecessors=tuple(ll.predecessor),
        types=frozenset(ll.lanelet_type), users=frozenset(ll.user_one_way | ll.user_bidirectional),
        stop_line=stop_pts, signs=frozenset().union(*(signs.get(s, set()) for s in ll.traffic_signs)),
    )


# -- geometry helpers ------------------------------------------------------------------------


def resample(poly: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline at (about) fixed arc-length spacing; returns points and arc length."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    poly = poly[np.concatenate([[True], seg > 1e-9])]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    n = max(int(np.ceil(s[-1] / spacing)) + 1, 2)
    s_new = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(s_new, s, poly[:, 0]), np.interp(s_new, s, poly[:, 1])]), s_new


def smooth_polyline(points: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along a polyline (sigma in points), extended linearly past both ends
    so that the ends neither stick in place nor pull the line towards them."""
    if len(points) < 3 or sigma <= 0:
        return points
    pad = int(3 * sigma) + 1
    head = points[0] + np.outer(np.arange(-pad, 0), points[1] - points[0])
    tail = points[-1] + np.outer(np.arange(1, pad + 1), points[-1] - points[-2])
    return gaussian_filter1d(np.vstack([head, points, tail]), sigma=sigma, axis=0, mode="nearest")[pad:-pad]


def resample_n(poly: np.ndarray, n: int) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])])

"""A lanelet map as a SUMO network: the lane graph written as plain XML, built by netconvert.

Every drivable lanelet outside a junction becomes a one-lane edge with the lanelet's centre line
as its shape; lanelets inside a junction become that junction's connections, with their centre
lines as the internal lanes' shapes, so vehicles drive the map's geometry everywhere. netconvert
does the rest: junction logic and right of way (from the approaches' signs and stop lines), the
roundabout, and the walking areas of the zebra crossings put on every arm of every junction.
"""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import sumo
from commonroad.scenario.lanelet import LaneletType
from shapely import STRtree
from shapely.geometry import LineString, Point, Polygon

from natproj_core.common.errors import InputError
from natproj_core.data.lanelet import LaneletMap, resample, smooth_polyline

NETCONVERT = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
A_LAT_CURVE = 3.5  # m/s^2; edge speed limits keep the lateral acceleration in curves below this
ARM_GAP = np.radians(45)  # lanes of one arm run within this angle of each other
ARM_REACH = 14.0  # m; the lanes of one arm are this close where the crossing spans them
FOOTPATH_LENGTH = 8.0  # m; the sidewalk stub at each corner where pedestrians appear and leave
CROSSING_WIDTH = 3.0  # m
ROAD_LANE_TYPES = frozenset({LaneletType.BUS_LANE, LaneletType.BICYCLE_LANE})  # a footpath stub keeps off these too
CROSSWALK_SETBACK = 9.0  # m from a junction to where a zebra crossing spans its arm: room for a car between them
MIN_PART = 1.0  # m; neither piece of an edge split by a crossing is shorter
# m before a junction from which a driver on a minor road sees the traffic with priority and
# takes a gap at speed (SUMO's 4.5 m has everyone crawl up to the line first; the maps draw
# nothing that blocks the view)
VISIBILITY = 30.0
# m before a zebra crossing from which a driver sees who is about to step onto it: nearer than
# at a junction, since SUMO's pedestrians step out whoever comes (from 20 m on, a driver came on
# too fast to stop for someone at 8 people a minute); nearer still and every driver brakes for an
# empty crossing as if to stop there (SUMO's 4.5 m: a crawl at 3 m/s; 8 m: 4 m/s on the
# roundabout's north arm, where the whole approach then took 12 s)
CROSSING_VISIBILITY = 16.0
MIN_WAIT_POS = 0.5  # m into a junction where a vehicle waits at the earliest
MIN_WAIT_LEAD = 2.0  # m; a link that netconvert gave no waiting point gets one this far in or more
CAR_ROOM = 11.0  # m of lane at the least between a crossing and its junction's shape: two cars queue there
CURVE_WINDOW = 3.0  # m over which a bend's heading change is measured
SMOOTHING = 2.0  # m; the Gaussian that takes the corners off the map's polylines
SWEPT_CLEARANCE = 2.8  # m between two links' centre lines below which two vehicles on them may touch (bodies cut inside curves)
STRAY_TOLERANCE = 0.3  # m taken off each side of a lane before looking for overlaps
STRAY_AREA = 0.5  # m^2 of overlap that makes a lane a junction's stray
MAX_REBUILDS = 4
TURNED_BACK = -0.5  # cosine: a link that leaves its lane this far from the lane's direction runs backwards
MINOR_LINK_STATES = frozenset("msw")  # SUMO link states that yield: minor, stop, all-way stop
LEAD_IN = 25.0  # m of straight road added before each entry: SUMO inserts vehicles there, off the map


class Priority:
    """Edge priorities netconvert derives right of way from: the ring first, signed approaches last."""

    YIELDING = 1
    ROAD = 2
    RING = 3


@dataclass(frozen=True)
class Crossing:
    """A zebra crossing over one arm of a junction, with the footpaths at its two ends."""

    node: str
    edges: tuple[str, ...]
    ends: tuple[str, str]
    origins: tuple[tuple[str, int], ...] = ()  # each junction-side edge and the lanelet at the junction its setback starts from


@dataclass(frozen=True)
class SumoNetwork:
    net_file: Path
    edges_of: dict[int, tuple[str, ...]]  # lanelet id -> its edges in driving order, outside junctions
    crossings: tuple[Crossing, ...]
    lane_width: dict[str, float]  # SUMO lane id -> width, for the lanes of those edges
    lane_length: dict[str, float]  # SUMO lane id -> length, for every lane, internal ones too
    stop_sign_lanes: frozenset[str]  # lanes that end at a stop sign of their own (not the other lanes into its junction)
    junctions: frozenset[str]  # the nodes that are junctions of the map (not joints of two lanelets)
    edge_ends: dict[str, tuple[str, str]]  # edge id -> (from node, to node)
    lane_shape: dict[str, np.ndarray] = field(default_factory=dict)  # SUMO lane id -> (n, 2) centre line, for those edges' lanes
    minor_approaches: frozenset[str] = frozenset()  # edges into a junction (not a ring) whose every link yields

    @cached_property
    def lanelet_of(self) -> dict[str, int]:
        """Edge id -> the lanelet it is (a part of)."""
        return {e: i for i, edges in self.edges_of.items() for e in edges}

    def ends_at_junction(self, edge: str) -> bool:
        return self.edge_ends.get(edge, ("", ""))[1] in self.junctions

    def on_minor_road(self, routes: list[list[str]]) -> bool:
        """Whether an entry is on a minor road: each of its routes (edges) comes to a junction
        off the ring from an approach whose every link yields. The junctions where a road only
        forks or merges may come first: what makes a road minor is that nothing on it goes on
        without giving way."""
        return all(any(e in self.minor_approaches for e in edges) for edges in routes)

    def route(self, lanelets: tuple[int, ...]) -> list[str]:
        return [e for i in lanelets for e in self.edges_of.get(i, ())]

    def room(self, crossing: Crossing, edge: str) -> float:
        """Metres of lane between `crossing` and the junction on the side of its edge `edge`,
        over lanelet joints (nodes with one lane in and one out)."""
        forward = self.edge_ends[edge][0] == crossing.node
        total, e = 0.0, edge
        for _ in range(len(self.edge_ends)):
            total += self.lane_length[f"{e}_0"]
            node = self.edge_ends[e][1 if forward else 0]
            if node in self.junctions:
                return total
            nxt = [o for o, (a, b) in self.edge_ends.items() if (a if forward else b) == node]
            if len(nxt) != 1:
                return total
            e = nxt[0]
        return total

    def waiting_room(self, edges: list[str]) -> float:
        """The least room along `edges` between a zebra crossing and the junction it leads into:
        a vehicle longer than that waiting at the junction stands on the crossing."""
        rooms = [self.room(c, e) for c in self.crossings for e in c.edges
                 if e in edges and self.edge_ends[e][0] == c.node]
        return min(rooms, default=float("inf"))


class _Nodes:
    """Union-find over lanelet ends: a lanelet's end is its successors' start; a junction
    lanelet's start is its end (it shrinks into its junction's node)."""

    def __init__(self) -> None:
        self.parent: dict[tuple[str, int], tuple[str, int]] = {}

    def find(self, k: tuple[str, int]) -> tuple[str, int]:
        self.parent.setdefault(k, k)
        while self.parent[k] != k:
            self.parent[k] = self.parent[self.parent[k]]
            k = self.parent[k]
        return k

    def union(self, a: tuple[str, int], b: tuple[str, int]) -> None:
        self.parent[self.find(a)] = self.find(b)


def _cluster(lmap: LaneletMap, junction: set[int]) -> _Nodes:
    nodes = _Nodes()
    for i in lmap.drivable:
        nodes.find(("s", i))
        for s in lmap.graph.successors(i):
            nodes.union(("e", i), ("s", s))
        if i in junction:
            nodes.union(("s", i), ("e", i))
    # Two junction lanelets that cross or overlap share one junction's right of way, even where
    # no lane joins them: SUMO knows no conflicts between the links of two nodes.
    for a, b in (*lmap.crossing_pairs, *lmap.overlapping_pairs):
        if a in junction and b in junction:
            nodes.union(("s", a), ("s", b))
    return nodes


def _junction_lanelets(lmap: LaneletMap, extra: set[int]) -> tuple[set[int], _Nodes]:
    """The map's junction lanelets and `extra`, plus any lanelet whose two ends fell into one junction."""
    junction = set(lmap.junction) | extra
    while True:
        nodes = _cluster(lmap, junction)
        inside = {i for i in lmap.drivable if i not in junction and nodes.find(("s", i)) == nodes.find(("e", i))}
        if not inside:
            return junction, nodes
        junction |= inside


def _fmt(points: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in points)


def _smooth_edge(lmap: LaneletMap, i: int, junction: set[int]) -> np.ndarray:
    """A lanelet's centre line resampled every metre and smoothed over a couple of metres together
    with its sole neighbours, so the corners where two lanelets meet are rounded too: a vehicle on
    SUMO's polyline turns at its vertices, and a kink there would be a jolt."""
    own = lmap.drivable[i].center
    before = [p for p in lmap.graph.predecessors(i) if p not in junction]
    after = [s for s in lmap.graph.successors(i) if s not in junction]
    head = lmap.drivable[before[0]].center[:-1] if len(before) == 1 and lmap.graph.out_degree(before[0]) == 1 else own[:0]
    tail = lmap.drivable[after[0]].center[1:] if len(after) == 1 and lmap.graph.in_degree(after[0]) == 1 else own[:0]
    line = np.vstack([head, own, tail])
    pts, s = resample(line, 1.0)
    smooth = smooth_polyline(pts, SMOOTHING)
    raw_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    start, end = raw_s[len(head)], raw_s[len(head) + len(own) - 1]
    keep = (s >= start - 1e-9) & (s <= end + 1e-9)
    return smooth[keep] if keep.sum() >= 2 else own


def curve_speed(line: np.ndarray, limit: float) -> float:
    """The speed at which the tightest bend of a line (its heading change over CURVE_WINDOW
    metres) gives A_LAT_CURVE of lateral acceleration, at most `limit`."""
    pts, _ = resample(line, 0.5)
    k = int(CURVE_WINDOW / 0.5)
    if len(pts) < k + 2:
        return limit
    heading = np.unwrap(np.arctan2(*np.diff(pts, axis=0).T[::-1]))
    kappa = np.abs(heading[k:] - heading[:-k]).max() / CURVE_WINDOW
    return float(min(limit, np.sqrt(A_LAT_CURVE / max(kappa, 1e-6))))


def _link_speeds(net: ET.Element, limit: float) -> dict[tuple[str, str], float]:
    """Each link's speed through its junction, from the bends of its internal lanes and of the
    joins to the lanes before and after (netconvert averages the radius and misses tight ends)."""
    shapes = {lane.get("id"): np.array([[float(v) for v in p.split(",")] for p in lane.get("shape").split()])
              for lane in net.iter("lane")}
    out = {}
    for c in net.iter("connection"):
        frm, via = c.get("from", ""), c.get("via")
        if frm.startswith(":") or not via:
            continue
        line = [shapes[f"{frm}_{c.get('fromLane')}"][-2:], shapes[via]]
        nxt = next((d for d in net.iter("connection") if d.get("from") == via[:via.rindex("_")] and d.get("via")), None)
        if nxt is not None:
            line.append(shapes[nxt.get("via")])
        line.append(shapes[f"{c.get('to')}_{c.get('toLane')}"][:2])
        out[(frm, c.get("to"))] = curve_speed(np.vstack(line), limit)
    return out


def _wait_positions(net: ET.Element, junctions: set[str], ring_nodes: set[str]) -> dict[tuple[str, str], float]:
    """Where a link's vehicles wait inside a junction (netconvert's internal junction), moved
    back where netconvert put it on or beside the path of a conflicting link: netconvert puts it
    where the centre lines meet, and at a shallow angle the waiting car's front corner stands
    in the other path. A minor link at one of `ring_nodes` that netconvert gave no waiting point
    (a roundabout entry merging) gets one where its path comes within SWEPT_CLEARANCE of the
    ring's, if that is at least MIN_WAIT_LEAD in: its drivers wait at the conflict, not at the
    junction's edge, so the gap they need is the time to clear the merge."""
    shapes = {lane.get("id"): LineString([tuple(map(float, p.split(","))) for p in lane.get("shape").split()])
              for lane in net.iter("lane") if lane.get("id", "").startswith(":")}
    after = {c.get("from"): c.get("via") for c in net.iter("connection") if c.get("from", "").startswith(":") and c.get("via")}
    links: dict[str, dict[int, tuple[str, str, str]]] = {}
    for c in net.iter("connection"):
        via, frm = c.get("via"), c.get("from", "")
        if via and not frm.startswith(":") and via in shapes:
            node, index, _ = via[1:].rsplit("_", 2)
            if node in junctions:
                links.setdefault(node, {})[int(index)] = (frm, c.get("to"), via)
    out = {}
    for j in net.iter("junction"):
        node = j.get("id")
        if node not in links:
            continue
        requests = {int(r.get("index")): r for r in j.iter("request")}
        for i, (frm, to, via) in links[node].items():
            cont = requests[i].get("cont") == "1" and via[:via.rindex("_")] in after
            if not cont and (node not in ring_nodes or "1" not in requests[i].get("response")):
                continue
            wait = shapes[via]
            path = _through(shapes, after, via) if cont else wait
            # A foe's whole way through: a link with a waiting point of its own goes on in a
            # second internal lane, and a merge is where that one ends.
            foes = [_through(shapes, after, v) for k, (f, _, v) in links[node].items()
                    if f != frm and requests[i].get("foes")[::-1][k] == "1"]
            close = [foe for foe in foes if foe.distance(Point(wait.coords[-1])) < SWEPT_CLEARANCE]
            if not close:
                continue
            reach = 0.0  # how far in the link's path stays clear of all of them
            while reach + 0.25 < wait.length and all(foe.distance(path.interpolate(reach + 0.25)) >= SWEPT_CLEARANCE for foe in close):
                reach += 0.25
            if cont:
                out[(frm, to)] = max(reach, MIN_WAIT_POS)  # no clear point at all: wait as soon as in
            elif reach >= MIN_WAIT_LEAD:
                out[(frm, to)] = reach
    return out


def _through(shapes: dict[str, LineString], after: dict[str, str], via: str) -> LineString:
    """A link's path through its junction: its internal lane and the one after its waiting point, if any."""
    nxt = after.get(via[:via.rindex("_")])
    return LineString(list(shapes[via].coords) + list(shapes[nxt].coords)[1:]) if nxt else shapes[via]


@dataclass
class _Plain:
    """The plain-XML network being written: nodes, edges, connections, crossings."""

    nodes: list[str]
    edges: list[str]
    connections: list[str]

    def write(self, folder: Path) -> tuple[Path, Path, Path]:
        files = (folder / "map.nod.xml", folder / "map.edg.xml", folder / "map.con.xml")
        for path, root, lines in zip(files, ("nodes", "edges", "connections"), (self.nodes, self.edges, self.connections)):
            path.write_text(f"<{root}>\n" + "\n".join(lines) + f"\n</{root}>\n")
        return files


@dataclass
class _Edge:
    id: str
    lanelet: int
    start: str  # node ids
    end: str
    shape: np.ndarray


def build_network(lmap: LaneletMap, folder: Path, speed_limit: float) -> SumoNetwork:
    """Build the network; where netconvert's junction geometry lies over a lane that does not
    enter or leave that junction, the lane joins the junction and the network is built again."""
    folder.mkdir(parents=True, exist_ok=True)
    extra: set[int] = set()
    setbacks: dict[int, float] = {}
    for _ in range(MAX_REBUILDS):
        net = _build(lmap, folder, speed_limit, extra, setbacks)
        root = ET.parse(net.net_file).getroot()
        strays = (_stray_lanelets(root, net, lmap) | _turned_back(root, net, lmap)) - extra
        further = _short_of_junction(net, setbacks)
        if not strays and not further:
            break
        extra |= strays
        setbacks.update(further)
    return net


def _turned_back(root: ET.Element, net: SumoNetwork, lmap: LaneletMap) -> set[int]:
    """Lanelets whose edge netconvert pushed past the next node: a lanelet shorter than the
    junction shapes at its two ends is cut to a stub beyond its own end, and the link from it
    runs backwards into the next lane (the bodies on it jump back). Such a lanelet joins the
    junction, so that one node holds both ends; but an entry, where traffic comes into the map,
    never does: the stub is then the next lane, a short piece that a crossing cut off."""
    entries = set(lmap.entries())
    shapes = {lane.get("id"): np.array([p.split(",") for p in lane.get("shape").split()], float)
              for lane in root.iter("lane")}
    out = set()
    for c in root.iter("connection"):
        frm, via = c.get("from", ""), c.get("via")
        if not via or frm.startswith(":") or f"{frm}_0" not in shapes or frm not in net.lanelet_of:
            continue
        before, link = shapes[f"{frm}_0"], shapes[via]
        if len(link) < 2 or np.linalg.norm(link[-1] - link[0]) < 0.1:
            continue
        if _unit(before[-1] - before[-2]) @ _unit(link[-1] - link[0]) < TURNED_BACK:
            to = c.get("to", "")
            stub = to if net.lanelet_of[frm] in entries and to in net.lanelet_of else frm
            out.add(net.lanelet_of[stub])
    return out


def _short_of_junction(net: SumoNetwork, setbacks: dict[int, float]) -> dict[int, float]:
    """Setbacks that must grow: netconvert cuts a lane where its junction's shape begins, so the
    lane between a crossing and the junction can be far shorter than CROSSWALK_SETBACK; a car
    stopping there would stand on the crossing. Each such arm moves out by what is missing."""
    out: dict[int, float] = {}
    for crossing in net.crossings:
        for edge, origin in crossing.origins:
            missing = CAR_ROOM - net.room(crossing, edge)
            if missing > 0:
                out[origin] = max(out.get(origin, 0.0), setbacks.get(origin, CROSSWALK_SETBACK) + missing + MIN_PART)
    return out


def _stray_lanelets(root: ET.Element, net: SumoNetwork, lmap: LaneletMap) -> set[int]:
    """Lanelets whose lane lies under a junction's internal lanes without entering or leaving it."""
    lanelet_of = net.lanelet_of
    ends: dict[str, tuple[str, str]] = {}
    areas: list[tuple[str, str, Polygon]] = []  # owner (edge or junction), lane id, footprint
    for edge in root.iter("edge"):
        internal = edge.get("function") == "internal"
        if edge.get("function") not in (None, "internal"):
            continue
        if not internal:
            ends[edge.get("id")] = (edge.get("from"), edge.get("to"))
        for lane in edge.iter("lane"):
            if "pedestrian" == lane.get("allow"):
                continue
            pts = [tuple(map(float, p.split(","))) for p in lane.get("shape").split()]
            if len(pts) < 2:
                continue
            owner = edge.get("id")[1:].rsplit("_", 1)[0] if internal else edge.get("id")
            areas.append((owner if not internal else f"J:{owner}", lane.get("id"), LineString(pts).buffer(0.5 * float(lane.get("width", 3.2)) - STRAY_TOLERANCE)))
    tree = STRtree([a for *_, a in areas])
    strays = set()
    for k, (owner, _, area) in enumerate(areas):
        if owner.startswith("J:") or owner not in lanelet_of:
            continue
        for j in tree.query(area, predicate="intersects"):
            other, _, foot = areas[j]
            if not other.startswith("J:"):
                continue
            node = other[2:].rsplit("_", 1)[0]
            if node not in net.junctions or node in ends[owner] or area.intersection(foot).area < STRAY_AREA:
                continue
            strays |= _stray_remedy(lmap, lanelet_of[owner])
    return strays


def _stray_remedy(lmap: LaneletMap, i: int) -> set[int]:
    """The lanelets that join the junction a lanelet lies under: the lanelet itself, but never
    the ring, and not an entry or an exit, where traffic comes into or leaves the map (its
    routes would be lost): their next lanelets join, so that the entry or exit ends at the junction."""
    g = lmap.graph
    if i in lmap.ring:
        return set()
    if g.in_degree(i) == 0:
        return set(g.successors(i)) - lmap.ring
    if g.out_degree(i) == 0:
        return set(g.predecessors(i)) - lmap.ring
    return {i}


@dataclass
class _Layout:
    """The network before netconvert: node positions, each lanelet's edges, the ways through
    the junctions, each lanelet's priority and the lanelets before a stop sign."""

    junction_nodes: list[str]
    position: dict[str, np.ndarray]
    parts: dict[int, list[_Edge]]
    paths: dict[tuple[int, int], tuple[int, ...]]
    priority: dict[int, int]
    stop_lanelets: frozenset[int]  # the lanelets whose way through the next junction has a stop sign


def _layout(lmap: LaneletMap, extra: set[int]) -> _Layout:
    junction, nodes = _junction_lanelets(lmap, extra)
    drv = lmap.drivable
    node_id: dict[tuple[str, int], str] = {}
    members: dict[str, list[np.ndarray]] = {}
    for i, ll in drv.items():
        for end, point in (("s", ll.center[0]), ("e", ll.center[-1])):
            nid = node_id.setdefault(nodes.find((end, i)), f"n{len(node_id)}")
            members.setdefault(nid, []).append(point)
    position = {nid: np.mean(pts, axis=0) for nid, pts in members.items()}
    junction_nodes = sorted({node_id[nodes.find(("s", i))] for i in junction}, key=lambda n: int(n[1:]))

    parts = {i: [_Edge(f"L{i}", i, node_id[nodes.find(("s", i))], node_id[nodes.find(("e", i))],
                       _smooth_edge(lmap, i, junction))] for i in drv if i not in junction}
    for i, pieces in parts.items():  # a gap in the map between a lane and the next: the next bridges it
        before = [p for p in lmap.graph.predecessors(i) if p in parts]
        if len(before) == 1 and np.linalg.norm(parts[before[0]][-1].shape[-1] - pieces[0].shape[0]) > MIN_PART:
            pieces[0].shape = np.vstack([parts[before[0]][-1].shape[-1:], pieces[0].shape])
    for i in lmap.entries():  # vehicles enter the map at speed, spaced by SUMO's car following
        if i in parts:
            e = parts[i][0]
            back = e.shape[0] - LEAD_IN * _unit(e.shape[1] - e.shape[0])
            e.shape = np.vstack([back, e.shape])
            position[e.start] = back
    paths = _junction_paths(lmap, junction, set(parts))
    yielding = {a for (a, _), via in paths.items() if drv[a].yields or any(drv[j].yields for j in via)}
    signed = {a for (a, _), via in paths.items() if any(s.name == "STOP" for j in (a, *via) for s in drv[j].signs)}
    priority = {i: Priority.RING if i in lmap.ring else Priority.YIELDING if i in yielding else Priority.ROAD for i in parts}
    return _Layout(junction_nodes, position, parts, paths, priority, frozenset(signed))


def _build(lmap: LaneletMap, folder: Path, speed_limit: float, extra: set[int], setbacks: dict[int, float]) -> SumoNetwork:
    lay = _layout(lmap, extra)
    drv, parts, position, paths, priority = lmap.drivable, lay.parts, lay.position, lay.paths, lay.priority
    junction_nodes = lay.junction_nodes
    plain = _Plain([], [], [])
    links: list[tuple[str, str]] = []
    over_crossings: set[tuple[str, str]] = set()
    crossings = _Crosswalks(lmap, parts, position, plain, setbacks).place(junction_nodes)
    for nid, pos in position.items():
        # Not `priority_stop`, which halts every link that yields, a left turn off the major
        # road too: a stop-sign driver's standstill is a planned stop of their own (simulate.Stop).
        plain.nodes.append(f'  <node id="{nid}" x="{pos[0]:.3f}" y="{pos[1]:.3f}" type="priority"/>')
    for i, pieces in parts.items():
        ll = drv[i]
        for e in pieces:
            plain.edges.append(
                f'  <edge id="{e.id}" from="{e.start}" to="{e.end}" priority="{priority[i]}" numLanes="1" '
                f'speed="{curve_speed(e.shape, speed_limit):.2f}" width="{ll.width:.2f}" spreadType="center" '
                f'disallow="pedestrian" shape="{_fmt(e.shape)}"/>'
            )
        over_crossings |= {(a.id, b.id) for a, b in zip(pieces, pieces[1:])}  # a lanelet is split only at a crossing
    links += sorted(over_crossings)
    ring_ways: dict[tuple[str, str], np.ndarray] = {}  # the ring's own ways through a junction, on the map's line
    for (a, b), via in paths.items():
        links.append((parts[a][-1].id, parts[b][0].id))
        if via and all(i in lmap.ring for i in via):
            ring_ways[links[-1]] = np.vstack([parts[a][-1].shape, *(drv[i].center for i in via), parts[b][0].shape])
    ring_edges = [e for i in sorted(lmap.ring) if i in parts for e in parts[i]]
    ring_nodes = {n for e in ring_edges for n in (e.start, e.end)}
    if ring_edges:
        plain.edges.append(f'  <roundabout nodes="{" ".join(sorted(ring_nodes))}" edges="{" ".join(e.id for e in ring_edges)}"/>')
    net_file = folder / "map.net.xml"
    crossing_lines = plain.connections
    ring_shapes: dict[tuple[str, str], np.ndarray] = {}
    for _ in range(2 if ring_ways else 1):
        plain.connections = crossing_lines + [f'  <connection from="{a}" to="{b}" fromLane="0" toLane="0"'
                                              + (f' shape="{_fmt(ring_shapes[(a, b)])}"' if (a, b) in ring_shapes else "") + "/>" for a, b in links]
        nod, edg, con = plain.write(folder)
        _netconvert(lmap.name, nod, edg, con, net_file)
        first = ET.parse(net_file).getroot()
        ring_shapes = _ring_link_shapes(first, ring_ways)
    # Built again with what the first build shows: the conflicts its centre lines missed and
    # the speeds its bends allow.
    speeds, waits = _link_speeds(first, speed_limit), _wait_positions(first, set(junction_nodes), ring_nodes)
    prohibitions = (_swept_conflicts(first, {e.id: priority[i] for i, pieces in parts.items() for e in pieces}, set(junction_nodes))
                    + _ring_first(first, {e.id for e in ring_edges}))
    for _ in range(MAX_REBUILDS):
        plain.connections = crossing_lines + _connection_lines(links, speeds, waits, over_crossings, ring_shapes) + prohibitions
        nod, edg, con = plain.write(folder)
        _netconvert(lmap.name, nod, edg, con, net_file)
        # The prohibitions give links foes the first build did not show: a waiting point that
        # was clear of the first build's foes may stand in a new foe's path.
        again = _wait_positions(ET.parse(net_file).getroot(), set(junction_nodes), ring_nodes)
        closer = {k: v for k, v in again.items() if v < waits.get(k, np.inf) - 0.01}
        if not closer:
            break
        waits |= closer
    return _network(net_file, lmap, lay, crossings, ring_nodes)


def _ring_link_shapes(net: ET.Element, ways: dict[tuple[str, str], np.ndarray]) -> dict[tuple[str, str], np.ndarray]:
    """The ring's links through a junction along the map's ring lanelets, from where netconvert
    cut the lane before to where it cut the lane after: netconvert's own curve between the two
    bends tighter than the ring, out over the lanes that leave it there."""
    ends = {lane.get("id"): np.array([p.split(",") for p in lane.get("shape").split()], float)[[0, -1]]
            for lane in net.iter("lane")}
    out = {}
    for (a, b), way in ways.items():
        pts, _ = resample(way, 1.0)
        line = LineString(smooth_polyline(pts, SMOOTHING))
        start, end = line.project(Point(ends[f"{a}_0"][1])), line.project(Point(ends[f"{b}_0"][0]))
        if end - start > 2 * MIN_PART:
            part = [line.interpolate(x) for x in np.linspace(start, end, max(int((end - start) / 1.0), 2) + 1)]
            out[(a, b)] = np.array([(p.x, p.y) for p in part])
    return out


def _connection_lines(links: list[tuple[str, str]], speeds: dict[tuple[str, str], float],
                      waits: dict[tuple[str, str], float], over_crossings: set[tuple[str, str]],
                      shapes: dict[tuple[str, str], np.ndarray]) -> list[str]:
    """The links as netconvert's connections, with their speeds and waiting points. Drivers see
    the traffic they yield to from VISIBILITY metres out, and a zebra crossing from
    CROSSING_VISIBILITY."""
    return [f'  <connection from="{a}" to="{b}" fromLane="0" toLane="0"' + (f' speed="{speeds[(a, b)]:.2f}"' if (a, b) in speeds else "")
            + (f' contPos="{waits[(a, b)]:.2f}"' if (a, b) in waits else "") + (f' shape="{_fmt(shapes[(a, b)])}"' if (a, b) in shapes else "")
            + f' visibility="{CROSSING_VISIBILITY if (a, b) in over_crossings else VISIBILITY:.1f}"' + "/>"
            for a, b in links]


def _network(net_file: Path, lmap: LaneletMap, lay: _Layout, crossings, ring_nodes: set[str]) -> SumoNetwork:
    """The built network with what the simulation needs to know of it."""
    drv, parts = lmap.drivable, lay.parts
    root = ET.parse(net_file).getroot()
    lanes = list(root.iter("lane"))
    lane_length = {lane.get("id"): float(lane.get("length")) for lane in lanes}
    ours = {f"{e.id}_0" for pieces in parts.values() for e in pieces}
    lane_shape = {lane.get("id"): np.array([p.split(",") for p in lane.get("shape").split()], float)
                  for lane in lanes if lane.get("id") in ours}
    # netconvert leaves out a crossing it cannot fit between its edges; people sent over it
    # would jump the road where it should be.
    built = {e.get("id")[1:].rsplit("_", 1)[0] for e in root.iter("edge") if e.get("function") == "crossing"}
    crossings = tuple(c for c in crossings if c.node in built)
    return SumoNetwork(
        net_file, {i: tuple(e.id for e in pieces) for i, pieces in parts.items()}, crossings,
        {f"{e.id}_0": drv[i].width for i, pieces in parts.items() for e in pieces}, lane_length,
        frozenset(f"{parts[a][-1].id}_0" for a in lay.stop_lanelets),
        frozenset(lay.junction_nodes), {e.id: (e.start, e.end) for pieces in parts.values() for e in pieces}, lane_shape,
        _minor_approaches(root, lay, ring_nodes),
    )


def _minor_approaches(root: ET.Element, lay: _Layout, ring_nodes: set[str]) -> frozenset[str]:
    """The edges into a junction off the ring that have no link with right of way: the minor
    roads, which carry less traffic than the roads they join (SimConfig.minor_arrivals_per_minute)."""
    end = {e.id: e.end for pieces in lay.parts.values() for e in pieces}
    junctions = set(lay.junction_nodes) - ring_nodes
    states: dict[str, set[str]] = {}
    for c in root.iter("connection"):
        edge = c.get("from")
        if end.get(edge) in junctions and c.get("via"):
            states.setdefault(edge, set()).add(c.get("state"))
    return frozenset(e for e, s in states.items() if s <= MINOR_LINK_STATES)


@dataclass(frozen=True)
class _Site:
    """Where a crossing may span a lane: the lanelet, its arc length there, and the direction
    pointing away from the junction."""

    lanelet: int
    incoming: bool
    at: float
    point: np.ndarray
    away: np.ndarray
    origin: int  # the lanelet at the junction the setback was walked from

    def beside(self, other: _Site) -> bool:
        return float(np.linalg.norm(self.point - other.point)) < ARM_REACH and float(self.away @ other.away) > np.cos(ARM_GAP)


class _Crosswalks:
    """Zebra crossings on the arms of junctions, a few metres out: each edge of the arm is split
    there at one shared node, with a footpath stub on either side of the road."""

    def __init__(self, lmap: LaneletMap, parts: dict[int, list[_Edge]], position: dict[str, np.ndarray], plain: _Plain,
                 setbacks: dict[int, float]):
        self.lmap, self.parts, self.position, self.plain, self.setbacks = lmap, parts, position, plain, setbacks
        lanes = [ll for ll in lmap.lanelets.values() if ll.drivable or ll.types & ROAD_LANE_TYPES]
        self.road = STRtree([ll.polygon for ll in lanes])

    def place(self, junction_nodes: list[str]) -> tuple[Crossing, ...]:
        """One crossing per arm: the lane ends that leave or enter junctions, a setback out, side
        by side and parallel, whichever junction node each of them meets (a roundabout's entry
        and exit meet the ring at different nodes but are one arm)."""
        at_junction = set(junction_nodes)
        sites: list[_Site] = []
        for i, pieces in self.parts.items():
            if i in self.lmap.ring:
                continue
            for incoming in (True, False):
                node = pieces[-1].end if incoming else pieces[0].start
                if node in at_junction:
                    site = self._site(i, incoming, self.setbacks.get(i, CROSSWALK_SETBACK))
                    if site and all(site.lanelet != other.lanelet for other in sites):
                        sites.append(site)
        arms: list[list[_Site]] = []
        for site in sites:
            arm = next((arm for arm in arms if all(site.beside(other) for other in arm)), None)
            if arm is None:
                arms.append([site])
            else:
                arm.append(site)
        return tuple(c for c in (self._cross(arm, k) for k, arm in enumerate(arms)) if c)

    def _site(self, i: int, incoming: bool, setback: float) -> _Site | None:
        found = self._setback(i, incoming, setback)
        if found is None:
            return None
        j, at = found
        line = LineString(self.parts[j][0].shape)
        ahead = np.asarray(line.interpolate(min(at + 0.5, line.length)).coords[0]) - np.asarray(line.interpolate(max(at - 0.5, 0.0)).coords[0])
        return _Site(j, incoming, at, np.asarray(line.interpolate(at).coords[0]), _unit(ahead) * (-1.0 if incoming else 1.0), i)

    def _cross(self, arm: list[_Site], k: int) -> Crossing | None:
        splits = [(site.lanelet, site.incoming, self.parts[site.lanelet][0], site.at, site.point) for site in arm]
        tangents = [site.away for site in arm]
        node = np.mean([p for *_, p in splits], axis=0)
        along = _unit(np.sum(tangents, axis=0))
        normal = np.array([-along[1], along[0]])
        half = max(abs(float((p - node) @ normal)) + 0.5 * self.lmap.drivable[i].width for i, _, _, _, p in splits) + 0.5
        stubs = [node + side * (half + FOOTPATH_LENGTH) * normal for side in (1.0, -1.0)]
        if any(len(self.road.query(LineString([node + side * half * normal, stub]), predicate="intersects"))
               for side, stub in zip((1.0, -1.0), stubs)):
            return None  # a stub would lead pedestrians over another lane
        xid = f"x{k}"
        self.position[xid] = node
        across = LineString([node - 30.0 * normal, node + 30.0 * normal])
        inner = []
        for i, incoming, edge, at, _ in splits:
            head, tail = _split(edge.shape, _where_crossed(edge.shape, across, at))
            if incoming:
                self.parts[i] = [_Edge(edge.id, i, edge.start, xid, head), _Edge(f"{edge.id}x", i, xid, edge.end, tail)]
                inner.append(self.parts[i][1].id)
            else:
                self.parts[i] = [_Edge(f"{edge.id}x", i, edge.start, xid, head), _Edge(edge.id, i, xid, edge.end, tail)]
                inner.append(self.parts[i][0].id)
        feet = []
        for side, stub in zip("lr", stubs):
            fid = f"F{xid}{side}"
            self.plain.nodes.append(f'  <node id="p{fid}" x="{stub[0]:.3f}" y="{stub[1]:.3f}" type="priority"/>')
            self.plain.edges.append(f'  <edge id="{fid}" from="p{fid}" to="{xid}" numLanes="1" allow="pedestrian" '
                                    f'width="2.00" speed="2.00"/>')
            feet.append(fid)
        self.plain.connections.append(f'  <crossing node="{xid}" edges="{" ".join(sorted(inner))}" priority="true" width="{CROSSING_WIDTH}"/>')
        origins = tuple(sorted(zip(inner, (site.origin for site in arm))))
        return Crossing(xid, tuple(sorted(inner)), (feet[0], feet[1]), origins)

    def _setback(self, i: int, incoming: bool, setback: float) -> tuple[int, float] | None:
        """The lanelet `setback` metres out from the junction along the arm, walking over
        lanelet joints where the lane neither forks nor merges nor jumps, and the arc length there."""
        covered = 0.0
        while True:
            if len(self.parts[i]) > 1:
                return None  # already split by another crossing
            length = LineString(self.parts[i][0].shape).length
            if covered + length >= setback + MIN_PART:
                at = setback - covered
                at = min(max(at, MIN_PART), length - MIN_PART)
                return i, (length - at if incoming else at)
            g = self.lmap.graph
            nxt = list(g.predecessors(i)) if incoming else list(g.successors(i))
            if not self._continues(i, nxt, incoming):
                return None
            covered += length
            i = nxt[0]

    def _continues(self, i: int, nxt: list[int], incoming: bool) -> bool:
        """The arm goes on into the one next lanelet: no fork, merge or gap in the map between them."""
        g = self.lmap.graph
        if len(nxt) != 1 or nxt[0] not in self.parts or (g.out_degree(nxt[0]) if incoming else g.in_degree(nxt[0])) != 1:
            return False
        here, there = self.parts[i][0].shape, self.parts[nxt[0]][0].shape
        return float(np.linalg.norm(here[0] - there[-1] if incoming else here[-1] - there[0])) <= MIN_PART


def _where_crossed(shape: np.ndarray, line: LineString, default: float) -> float:
    """Arc length at which `line` crosses an edge's shape (away from its ends): an arm's edges are
    split in one line, so the crossing spans each at its stop line."""
    path = LineString(shape)
    hit = path.intersection(line)
    if hit.is_empty or hit.geom_type != "Point":
        return default
    at = path.project(hit)
    return at if MIN_PART <= at <= path.length - MIN_PART else default


def _split(shape: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
    cut = np.array([np.interp(at, s, shape[:, 0]), np.interp(at, s, shape[:, 1])])
    return np.vstack([shape[s < at], cut]), np.vstack([cut, shape[s > at]])


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.array([1.0, 0.0])


def _swept_conflicts(net: ET.Element, priority: dict[str, int], junctions: set[str]) -> list[str]:
    """Prohibitions for pairs of links of a junction whose vehicles' boxes would touch though
    their centre lines never cross (netconvert lets opposite left turns pass each other): one of
    them yields, the one from the lower-priority approach, else the one that comes later in the
    junction's order. Two straight links pass each other as two lanes of a road do."""
    shapes = {lane.get("id"): LineString([tuple(map(float, p.split(","))) for p in lane.get("shape").split()])
              for lane in net.iter("lane") if lane.get("id", "").startswith(":")}
    links: dict[str, list[tuple[int, str, str, LineString]]] = {}
    for c in net.iter("connection"):
        via, frm = c.get("via"), c.get("from", "")
        if via and not frm.startswith(":") and via in shapes:
            node, index, _ = via[1:].rsplit("_", 2)  # ':<node>_<link index>_<lane>'
            if node in junctions:
                links.setdefault(node, []).append((int(index), frm, c.get("to"), shapes[via], c.get("dir")))
    foes = {j.get("id"): {int(r.get("index")): r.get("foes")[::-1] for r in j.iter("request")}
            for j in net.iter("junction") if j.get("type") != "internal"}
    out = []
    for node, group in sorted(links.items()):
        group.sort()
        for k, (i, a_from, a_to, a_shape, a_dir) in enumerate(group):
            for j, b_from, b_to, b_shape, b_dir in group[k + 1:]:
                # Links from one lane follow each other in; links into one lane are foes already.
                if a_from == b_from or a_to == b_to or foes[node][i][j] == "1" or a_dir == b_dir == "s":
                    continue
                if a_shape.distance(b_shape) < SWEPT_CLEARANCE:
                    first = (a_from, a_to) if priority.get(a_from, 0) >= priority.get(b_from, 0) else (b_from, b_to)
                    second = (b_from, b_to) if first == (a_from, a_to) else (a_from, a_to)
                    out.append(f'  <prohibition prohibitor="{first[0]}->{first[1]}" prohibited="{second[0]}->{second[1]}"/>')
    return out


def _ring_first(net: ET.Element, ring_edges: set[str]) -> list[str]:
    """Prohibitions that give the ring's own links right of way over every link that merges into
    the same ring lane. netconvert takes a node's main direction from the geometry of its edges,
    and where they are stubs (a node where three approaches merge over long internal lanes) it
    can make an entry the major link and have the ring yield to it: the ring fills and locks."""
    into: dict[str, set[str]] = {}
    for c in net.iter("connection"):
        frm, to = c.get("from", ""), c.get("to", "")
        if c.get("via") and not frm.startswith(":") and to in ring_edges:
            into.setdefault(to, set()).add(frm)
    return [f'  <prohibition prohibitor="{ring}->{to}" prohibited="{other}->{to}"/>'
            for to, sources in sorted(into.items()) for ring in sorted(sources & ring_edges)
            for other in sorted(sources - ring_edges)]


def _junction_paths(lmap: LaneletMap, junction: set[int], outside: set[int]) -> dict[tuple[int, int], tuple[int, ...]]:
    """Each way from a lanelet outside junctions to the next, through the junction lanelets in
    between (maybe none)."""
    paths: dict[tuple[int, int], tuple[int, ...]] = {}
    for a in sorted(outside):
        stack: list[tuple[int, ...]] = [(s,) for s in lmap.graph.successors(a)]
        while stack:
            via = stack.pop()
            if via[-1] not in junction:
                paths.setdefault((a, via[-1]), via[:-1])
                continue
            stack.extend(via + (s,) for s in lmap.graph.successors(via[-1]) if s not in via)
    return paths


def _angle_between(a: float, b: float) -> float:
    return float(abs((b - a + np.pi) % (2 * np.pi) - np.pi))


def _netconvert(name: str, nod: Path, edg: Path, con: Path, out: Path) -> None:
    cmd = [
        str(NETCONVERT), "--node-files", str(nod), "--edge-files", str(edg), "--connection-files", str(con),
        "--output-file", str(out), "--offset.disable-normalization", "true", "--no-turnarounds", "true",
        "--roundabouts.guess", "false", "--crossings.guess", "false", "--junctions.corner-detail", "5", "--junctions.internal-link-detail", "20",
        "--junctions.limit-turn-speed", str(A_LAT_CURVE), "--internal-junctions.vehicle-width", "3.6", "--no-warnings", "true", "--aggregate-warnings", "5",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise InputError(f"{name}: netconvert could not build the SUMO network: {done.stderr.strip()[-2000:]}")

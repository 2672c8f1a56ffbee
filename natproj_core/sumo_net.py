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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sumo
from shapely.geometry import LineString

from natproj_core.errors import InputError
from natproj_core.lanelet import LaneletMap, resample, smooth_polyline

NETCONVERT = Path(sumo.SUMO_HOME) / "bin" / "netconvert"
A_LAT_CURVE = 2.5  # m/s^2; edge speed limits keep the lateral acceleration in curves below this
ARM_GAP = np.radians(40)  # incident edges closer in bearing than this belong to one arm
FOOTPATH_LENGTH = 8.0  # m; the sidewalk stub at each corner where pedestrians appear and leave
CROSSING_WIDTH = 3.0  # m
SMOOTHING = 2.0  # m; the Gaussian that takes the corners off the map's polylines
SWEPT_CLEARANCE = 3.5  # m between two links' centre lines below which two vehicles on them may touch (bodies cut inside curves)
MIN_DEPART_LENGTH = 20.0  # m; SUMO inserts vehicles badly on shorter lanes, so routes start later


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


@dataclass(frozen=True)
class SumoNetwork:
    net_file: Path
    edge_of: dict[int, str]  # lanelet id -> edge id, for every lanelet outside a junction
    crossings: tuple[Crossing, ...]
    lane_width: dict[str, float]  # SUMO lane id -> width, for the lanes of those edges
    lane_length: dict[str, float]  # SUMO lane id -> length, for every lane, internal ones too
    stop_sign_lanes: frozenset[str]  # lanes that end at a stop sign

    def route(self, lanelets: tuple[int, ...]) -> list[str]:
        """The edges of a route of lanelets, starting on the first edge long enough to depart on."""
        edges = [self.edge_of[i] for i in lanelets if i in self.edge_of]
        while len(edges) > 1 and self.lane_length[f"{edges[0]}_0"] < MIN_DEPART_LENGTH:
            edges.pop(0)
        return edges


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
    return nodes


def _junction_lanelets(lmap: LaneletMap) -> tuple[set[int], _Nodes]:
    """The map's junction lanelets, plus any lanelet whose two ends fell into one junction."""
    junction = set(lmap.junction)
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


def _curve_speed(center: np.ndarray, limit: float) -> float:
    line, _ = resample(center, 1.0)
    if len(line) < 3:
        return limit
    heading = np.unwrap(np.arctan2(*np.diff(line, axis=0).T[::-1]))
    kappa = np.abs(np.diff(heading))  # per metre
    return float(min(limit, np.sqrt(A_LAT_CURVE / max(np.percentile(kappa, 90), 1e-6))))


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


def build_network(lmap: LaneletMap, folder: Path, speed_limit: float) -> SumoNetwork:
    folder.mkdir(parents=True, exist_ok=True)
    junction, nodes = _junction_lanelets(lmap)
    drv = lmap.drivable
    node_id: dict[tuple[str, int], str] = {}
    members: dict[str, list[np.ndarray]] = {}
    junction_nodes: dict[str, list[int]] = {}
    for i, ll in drv.items():
        for end, point in (("s", ll.center[0]), ("e", ll.center[-1])):
            nid = node_id.setdefault(nodes.find((end, i)), f"n{len(node_id)}")
            members.setdefault(nid, []).append(point)
        if i in junction:
            junction_nodes.setdefault(node_id[nodes.find(("s", i))], []).append(i)
    position = {nid: np.mean(pts, axis=0) for nid, pts in members.items()}

    edge_of = {i: f"L{i}" for i in drv if i not in junction}
    ends = {e: (node_id[nodes.find(("s", i))], node_id[nodes.find(("e", i))]) for i, e in edge_of.items()}
    paths = _junction_paths(lmap, junction, edge_of)
    yielding = {a for (a, _), via in paths.items() if drv[a].yields or any(drv[j].yields for j in via)}
    stop_nodes = {ends[edge_of[a]][1] for (a, _), via in paths.items()
                  if any(s.name == "STOP" for j in (a, *via) for s in drv[j].signs)}

    plain = _Plain([], [], [])
    for nid, pos in position.items():
        kind = "priority_stop" if nid in stop_nodes else "priority"
        plain.nodes.append(f'  <node id="{nid}" x="{pos[0]:.3f}" y="{pos[1]:.3f}" type="{kind}"/>')
    priority = {e: Priority.RING if i in lmap.ring else Priority.YIELDING if i in yielding else Priority.ROAD
                for i, e in edge_of.items()}
    for i, e in edge_of.items():
        ll = drv[i]
        prio = priority[e]
        plain.edges.append(
            f'  <edge id="{e}" from="{ends[e][0]}" to="{ends[e][1]}" priority="{prio}" numLanes="1" '
            f'speed="{_curve_speed(ll.center, speed_limit):.2f}" width="{ll.width:.2f}" spreadType="center" '
            f'disallow="pedestrian" shape="{_fmt(_smooth_edge(lmap, i, junction))}"/>'
        )
    for a, b in paths:
        plain.connections.append(f'  <connection from="{edge_of[a]}" to="{edge_of[b]}" fromLane="0" toLane="0"/>')
    ring_edges = [edge_of[i] for i in sorted(lmap.ring) if i in edge_of]
    if ring_edges:
        ring_nodes = sorted({ends[e][0] for e in ring_edges} | {ends[e][1] for e in ring_edges})
        plain.edges.append(f'  <roundabout nodes="{" ".join(ring_nodes)}" edges="{" ".join(ring_edges)}"/>')
    crossings = _crossings(plain, junction_nodes, position, ends, set(ring_edges))
    net_file = folder / "map.net.xml"
    nod, edg, con = plain.write(folder)
    _netconvert(lmap.name, nod, edg, con, net_file)
    prohibitions = _swept_conflicts(ET.parse(net_file).getroot(), priority)
    if prohibitions:  # build again, with the conflicts netconvert's centre lines missed
        plain.connections += prohibitions
        nod, edg, con = plain.write(folder)
        _netconvert(lmap.name, nod, edg, con, net_file)
    lane_length = {lane.get("id"): float(lane.get("length")) for lane in ET.parse(net_file).getroot().iter("lane")}
    return SumoNetwork(
        net_file, edge_of, crossings, {f"{e}_0": drv[i].width for i, e in edge_of.items()}, lane_length,
        frozenset(f"{e}_0" for e, (_, to) in ends.items() if to in stop_nodes),
    )


def _swept_conflicts(net: ET.Element, priority: dict[str, int]) -> list[str]:
    """Prohibitions for pairs of links whose vehicles' boxes would touch though their centre lines
    never cross (netconvert lets opposite left turns pass each other): one of them yields, the one
    from the lower-priority approach, else the one that comes later in the junction's order."""
    shapes = {lane.get("id"): LineString([tuple(map(float, p.split(","))) for p in lane.get("shape").split()])
              for lane in net.iter("lane") if lane.get("id", "").startswith(":")}
    links: dict[str, list[tuple[int, str, str, LineString]]] = {}
    for c in net.iter("connection"):
        via, frm = c.get("via"), c.get("from", "")
        if via and not frm.startswith(":") and via in shapes:
            node, index, _ = via[1:].rsplit("_", 2)  # ':<node>_<link index>_<lane>'
            links.setdefault(node, []).append((int(index), frm, c.get("to"), shapes[via]))
    foes = {j.get("id"): {int(r.get("index")): r.get("foes")[::-1] for r in j.iter("request")}
            for j in net.iter("junction") if j.get("type") != "internal"}
    out = []
    for node, group in sorted(links.items()):
        group.sort()
        for k, (i, a_from, a_to, a_shape) in enumerate(group):
            for j, b_from, b_to, b_shape in group[k + 1:]:
                if a_from == b_from or a_to == b_to or foes[node][i][j] == "1":
                    continue
                if a_shape.distance(b_shape) < SWEPT_CLEARANCE:
                    first = (a_from, a_to) if priority.get(a_from, 0) >= priority.get(b_from, 0) else (b_from, b_to)
                    second = (b_from, b_to) if first == (a_from, a_to) else (a_from, a_to)
                    out.append(f'  <prohibition prohibitor="{first[0]}->{first[1]}" prohibited="{second[0]}->{second[1]}"/>')
    return out


def _junction_paths(lmap: LaneletMap, junction: set[int], edge_of: dict[int, str]) -> dict[tuple[int, int], tuple[int, ...]]:
    """Each way from an edge to an edge, through the junction lanelets in between (maybe none)."""
    paths: dict[tuple[int, int], tuple[int, ...]] = {}
    for a in edge_of:
        stack: list[tuple[int, ...]] = [(s,) for s in lmap.graph.successors(a)]
        while stack:
            via = stack.pop()
            if via[-1] not in junction:
                paths.setdefault((a, via[-1]), via[:-1])
                continue
            stack.extend(via + (s,) for s in lmap.graph.successors(via[-1]) if s not in via)
    return paths


def _crossings(plain: _Plain, junction_nodes: dict[str, list[int]], position: dict[str, np.ndarray],
               ends: dict[str, tuple[str, str]], ring_edges: set[str]) -> tuple[Crossing, ...]:
    """A zebra crossing over every arm of every junction (not over a roundabout's ring), and a
    footpath stub in every corner between two arms."""
    out: list[Crossing] = []
    shapes = {e: line for e, line in _edge_shapes(plain).items()}
    for nid in sorted(junction_nodes):
        centre = position[nid]
        incident = []
        for e, (a, b) in ends.items():
            if b == nid:
                incident.append((e, shapes[e][-1]))
            if a == nid:
                incident.append((e, shapes[e][0]))
        if len(incident) < 2:
            continue
        bearing = {e: float(np.arctan2(*(p - centre)[::-1])) for e, p in incident}
        order = sorted(bearing, key=bearing.get)
        arms: list[list[str]] = [[order[0]]]
        for prev, e in zip(order, order[1:]):
            if _angle_between(bearing[prev], bearing[e]) < ARM_GAP:
                arms[-1].append(e)
            else:
                arms.append([e])
        if len(arms) > 1 and _angle_between(bearing[order[-1]], bearing[order[0]]) < ARM_GAP:
            arms[0] = arms.pop() + arms[0]  # the arm that wraps round -pi
        if len(arms) < 2:
            continue
        reach = max(np.linalg.norm(p - centre) for _, p in incident) + FOOTPATH_LENGTH
        feet = []
        for k, arm in enumerate(arms):  # the corner after arm k, counter-clockwise
            nxt = arms[(k + 1) % len(arms)]
            a, b = bearing[arm[-1]], bearing[nxt[0]]
            mid = a + ((b - a) % (2 * np.pi)) / 2
            outer = centre + reach * np.array([np.cos(mid), np.sin(mid)])
            fid = f"F{nid}_{k}"
            plain.nodes.append(f'  <node id="p{fid}" x="{outer[0]:.3f}" y="{outer[1]:.3f}" type="priority"/>')
            plain.edges.append(f'  <edge id="{fid}" from="p{fid}" to="{nid}" numLanes="1" allow="pedestrian" '
                               f'width="2.00" speed="2.00"/>')
            feet.append(fid)
        for k, arm in enumerate(arms):
            if set(arm) & ring_edges:
                continue
            plain.connections.append(f'  <crossing node="{nid}" edges="{" ".join(arm)}" priority="true" width="{CROSSING_WIDTH}"/>')
            out.append(Crossing(nid, tuple(arm), (feet[k - 1], feet[k])))
    return tuple(out)


def _edge_shapes(plain: _Plain) -> dict[str, np.ndarray]:
    out = {}
    for line in plain.edges:
        if 'shape="' in line and line.lstrip().startswith("<edge"):
            eid = line.split('id="', 1)[1].split('"', 1)[0]
            pts = line.split('shape="', 1)[1].split('"', 1)[0]
            out[eid] = np.array([[float(v) for v in p.split(",")] for p in pts.split()])
    return out


def _angle_between(a: float, b: float) -> float:
    return float(abs((b - a + np.pi) % (2 * np.pi) - np.pi))


def _netconvert(name: str, nod: Path, edg: Path, con: Path, out: Path) -> None:
    cmd = [
        str(NETCONVERT), "--node-files", str(nod), "--edge-files", str(edg), "--connection-files", str(con),
        "--output-file", str(out), "--offset.disable-normalization", "true", "--no-turnarounds", "true",
        "--roundabouts.guess", "false", "--crossings.guess", "false", "--junctions.corner-detail", "5", "--junctions.internal-link-detail", "20",
        "--junctions.limit-turn-speed", str(A_LAT_CURVE), "--no-warnings", "true", "--aggregate-warnings", "5",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise InputError(f"{name}: netconvert could not build the SUMO network: {done.stderr.strip()[-2000:]}")

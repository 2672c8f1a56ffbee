"""The digital twin: SUMO traffic on a real lanelet map, with human habits on top, written as an
inD/rounD recording.

SUMO does the interaction: car following (IDM), right of way at junctions and on the roundabout
ring, vehicles giving way to pedestrians on the zebra crossings, queues. On top of SUMO's
longitudinal motion each driver keeps their own lateral offset and hugs the outside of curves;
a few drivers are far slower than the rest, a small named share is cautious and stops briefly
before a junction with nobody there; parked cars stand on the lane edge and passing drivers slow
down and swerve round them (natproj_core.twin.parking); rounD trucks may pull a trailer. A (map,
seed, config) triple gives identical files.
"""

from __future__ import annotations

import io
import re
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
import sumo
from scipy.ndimage import gaussian_filter1d, minimum_filter1d

from natproj_core.common.errors import InputError
from natproj_core.data.lanelet import LaneletMap, Route, smooth_polyline
from natproj_core.data.levelx import Recording
from natproj_core.twin.interaction import InteractionReport, StopCauses, interaction_report, stop_causes
from natproj_core.twin.parking import SLOWDOWN, ParkedCar, Waypoint, park, swerve
from natproj_core.twin.sumo_net import LEAD_IN, SumoNetwork, build_network

DATASETS = ("inD", "rounD")
SUMO = Path(sumo.SUMO_HOME) / "bin" / "sumo"
_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")
FCD_ATTRIBUTES = "x,y,angle,speed,lane,pos,edge,leaderID,leaderGap"
HABIT_SMOOTHING = 1.5  # s over which a driver's lateral offset changes
HABIT_SPEED = 1.0  # m/s; below it a driver's lateral offset changes more slowly, standing not at all (_MovingClock)
POLYLINE_SMOOTHING = 0.16  # s; SUMO moves along polylines, turning at each vertex: take the corners off
TRAILER_GAP = 2.0  # m between a truck's rear and its trailer's front: the coupling
LANE_MARGIN = 0.2  # m a vehicle keeps from each border of its lane
MIN_WIDTH = 1.5  # m; the narrowest car
CAUTIOUS_ROOM = 4.0  # m of lane a cautious driver needs to stop on before a junction
OFF_TRACKING = 0.2  # m a long body may reach further out of its lanes on a bend than a car does
LONG_BODY = 6.0  # m; a body this long or shorter cuts no bend noticeably
WAIT_MARGIN = 0.3  # m a waiting vehicle's rear keeps from a zebra crossing behind it
JUNCTION_TIME_GAP = 1.0  # s a driver on a minor link leaves before a vehicle with priority arrives
# SUMO's impatience: a waiting driver takes a gap that a vehicle with priority closes only by
# braking, up to this share of that vehicle's deceleration. Below 1 they wait for
# gaps longer than the critical gaps people accept, and queues grow behind them (docs/twin.md).
IMPATIENCE = 1.0
STOP_SIGN_WAIT = (1.0, 2.5)  # s a lawful driver stands at a stop sign
OUTLIER_SPEED = 0.5  # a slow outlier's cruising speed over what their speed factor alone gives
CYCLING_SPEED = (4.0, 6.0)  # m/s, 14 to 22 km/h: a cyclist's own speed on an urban road (docs/twin.md)
SPEEDING = (1.03, 1.1)  # desired speed / limit of the drivers who speed
SWERVE_SMOOTHING = 0.4  # s; how gently a driver moves out round a parked car


@dataclass(frozen=True)
class SimConfig:
    duration: float = 600.0  # s of recording
    frame_rate: float = 25.0  # Hz, as in inD/rounD
    steps_per_sumo_step: int = 2  # frames per SUMO step: SUMO runs at 12.5 Hz, the frames between are interpolated
    arrivals_per_minute: float = 4.0  # vehicles per entry lanelet
    minor_arrivals_per_minute: float = 2.0  # per entry lanelet of a minor road (SumoNetwork.on_minor_road)
    speed_limit: float = 50 / 3.6  # m/s
    outlier_share: float = 0.06  # drivers far slower than the rest
    heavy_share: float = 0.08  # trucks and buses
    cautious_share: float = 0.03  # drivers who stop briefly before a junction with no one there
    rolling_stop_share: float = 0.3  # drivers who roll through a stop sign instead of standing (docs/twin.md)
    speeding_share: float = 0.1  # drivers whose desired speed is over the limit
    parked: int = 4
    pedestrians_per_minute: float = 2.0
    bicycles_per_minute: float = 1.0
    trailer_share: float = 0.4  # rounD trucks that pull a trailer
    u_turn_share: float = 0.03  # drivers who leave by the arm they came in on, round a ring (docs/twin.md)


@dataclass(frozen=True)
class Driver:
    """One road user's vehicle and habits; SUMO gets the longitudinal ones as its own vType."""

    agent_class: str
    vclass: str  # SUMO's vehicle class
    length: float
    width: float
    speed_factor: float  # desired speed / speed limit
    accel: float
    decel: float
    tau: float  # desired time headway, s
    min_gap: float  # m kept to the leader when standing
    impatience: float  # 0-1: how hard (a share of its decel) a driver lets a vehicle with priority brake for them
    offset: float = 0.0  # m, + is left of the lane centre
    hug: float = 0.0  # share of the room used to hug the outside of curves
    trailer: float = 0.0  # trailer length, m; 0 for none
    max_speed: float = 50.0  # m/s the vehicle can or will go whatever the lane allows

    @property
    def sumo_length(self) -> float:
        """The length SUMO moves: the vehicle and its trailer, coupled."""
        return self.length + self.trailer + (TRAILER_GAP if self.trailer else 0.0)


@dataclass(frozen=True)
class Stop:
    """A planned stop at the end of a lane: where, and for how long. A cautious driver's, or a
    lawful driver's at a stop sign (`at_sign`): SUMO's stop-sign junction halts only the links
    that yield, so a movement with no foe (a right turn off the stop-sign lane) would drive
    through it."""

    lane: str
    duration: float
    pos: float = np.inf  # the lane's end
    at_sign: bool = False

    def xml(self) -> str:
        end = f"{self.pos:.2f}" if np.isfinite(self.pos) else "-1.0"
        return f'<stop lane="{self.lane}" endPos="{end}" duration="{self.duration:.1f}"/>'


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of the demand: when it enters, who drives it, its route, and its stops
    (a cautious driver's stop, waypoints beside parked cars)."""

    id: str
    depart: float
    driver: Driver
    edges: list[str]
    stops: tuple[Stop | Waypoint, ...] = ()

    @property
    def planned_stop(self) -> Stop | None:
        """The cautious driver's stop, if any (a stop at a sign is the sign's)."""
        return next((x for x in self.stops if isinstance(x, Stop) and not x.at_sign), None)

    def stops_xml(self) -> str:
        """SUMO wants the stops in route order: by edge, then by position on it."""
        order = {e: k for k, e in enumerate(self.edges)}
        return "".join(x.xml() for x in sorted(self.stops, key=lambda x: (order[x.lane.rsplit("_", 1)[0]], x.pos)))


@dataclass
class Demand:
    """Everyone who enters the map: vehicles with their routes, people with their walks."""

    vehicles: list[Vehicle] = field(default_factory=list)
    people: list[tuple[str, float, float, str, str]] = field(default_factory=list)  # id, depart, speed, from, to

    def routes_xml(self) -> str:
        items: list[tuple[float, str]] = []
        for v in self.vehicles:
            vid, depart, d, edges, stop_xml = v.id, v.depart, v.driver, v.edges, v.stops_xml()
            items.append((depart, (
                f'<vType id="t{vid}" vClass="{d.vclass}" length="{d.sumo_length:.2f}" '
                f'width="{d.width:.2f}" minGap="{d.min_gap:.2f}" accel="{d.accel:.2f}" decel="{d.decel:.2f}" '
                f'emergencyDecel="{max(d.decel + 2.0, 6.0):.2f}" tau="{d.tau:.2f}" speedFactor="{d.speed_factor:.3f}" '
                f'speedDev="0" sigma="0" jmTimegapMinor="{JUNCTION_TIME_GAP:.1f}" impatience="{d.impatience:.2f}" carFollowModel="IDM" maxSpeed="{d.max_speed:.2f}"/>\n'
                f'<vehicle id="{vid}" type="t{vid}" depart="{depart:.2f}" departSpeed="max" departLane="best">'
                f'<route edges="{" ".join(edges)}"/>{stop_xml}</vehicle>'
            )))
        for pid, depart, speed, start, end in self.people:
            items.append((depart, f'<person id="{pid}" depart="{depart:.2f}" type="ped"><walk from="{start}" to="{end}" speed="{speed:.2f}"/></person>'))
        items.sort(key=lambda it: it[0])
        ped = '<vType id="ped" vClass="pedestrian" width="0.5" length="0.5"/>'
        return "<routes>\n" + ped + "\n" + "\n".join(body for _, body in items) + "\n</routes>\n"


@dataclass(frozen=True)
class Simulation:
    """A simulated recording and what SUMO said about each vehicle at each frame."""

    recording: Recording
    fcd: pd.DataFrame  # trackId, frame, lane, pos, leader (trackId or -1), leader_gap, speed, approach (entry lanelet)
    planned_stops: pd.DataFrame  # trackId, lane: the cautious drivers' stops
    pedestrians_crossed: int  # people who walked over a zebra crossing
    network: SumoNetwork
    parked: tuple[ParkedCar, ...] = ()

    def stops(self) -> StopCauses:
        r = self.recording
        return stop_causes(self.fcd, r.tracks, r.tracks_meta, self.planned_stops, self.network.lane_length,
                           self.network.stop_sign_lanes, r.frame_rate)

    def interaction(self, stops: StopCauses | None = None) -> InteractionReport:
        r = self.recording
        return interaction_report(r.tracks, r.tracks_meta, self.fcd, stops or self.stops(), self.pedestrians_crossed,
                                  float(r.recording_meta["speedLimit"].iloc[0]), r.frame_rate)


def simulate(
    lmap: LaneletMap,
    recording_id: int,
    dataset: str = "inD",
    location_id: int = 0,
    config: SimConfig = SimConfig(),
    seed: int = 0,
) -> Recording:
    return run_simulation(lmap, recording_id, dataset, location_id, config, seed).recording


def run_simulation(
    lmap: LaneletMap,
    recording_id: int,
    dataset: str = "inD",
    location_id: int = 0,
    config: SimConfig = SimConfig(),
    seed: int = 0,
) -> Simulation:
    if dataset not in DATASETS:
        raise InputError(f"dataset must be one of {DATASETS}, got {dataset!r}")
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory(prefix="natproj-sumo-") as tmp:
        folder = Path(tmp)
        net = build_network(lmap, folder, config.speed_limit)
        parked = park(lmap, net, rng, config.parked)
        demand = _demand(lmap, net, parked, config, dataset, rng)
        (folder / "demand.rou.xml").write_text(demand.routes_xml())
        fcd = _run_sumo(net, folder, config, seed)
    return _recording(net, demand, parked, fcd, recording_id, dataset, location_id, config, seed, lmap.location)


# -- demand ----------------------------------------------------------------------------------


def _arrivals(rng: np.random.Generator, rate: float, duration: float, min_gap: float) -> list[float]:
    """Poisson arrivals with a minimum headway, leaving time at the end for the last to enter."""
    out, t = [], 0.0
    while rate > 0:
        t += min_gap + rng.exponential(1.0 / rate)
        if t > duration - 5.0:
            return out
        out.append(t)
    return out


def _draw_driver(rng: np.random.Generator, config: SimConfig, dataset: str) -> Driver:
    factor = float(np.clip(rng.normal(0.85, 0.1), 0.6, 1.0))
    if rng.random() < config.speeding_share:
        factor = float(rng.uniform(*SPEEDING))
    length, width, cls, vclass = rng.uniform(4.0, 5.0), rng.uniform(1.7, 2.0), "car", "passenger"
    trailer = 0.0
    u = rng.random()
    if u < config.heavy_share:
        cls = "truck_bus" if dataset == "inD" else ("truck" if rng.random() < 0.6 else "bus")
        vclass = "bus" if cls == "bus" else "truck"
        length, width, factor = rng.uniform(8.0, 12.0), 2.5, 0.85 * factor
        if cls == "truck" and rng.random() < config.trailer_share:
            length, trailer = rng.uniform(6.0, 8.0), 7.0
    elif dataset == "rounD" and u < config.heavy_share + 0.08:
        cls = "van" if rng.random() < 0.7 else "motorcycle"
        vclass = "delivery" if cls == "van" else "motorcycle"
        length, width = (rng.uniform(5.0, 6.0), 2.1) if cls == "van" else (2.2, 0.9)
    # A slow outlier cruises at half the speed of others, but takes bends like them: a half
    # share of every lane's limit would have them crawl through junctions, and all behind them.
    max_speed = OUTLIER_SPEED * factor * config.speed_limit if rng.random() < config.outlier_share else Driver.max_speed
    driver = Driver(
        agent_class=cls, vclass=vclass, length=length, width=width, speed_factor=factor,
        accel=rng.uniform(1.0, 2.2), decel=rng.uniform(2.0, 3.0), tau=rng.uniform(1.0, 1.8),
        min_gap=rng.uniform(1.5, 3.0), impatience=IMPATIENCE, offset=float(rng.normal(0.0, 0.25)),
        hug=rng.uniform(0.2, 1.0), trailer=trailer, max_speed=max_speed,
    )
    # A stop-sign wait was drawn here: drawn still, so that every later draw stays the recording's
    # (`RollingQuota` decides for the drivers whose route has a stop sign).
    if rng.random() >= config.rolling_stop_share:
        rng.uniform(*STOP_SIGN_WAIT)
    return driver


class RollingQuota:
    """Who of the drivers over a stop sign rolls through: on each route, the k-th driver rolls
    when floor(k share + phase) steps up, so that on every route, however few drive it, the
    share that rolls is the configured one to within one driver (a coin per driver would miss
    it by 15 points on a route of ten), and so on any lane a monitor watches, a union of routes.
    The phase per route and the stoppers' waits come from a stream of their own, apart from the
    recording's."""

    def __init__(self, share: float, rng: np.random.Generator):
        self.share, self.rng = share, rng
        self.count: dict[tuple, int] = {}
        self.phase: dict[tuple, float] = {}

    def wait(self, route: tuple) -> float:
        """The next driver's wait at the stop sign of `route` (its lanelets): 0 rolls through."""
        k = self.count.get(route, 0)
        phase = self.phase.setdefault(route, float(self.rng.random()))
        self.count[route] = k + 1
        rolls = np.floor((k + 1) * self.share + phase) > np.floor(k * self.share + phase)
        return 0.0 if rolls else float(self.rng.uniform(*STOP_SIGN_WAIT))


def _bicycle(rng: np.random.Generator) -> Driver:
    """A cyclist rides at a speed of their own wherever the lane's limit is higher (a share of
    the limit would have them crawl wherever bends lower it, and every car behind them)."""
    return Driver("bicycle", "bicycle", 1.8, 0.6, 1.0, 0.8, 1.5, 1.5, 1.5, impatience=IMPATIENCE,
                  offset=-0.6, hug=0.0, max_speed=float(rng.uniform(*CYCLING_SPEED)))


def _demand(lmap: LaneletMap, net: SumoNetwork, parked: list[ParkedCar], config: SimConfig, dataset: str,
            rng: np.random.Generator) -> Demand:
    demand = Demand()
    quota = RollingQuota(config.rolling_stop_share, rng.spawn(1)[0])
    entries = [e for e in lmap.entries() if lmap.routes_from(e) and e in net.edges_of]
    junction_approach = _junction_approaches(lmap, net)
    for entry in entries:
        routes = lmap.routes_from(entry)
        rooms = [net.waiting_room(net.route(r.lanelets)) for r in routes]
        minor = net.on_minor_road([net.route(r.lanelets) for r in routes])
        rate = config.minor_arrivals_per_minute if minor else config.arrivals_per_minute
        for t0 in _arrivals(rng, rate / 60.0, config.duration, min_gap=2.0):
            driver = _draw_driver(rng, config, dataset)
            fitting = [r for r, room in zip(routes, rooms) if _fits(lmap, r, room, driver)]
            if not fitting:  # a truck or bus too long for every route: a car instead
                driver, fitting = _draw_driver(rng, replace(config, heavy_share=0.0), dataset), routes
            route = _choose_route(rng, fitting, config.u_turn_share)
            edges = net.route(route.lanelets)
            # SUMO keeps vehicles apart along lanes, not across them: a body wider than its lane
            # would brush oncoming traffic, so nobody is wider than the narrowest lane they use.
            fit = 2.0 * float(route.half_width.min()) - 2 * LANE_MARGIN
            driver = replace(driver, width=min(driver.width, max(fit, MIN_WIDTH)))
            stops: list[Stop | Waypoint] = []
            sign = next((f"{e}_0" for e in edges if f"{e}_0" in net.stop_sign_lanes), None) if _signed(lmap, route) else None
            if sign:
                # A lawful driver stands at the lane's end for their wait whichever way they go on;
                # one who rolls has no such stop and slows only as far as the junction's right
                # of way asks.
                wait = quota.wait(route.lanelets)
                stops += [Stop(sign, wait, net.lane_length[sign], at_sign=True)] if wait > 0 else []
            if rng.random() < config.cautious_share:
                approach = [e for e in edges if e in junction_approach]
                pause = float(rng.uniform(1.0, 3.0)) if approach else 0.0
                if approach and f"{approach[0]}_0" != sign:  # at the sign they stand anyway
                    stops.append(Stop(f"{approach[0]}_0", pause))
            stops += _passing(parked, edges, driver, config)
            demand.vehicles.append(Vehicle(f"v{len(demand.vehicles)}", t0, driver, edges, tuple(stops)))
    all_routes = [r for e in entries for r in lmap.routes_from(e)]
    for t0 in _arrivals(rng, config.bicycles_per_minute / 60.0, config.duration, min_gap=3.0) if all_routes else []:
        edges, rider = net.route(all_routes[rng.integers(len(all_routes))].lanelets), _bicycle(rng)
        demand.vehicles.append(Vehicle(f"v{len(demand.vehicles)}", t0, rider, edges, tuple(_passing(parked, edges, rider, config))))
    crossings = net.crossings
    for t0 in _arrivals(rng, config.pedestrians_per_minute / 60.0, config.duration, min_gap=1.0) if crossings else []:
        c = crossings[rng.integers(len(crossings))]
        start, end = c.ends if rng.random() < 0.5 else c.ends[::-1]
        demand.people.append((f"p{len(demand.people)}", t0, float(rng.uniform(1.0, 1.6)), start, end))
    return demand


def _choose_route(rng: np.random.Generator, routes: list[Route], u_turn_share: float) -> Route:
    """A driver's route: a U-turn (Route.returns) for `u_turn_share` of them, else any other,
    all alike. Drawn uniformly over a ring's routes, a U-turn would be one driver in four or
    five, each passing every other entry of the ring."""
    back = [r for r in routes if r.returns]
    pool = routes if not back or len(back) == len(routes) else back if rng.random() < u_turn_share else [r for r in routes if not r.returns]
    return pool[rng.integers(len(pool))]


def _signed(lmap: LaneletMap, route: Route) -> bool:
    """Whether the route passes a stop sign (on one of its lanelets: a lane that forks may have
    it on one way only)."""
    return any(sign.name == "STOP" for i in route.lanelets for sign in lmap.drivable[i].signs)


def _fits(lmap: LaneletMap, route: Route, waiting_room: float, d: Driver) -> bool:
    """Whether a vehicle this long can take the route: SUMO keeps bodies on their lanes' centre
    lines, but a long one cuts the inside of a bend; and waiting at a junction it must not stand
    on the zebra crossing before it (SUMO's pedestrians walk into a vehicle standing there), so
    it fits in the route's `waiting_room` (SumoNetwork.waiting_room)."""
    body = max(d.length, d.trailer)
    if body > LONG_BODY and lmap.off_tracking(route, body, d.width) > OFF_TRACKING:
        return False
    return d.sumo_length <= waiting_room - WAIT_MARGIN


def _passing(parked: list[ParkedCar], edges: list[str], d: Driver, config: SimConfig) -> list[Waypoint]:
    """Slow stretches beside the parked cars on the route."""
    on_route = set(edges)
    speed = SLOWDOWN * d.speed_factor * config.speed_limit
    return [car.waypoint(speed) for car in parked if car.lane.rsplit("_", 1)[0] in on_route]


def _junction_approaches(lmap: LaneletMap, net: SumoNetwork) -> set[str]:
    """Edges long enough to stop on that lead into a junction."""
    ends = {e: i for i, edges in net.edges_of.items() for e in edges[-1:]}
    return {e for e, i in ends.items() if net.lane_length[f"{e}_0"] > CAUTIOUS_ROOM and net.ends_at_junction(e)}


def _run_sumo(net: SumoNetwork, folder: Path, config: SimConfig, seed: int) -> pd.DataFrame:
    out = folder / "fcd.xml"
    cmd = [
        str(SUMO), "--net-file", str(net.net_file), "--route-files", str(folder / "demand.rou.xml"),
        "--step-length", f"{config.steps_per_sumo_step / config.frame_rate}", "--begin", "0", "--end", f"{config.duration}",
        "--fcd-output", str(out), "--fcd-output.attributes", FCD_ATTRIBUTES,
        "--fcd-output.max-leader-distance", "50", "--precision", "3", "--seed", str(seed),
        "--time-to-teleport", "-1", "--time-to-impatience", "0", "--collision.check-junctions", "true", "--collision.action", "warn",
        "--no-step-log", "true", "--no-warnings", "true", "--ignore-route-errors", "true",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"sumo failed: {done.stderr.strip()[-2000:]}")
    return upsample(read_fcd(out), config.steps_per_sumo_step)


_VEHICLE = re.compile(r'<vehicle id="([^"]*)" x="([^"]*)" y="([^"]*)" angle="([^"]*)" speed="([^"]*)" pos="([^"]*)" '
                      r'lane="([^"]*)" leaderID="([^"]*)" leaderGap="([^"]*)"/>')
_PERSON = re.compile(r'<person id="([^"]*)" x="([^"]*)" y="([^"]*)" angle="([^"]*)" speed="([^"]*)" pos="([^"]*)" '
                     r'edge="([^"]*)"/>')
_NUMBERS = ("x", "y", "angle", "speed", "pos", "leaderGap")


def read_fcd(path: Path) -> pd.DataFrame:
    """SUMO's floating car data: one row per road user and time step (time, id, x, y, angle,
    speed, pos, lane, edge, leaderID, leaderGap). Read from XML with two patterns per time step:
    SUMO's CSV writer drops the leader columns when a person happens to come first. The matches
    go to pandas' C reader as tab-separated rows, which parses the numbers far faster than a
    conversion per column of strings."""
    text = path.read_text()
    vehicles, people = [], []
    for chunk in text.split('<timestep time="')[1:]:
        t = chunk[:chunk.index('"')] + "\t"
        vehicles += [t + "\t".join(row) for row in _VEHICLE.findall(chunk)]
        people += [t + "\t".join(row) for row in _PERSON.findall(chunk)]
    if len(vehicles) != text.count("<vehicle ") or len(people) != text.count("<person "):
        raise RuntimeError(f"{path}: SUMO wrote FCD rows of an unexpected form (attribute order changed?)")
    cols = ["time", "id", "x", "y", "angle", "speed", "pos"]
    veh = _fcd_rows(vehicles, cols + ["lane", "leaderID", "leaderGap"]).assign(edge="")
    ped = _fcd_rows(people, cols + ["edge"]).assign(lane="", leaderID="", leaderGap=-1.0)
    fcd = pd.concat([veh, ped], ignore_index=True)
    for col in ("id", "lane", "edge", "leaderID"):  # few distinct values, grouped and mapped often
        fcd[col] = fcd[col].astype("category")
    return fcd[["time", "id", "x", "y", "angle", "speed", "pos", "lane", "edge", "leaderID", "leaderGap"]]


def _fcd_rows(rows: list[str], names: list[str]) -> pd.DataFrame:
    """Tab-separated FCD rows as a table: time and the _NUMBERS as floats, the rest as strings."""
    strings = {name: str for name in names if name != "time" and name not in _NUMBERS}
    if not rows:
        return pd.DataFrame({name: pd.Series(dtype=str if name in strings else float) for name in names})
    return pd.read_csv(io.StringIO("\n".join(rows)), sep="\t", header=None, names=names, dtype=strings,
                       keep_default_na=False)


def upsample(fcd: pd.DataFrame, k: int) -> pd.DataFrame:
    """FCD with k - 1 rows interpolated between each road user's consecutive rows: position,
    heading, speed and the gap to the same leader linearly; lane, edge and leader held (pos runs
    on at the speed where the next row is on another lane)."""
    if k == 1:
        return fcd
    fcd = fcd.sort_values(["id", "time"], kind="stable", ignore_index=True)
    nxt = fcd.groupby("id", observed=True, sort=False).shift(-1)
    has_next = nxt["time"].notna().to_numpy()
    base, ahead = fcd[has_next], nxt[has_next]
    step = (ahead["time"] - base["time"]).to_numpy()
    same_lane = (ahead["lane"].astype(str) == base["lane"].astype(str)).to_numpy()
    same_leader = (ahead["leaderID"].astype(str) == base["leaderID"].astype(str)).to_numpy()
    turn = (ahead["angle"].to_numpy() - base["angle"].to_numpy() + 180.0) % 360.0 - 180.0
    parts = [fcd]
    for j in range(1, k):
        f = j / k
        mid = base.copy()
        mid["time"] = base["time"].to_numpy() + f * step
        for col in ("x", "y", "speed", "leaderGap"):
            mid[col] = base[col].to_numpy() + f * (ahead[col].to_numpy() - base[col].to_numpy())
        mid["leaderGap"] = np.where(same_leader, mid["leaderGap"], base["leaderGap"])
        mid["angle"] = (base["angle"].to_numpy() + f * turn) % 360.0
        run_on = base["pos"].to_numpy() + f * step * base["speed"].to_numpy()
        mid["pos"] = np.where(same_lane, base["pos"].to_numpy() + f * (ahead["pos"].to_numpy() - base["pos"].to_numpy()), run_on)
        parts.append(mid)
    out = pd.concat(parts, ignore_index=True)
    return out.sort_values(["time", "id"], kind="stable", ignore_index=True)


# -- from SUMO's output to a recording --------------------------------------------------------


def _recording(net, demand, parked, fcd, recording_id, dataset, location_id, config, seed, location) -> Simulation:
    dt = 1.0 / config.frame_rate
    n_frames = int(round(config.duration * config.frame_rate))
    fcd = fcd.assign(frame=np.rint(fcd["time"] * config.frame_rate).astype(np.int64))
    drivers = {v.id: v.driver for v in demand.vehicles}
    tracks: list[_Track] = []
    sumo_ids: list[str] = []
    first_frame: dict[str, int] = {}  # when each vehicle is wholly on the map
    for sid, g in _rows_by_user(fcd, net):
        theta = np.radians(g.angle)  # SUMO: degrees clockwise from north
        direction = np.column_stack([np.sin(theta), np.cos(theta)])
        front = smooth_polyline(g.xy, POLYLINE_SMOOTHING / dt)
        if sid in drivers:
            d = drivers[sid]
            centre, heading = _body(front, direction, 0.0, d.length)
            centre = _with_habits(centre, heading, g, d, parked, dt)
            k = _on_map(g, d.length)
            if k is None:
                continue
            frame0 = int(g.frame[k])
            first_frame[sid] = frame0
            tracks.append(_Track(centre[k:], frame0, d.length, d.width, d.agent_class, heading[k:]))
            sumo_ids.append(sid)
            k = _on_map(g, d.length + TRAILER_GAP + d.trailer) if d.trailer else None
            if k is not None:  # a trailer is its own track in rounD: on the truck's path, behind it
                centre, heading = _body(front, direction, d.length + TRAILER_GAP, d.trailer)
                tracks.append(_Track(centre[k:], int(g.frame[k]), d.trailer, d.width, "trailer", heading[k:]))
                sumo_ids.append(f"{sid}#trailer")
        else:  # a person: SUMO's position is their centre
            tracks.append(_Track(front, int(g.frame[0]), 0.5, 0.5, "pedestrian"))
            sumo_ids.append(sid)
    tracks += [_Track(np.repeat(c.centre[None, :], n_frames, axis=0), 0, c.length, c.width, "car", heading=c.heading)
               for c in parked]
    track_table, meta, order = _to_tables(recording_id, tracks, n_frames, dt)
    n_vru = int(meta["class"].isin(["pedestrian", "bicycle"]).sum())
    rec_meta = pd.DataFrame([{
        "recordingId": recording_id, "locationId": location_id, "frameRate": config.frame_rate,
        "speedLimit": config.speed_limit, "weekday": _WEEKDAYS[seed % 7], "startTime": 8 + seed % 10,
        "duration": config.duration, "numTracks": len(meta), "numVehicles": len(meta) - n_vru,
        "numVRUs": n_vru, "latLocation": location.latitude, "lonLocation": location.longitude,
        "xUtmOrigin": location.utm_origin[0], "yUtmOrigin": location.utm_origin[1], "orthoPxToMeter": 0.0126999352667008,
    }])
    track_of = {sumo_ids[k]: tid for tid, k in enumerate(order) if k < len(sumo_ids)}
    veh = fcd[fcd["frame"].to_numpy() >= _per_row(fcd["id"], first_frame, np.inf)]
    sim_fcd = pd.DataFrame({
        "trackId": _per_row(veh["id"], track_of, -1), "frame": veh["frame"], "lane": veh["lane"].fillna(""),
        "pos": veh["pos"], "speed": veh["speed"], "leader": _per_row(veh["leaderID"], track_of, -1),
        "leader_gap": veh["leaderGap"],
    })
    sim_fcd = sim_fcd[sim_fcd["trackId"] >= 0]
    entry = {track_of[v.id]: f"L{net.lanelet_of[v.edges[0]]}" for v in demand.vehicles if v.id in track_of}
    sim_fcd["approach"] = sim_fcd["trackId"].map(entry).fillna("").astype("category")
    planned = pd.DataFrame(
        [(track_of[v.id], v.planned_stop.lane) for v in demand.vehicles if v.planned_stop and v.id in track_of],
        columns=["trackId", "lane"],
    )
    people = fcd[~fcd["id"].isin(drivers)]
    crossed = people.loc[people["edge"].fillna("").str.contains(r"^:.*_c\d+$", regex=True), "id"].nunique()
    return Simulation(Recording(recording_id, track_table, meta, rec_meta), sim_fcd, planned, int(crossed), net, tuple(parked))


@dataclass(frozen=True)
class _Rows:
    """One road user's FCD rows in frame order, as arrays (a loop over hundreds of users is too
    slow on pandas objects)."""

    frame: np.ndarray
    xy: np.ndarray  # (n, 2) SUMO's position: a vehicle's front bumper, a person's centre
    angle: np.ndarray  # degrees clockwise from north
    lane: np.ndarray  # SUMO lane ids ("" for people)
    pos: np.ndarray  # along the lane
    lane_width: np.ndarray  # NaN where the lane is not one of the network's
    internal: np.ndarray  # on a lane inside a junction


def _rows_by_user(fcd: pd.DataFrame, net: SumoNetwork) -> Iterator[tuple[str, _Rows]]:
    """(SUMO id, its rows) for every road user, in the order they first appear."""
    ids = fcd["id"].astype("category")
    codes, names = ids.cat.codes.to_numpy(), ids.cat.categories
    lanes = fcd["lane"].astype("category")
    lane_codes, lane_names = lanes.cat.codes.to_numpy(), list(lanes.cat.categories)
    lane_str = np.array(lane_names + [""], dtype=object)[lane_codes]  # code -1 (no lane) -> ""
    width = _per_row(lanes, net.lane_width, np.nan)
    internal = np.array([n.startswith(":") for n in lane_names] + [False])[lane_codes]
    frame, xy = fcd["frame"].to_numpy(), fcd[["x", "y"]].to_numpy()
    angle, pos = fcd["angle"].to_numpy(), fcd["pos"].to_numpy()
    order = np.lexsort((frame, codes))
    cuts = np.flatnonzero(np.diff(codes[order])) + 1
    rows_of = {int(codes[r[0]]): r for r in np.split(order, cuts) if len(r)}
    for code in pd.unique(codes):
        r = rows_of[int(code)]
        yield str(names[code]), _Rows(frame[r], xy[r], angle[r], lane_str[r], pos[r], width[r], internal[r])


def _per_row(column: pd.Series, value_of: dict, missing) -> np.ndarray:
    """`value_of` each row's SUMO id (a categorical column), `missing` where it has none."""
    cat = column.astype("category")
    values = np.array([value_of.get(n, missing) for n in cat.cat.categories] + [missing])
    return values[cat.cat.codes.to_numpy()]


def _held(values: np.ndarray, valid: np.ndarray, default: float) -> np.ndarray:
    """Each value where `valid`, elsewhere the last valid one before it (before the first, the
    first); `default` everywhere if none is valid."""
    if not valid.any():
        return np.full_like(values, default)
    idx = np.where(valid, np.arange(len(values)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(valid))
    idx[:first] = first
    return values[idx]


@dataclass(frozen=True)
class _Track:
    xy: np.ndarray  # (n, 2) position at each frame from frame0 on
    frame0: int
    length: float
    width: float
    agent_class: str
    heading: float | np.ndarray | None = None  # rad, at each frame or for good; else from the velocity


def _behind(front: np.ndarray, direction: np.ndarray, lag: float) -> np.ndarray:
    """Points `lag` metres behind the front along the path the front drove (straight back
    along the first heading before the path is that long)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(front, axis=0), axis=1))])
    back = s - lag
    on_path = np.column_stack([np.interp(back, s, front[:, 0]), np.interp(back, s, front[:, 1])])
    before = back < 0
    on_path[before] = front[0] + back[before, None] * direction[0]
    return on_path


def _on_map(g: _Rows, behind: float) -> int | None:
    """The first row at which a point `behind` metres behind the front has left the lead-in: a
    road user shows up once its whole body is on the map."""
    on_lead_in = (g.lane == g.lane[0]) & (g.pos - behind < LEAD_IN)
    on_lead_in = np.logical_and.accumulate(on_lead_in)  # the lead-in is only ever the first lane of a route
    k = int(on_lead_in.sum())
    return k if k < len(g.frame) - 1 else None


def _body(front: np.ndarray, direction: np.ndarray, lag: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre and heading of a rigid body whose front and rear ride on the path `lag` metres
    behind SUMO's front bumper: on a curve its middle sits inside the path, as a car's does."""
    head = _behind(front, direction, lag) if lag else front
    rear = _behind(front, direction, lag + length)
    return 0.5 * (head + rear), np.arctan2(head[:, 1] - rear[:, 1], head[:, 0] - rear[:, 0])


def _with_habits(centre: np.ndarray, heading: np.ndarray, g: _Rows, d: Driver, parked: list[ParkedCar],
                 dt: float) -> np.ndarray:
    """The driver's own line on SUMO's lane: a lateral offset, hugging the outside of curves,
    swerving round parked cars."""
    if len(centre) < 3:
        return centre
    step = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    heading = np.unwrap(heading)
    ds = np.maximum(np.concatenate([step, step[-1:]]), 1e-3)
    moving = ds > 0.02
    kappa = np.where(moving, np.gradient(heading) / ds, 0.0)
    kappa = gaussian_filter1d(kappa, sigma=1.0 / dt, mode="nearest")
    room = np.maximum(0.5 * _held(g.lane_width, ~np.isnan(g.lane_width), 3.2) - 0.5 * d.width - 0.25, 0.0)
    # SUMO times a junction's conflicts for vehicles on their lanes' centre lines: no habits there.
    room[g.internal] = 0.0
    room = minimum_filter1d(room, size=int(2 * HABIT_SMOOTHING / dt) + 1)  # back on the centre line in time
    # Outside of a left curve (kappa > 0) is to the right: a negative offset.
    lateral = d.offset - d.hug * np.clip(kappa * 15.0, -1.0, 1.0) * room
    clock = _MovingClock(ds / dt, dt)
    lateral = clock.smooth(np.clip(lateral, -room, room), HABIT_SMOOTHING)
    lanes = set(g.lane)
    passing = [c for c in parked if c.lane in lanes]
    if passing:
        travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(g.xy, axis=0), axis=1))])
        out = swerve(g.lane, g.pos, travelled, d.length, d.width, passing, dt)
        if np.isfinite(out).any():
            lateral = clock.smooth(np.maximum(lateral, out), SWERVE_SMOOTHING)
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])  # points left
    return centre + lateral[:, None] * normal


@dataclass(frozen=True)
class _MovingClock:
    """A track's time that runs only as it moves: at full rate from HABIT_SPEED up, slower below,
    stopped while it stands. Smoothing a lateral offset over it keeps a standing vehicle where it
    is: a car does not slide sideways on the spot (over plain time the offset drifts on while it
    stands, a sideways speed that no standing car has)."""

    speed: np.ndarray  # m/s at each frame
    dt: float

    def smooth(self, values: np.ndarray, sigma: float) -> np.ndarray:
        """`values` smoothed with a Gaussian of `sigma` seconds of this clock."""
        tau = np.concatenate([[0.0], np.cumsum(np.minimum(self.speed[:-1] / HABIT_SPEED, 1.0) * self.dt)])
        grid = np.arange(0.0, tau[-1] + self.dt, self.dt)
        if len(grid) < 2:
            return np.full_like(values, values[-1])
        # where the clock stands the first value holds (np.interp takes the last of equal stamps)
        first = np.concatenate([[True], np.diff(tau) > 0])
        on_grid = gaussian_filter1d(np.interp(grid, tau[first], values[first]), sigma=sigma / self.dt, mode="nearest")
        return np.interp(tau, grid, on_grid)


def _to_tables(recording_id: int, tracks: list[_Track], n_frames: int, dt: float) -> tuple[pd.DataFrame, pd.DataFrame, list[int]]:
    """The tracks as the inD tables, ordered by first frame; and which input track each row is."""
    blocks, meta = [], []
    order = [k for k in sorted(range(len(tracks)), key=lambda k: tracks[k].frame0)
             if min(len(tracks[k].xy), n_frames - tracks[k].frame0) >= 2]
    for track_id, k in enumerate(order):
        tr = tracks[k]
        n = min(len(tr.xy), n_frames - tr.frame0)
        xy, frame0, length, width, cls = tr.xy[:n], tr.frame0, tr.length, tr.width, tr.agent_class
        vel = np.gradient(xy, dt, axis=0)
        acc = np.gradient(vel, dt, axis=0)
        speed = np.linalg.norm(vel, axis=1)
        if tr.heading is None:
            heading = _hold_heading(np.arctan2(vel[:, 1], vel[:, 0]), speed)
        else:
            heading = np.broadcast_to(np.asarray(tr.heading, float), (len(tr.xy),))[:n]
        tan = np.column_stack([np.cos(heading), np.sin(heading)])
        nor = np.column_stack([-tan[:, 1], tan[:, 0]])
        frames = frame0 + np.arange(n)
        blocks.append({
            "recordingId": np.full(n, recording_id), "trackId": np.full(n, track_id), "frame": frames,
            "trackLifetime": np.arange(n), "xCenter": xy[:, 0], "yCenter": xy[:, 1],
            "heading": np.degrees(heading) % 360.0, "width": np.full(n, width), "length": np.full(n, length),
            "xVelocity": vel[:, 0], "yVelocity": vel[:, 1], "xAcceleration": acc[:, 0],
            "yAcceleration": acc[:, 1], "lonVelocity": (vel * tan).sum(1), "latVelocity": (vel * nor).sum(1),
            "lonAcceleration": (acc * tan).sum(1), "latAcceleration": (acc * nor).sum(1),
        })
        meta.append({"recordingId": recording_id, "trackId": track_id, "initialFrame": int(frames[0]),
                     "finalFrame": int(frames[-1]), "numFrames": n, "width": width, "length": length,
                     "class": cls})
    table = pd.DataFrame({col: np.concatenate([b[col] for b in blocks]) for col in blocks[0]})
    return table, pd.DataFrame(meta), order


def _hold_heading(raw: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Heading from the velocity while moving; held at the last moving value while standing."""
    return _held(raw, speed > 0.3, 0.0)

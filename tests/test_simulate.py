"""The digital twin: SUMO interaction on every shipped map, human habits on top, seeded determinism."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from natproj_core.common.geometry import box_corners
from natproj_core.data.lanelet import MapError, load_map
from natproj_core.data.levelx import VEHICLE_CLASSES, read_recording, write_recording
from natproj_core.rules.monitor import Monitor, MonitorConfig
from natproj_core.rules.road_rules import read_rules
from natproj_core.twin.interaction import (
    CRITICAL_GAP,
    StopCause,
    _first_to_conflict,
    _last_under_way,
    _pedestrian_ahead,
    _stop_starts,
    boxes_overlap,
    delay_by_approach,
    overlap_frames,
    waiting_by_approach,
)
from natproj_core.twin.parking import LANE_MARGIN, PASSING_GAP
from natproj_core.twin.simulate import (
    CYCLING_SPEED,
    OUTLIER_SPEED,
    STOP_SIGN_WAIT,
    Driver,
    RollingQuota,
    SimConfig,
    _bicycle,
    _choose_route,
    _draw_driver,
    read_fcd,
    run_simulation,
    simulate,
)
from natproj_core.twin.sumo_net import CROSSING_VISIBILITY, VISIBILITY, build_network
from tests.conftest import MAP_FILES, MAPS
from tests.map_variants import VARIANTS

DT = 1 / 25
ROUND_MAPS = ("DEU_Kackertstrasse-1", "DEU_Neuweiler-1", "DEU_Thiergarten-1")


def _dataset(map_file) -> str:
    return "rounD" if map_file.stem in ROUND_MAPS else "inD"


@pytest.fixture(scope="module")
def short_runs():
    """Two minutes of traffic on each shipped map."""
    cfg = SimConfig(duration=120.0, pedestrians_per_minute=6.0, bicycles_per_minute=2.0)
    return {m.stem: run_simulation(load_map(m), 3, _dataset(m), 0, cfg, seed=5) for m in MAP_FILES}


@pytest.mark.parametrize("map_file", MAP_FILES, ids=lambda p: p.stem)
def test_every_shipped_map_gives_interacting_human_traffic(map_file, short_runs, tmp_path):
    sim = short_runs[map_file.stem]
    rec = sim.recording
    write_recording(rec, tmp_path)
    back = read_recording(tmp_path, 3, _dataset(map_file))  # the reader accepts what the simulator writes
    t = back.tracks.merge(back.tracks_meta[["trackId", "class"]], on="trackId")
    assert {"car"} <= set(t["class"])

    report = sim.interaction()
    assert report.overlap_frames_vehicles == 0, "no two vehicles drive through each other"
    assert report.overlap_frames_pedestrian == 0, "no vehicle drives over a pedestrian"
    uncaused = report.stop_causes[StopCause.NONE.value]
    assert uncaused <= 1, f"two minutes hold few stops, and at most one without a cause: {report.stop_causes}"
    assert report.speed_max < 1.2 * report.speed_limit
    assert report.lon_accel_p99 <= 4.0 and report.lat_accel_p99 <= 3.5
    # The closest SUMO lets a follower stand is 0.5 m (seen: a cyclist behind a car inside a junction).
    assert report.gap_m["min"] >= 0.5, "queues keep a gap"

    for _, g in t.groupby("trackId"):
        x, y = g["xCenter"].to_numpy(), g["yCenter"].to_numpy()
        vx, vy = g["xVelocity"].to_numpy(), g["yVelocity"].to_numpy()
        # No teleporting: displacement per frame matches the reported velocity.
        assert np.abs(np.diff(x) / DT - 0.5 * (vx[1:] + vx[:-1])).max() < 0.25
        assert np.abs(np.diff(y) / DT - 0.5 * (vy[1:] + vy[:-1])).max() < 0.25


def test_the_full_stops_of_all_maps_have_a_cause(short_runs):
    """Under the strict definition (docs/twin.md), pooled over the shipped maps' short runs."""
    stops = pd.concat([sim.stops().stops for sim in short_runs.values()])
    rest = stops[stops["cause"] != StopCause.CAUTIOUS.value]
    assert len(rest) >= 25, "enough stops that two without a cause fail the share below"
    assert (rest["cause"] != StopCause.NONE.value).mean() >= 0.95
    caused = rest[rest["cause"] != StopCause.NONE.value]
    assert (caused["other"] >= 0).all() or set(caused.loc[caused["other"] < 0, "cause"]) <= {StopCause.STOP_SIGN.value}


def test_a_vehicle_that_sumo_holds_still_stands_still_in_the_recording(short_runs):
    """Its habits do not slide it sideways on the spot: where SUMO holds a vehicle below the
    rule monitor's standstill for a second, the recording does not move it sideways, so the
    monitor sees the stop SUMO made."""
    standstill = MonitorConfig().standstill
    sideways = {}
    for name, sim in short_runs.items():
        fcd = sim.fcd.sort_values(["trackId", "frame"])
        slowest = fcd.groupby("trackId")["speed"].transform(lambda v: v.rolling(25, center=True).max())
        rows = fcd[slowest < standstill][["trackId", "frame"]].merge(sim.recording.tracks, on=["trackId", "frame"])
        if len(rows):
            sideways[name] = float(rows["latVelocity"].abs().max())
    assert len(sideways) >= 5, "vehicles stand on most maps"
    assert max(sideways.values()) < 0.2 * standstill, sideways


def test_pedestrians_cross_and_vehicles_wait_for_them(frankenburg):
    sim = run_simulation(frankenburg, 1, "inD", 2, SimConfig(duration=600.0, pedestrians_per_minute=8.0,
                                                             arrivals_per_minute=6.0), seed=2)
    stops = sim.stops().counts()
    assert sim.pedestrians_crossed >= 10, "people walk over the zebra crossings"
    assert stops[StopCause.PEDESTRIAN.value] >= 3, "and drivers stop for them"
    assert stops[StopCause.LEADER.value] >= 3, "queues form behind them"


def test_roundabout_entries_yield_to_the_ring():
    """Vehicles that stop for one with priority stand on their entry, before the ring, and the
    first of them at its edge: checked by position (lane names say nothing: ring lanes are L...
    too)."""
    from shapely.geometry import Point
    from shapely.ops import unary_union

    lmap = load_map(MAPS / "DEU_Kackertstrasse-1.xml")
    sim = run_simulation(lmap, 1, "rounD", 1, SimConfig(duration=300.0, arrivals_per_minute=8.0,
                                                        pedestrians_per_minute=0.0), seed=3)
    stops = sim.stops()
    assert stops.counts()[StopCause.PRIORITY_VEHICLE.value] >= 3
    waiting = sim.recording.tracks.merge(stops.stops[stops.stops["cause"] == StopCause.PRIORITY_VEHICLE.value],
                                         on=["trackId", "frame"])
    ring = unary_union([lmap.lanelets[i].polygon for i in lmap.ring])
    where = [Point(x, y) for x, y in zip(waiting["xCenter"], waiting["yCenter"])]
    # Waiting at the conflict, a merging car's centre may just reach over the ring lanelet's
    # border; a ring vehicle may also brake to a stop for an impatient entry. Few, not none.
    assert sum(ring.contains(p) for p in where) <= 0.1 * len(where), "hardly anyone waits on the ring"
    assert min(ring.distance(p) for p in where) < 8.0, "the first in line waits at the ring's edge"


def test_full_stops_have_causes_and_cautious_drivers_are_named(frankenburg):
    sim = run_simulation(frankenburg, 1, "inD", 2, SimConfig(duration=240.0, cautious_share=0.5), seed=8)
    stops = sim.stops()
    counts = stops.counts()
    assert counts[StopCause.CAUTIOUS.value] >= 3, "cautious drivers stop with no one there"
    assert stops.caused_share >= 0.95
    assert set(stops.stops["cause"]) <= {c.value for c in StopCause}


def test_seeded_and_deterministic(frankenburg):
    cfg = SimConfig(duration=40.0)
    a = simulate(frankenburg, 1, "inD", 2, cfg, seed=11)
    b = simulate(frankenburg, 1, "inD", 2, cfg, seed=11)
    c = simulate(frankenburg, 1, "inD", 2, cfg, seed=12)
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    pd.testing.assert_frame_equal(a.tracks_meta, b.tracks_meta)
    assert not a.tracks.shape == c.tracks.shape or not np.allclose(a.tracks["xCenter"], c.tracks["xCenter"])


def test_parked_cars_stand_on_the_lane_edge_and_passers_slow_and_swerve(frankenburg):
    sim = run_simulation(frankenburg, 1, "inD", 2, SimConfig(duration=180.0, parked=3, pedestrians_per_minute=0.0), seed=2)
    rec, limit = sim.recording, sim.recording.recording_meta["speedLimit"].iloc[0]
    assert len(sim.parked) == 3
    standing = rec.tracks.groupby("trackId").filter(lambda g: len(g) == 180 * 25 and np.ptp(g["xCenter"]) == 0)
    assert standing["trackId"].nunique() == 3
    t = sim.fcd.merge(rec.tracks[["trackId", "frame", "xCenter", "yCenter", "width", "length"]], on=["trackId", "frame"])
    passers = 0
    for car in sim.parked:
        assert 0.0 < car.intrusion < car.width, "it stands partly in the lane"
        centre_pos = t["pos"] - 0.5 * t["length"]
        beside = t[(t["lane"] == car.lane) & centre_pos.between(car.rear, car.front)]
        if beside.empty:
            continue
        normal = np.array([-np.sin(car.heading), np.cos(car.heading)])
        gap = np.abs((beside[["xCenter", "yCenter"]].to_numpy() - car.centre) @ normal) - 0.5 * (beside["width"] + car.width)
        # On the lane centre a car would pass at 0.5 lane width - intrusion - half its width: less.
        room = car.lane_width - car.intrusion - beside["width"] - LANE_MARGIN
        assert (gap >= np.minimum(PASSING_GAP, room) - 0.05).all(), "passers swerve out to keep their distance"
        assert (beside["speed"] <= 0.8 * limit).all(), "and slow down"
        passers += beside["trackId"].nunique()
    assert passers >= 5
    assert overlap_frames(rec.tracks, rec.tracks_meta) == (0, 0)


def test_round_trucks_pull_trailers_on_their_path():
    cfg = SimConfig(duration=150.0, heavy_share=0.6, trailer_share=1.0, pedestrians_per_minute=0.0)
    sim = run_simulation(load_map(MAPS / "DEU_Kackertstrasse-1.xml"), 1, "rounD", 1, cfg, seed=4)
    rec = sim.recording
    meta = rec.tracks_meta
    trailers = meta[meta["class"] == "trailer"]
    assert len(trailers) >= 2
    t = rec.tracks.merge(meta[["trackId", "class"]], on="trackId")
    for _, tr in trailers.iterrows():  # a truck drives just ahead of each trailer, at every frame
        mine = t[t["trackId"] == tr["trackId"]].set_index("frame")
        trucks = t[(t["class"] == "truck") & t["frame"].isin(mine.index)]
        gaps = trucks.groupby("trackId").apply(
            lambda g: np.hypot(*(g.set_index("frame")[["xCenter", "yCenter"]] - mine[["xCenter", "yCenter"]]).dropna().to_numpy().T).max())
        assert gaps.min() < 16.0
    assert sim.interaction().overlap_frames_vehicles == 0


def test_boxes_overlap_is_the_separating_axis_test():
    zero = np.zeros(3)
    a = box_corners(zero, zero, zero, np.full(3, 4.0), np.full(3, 2.0))
    b = box_corners(np.array([3.9, 4.1, 2.9]), np.array([0.0, 0.0, 1.9]), np.array([0.0, 0.0, np.pi / 4]),
                    np.full(3, 4.0), np.full(3, 2.0))
    assert boxes_overlap(a, b).tolist() == [True, False, True]
    # A corner-to-corner near miss that bounding circles would call a hit.
    c = box_corners(np.array([4.3]), np.array([2.3]), np.array([np.pi / 4]), np.array([4.0]), np.array([2.0]))
    assert not boxes_overlap(a[:1], c)[0]


def test_every_map_converts_to_a_sumo_network_kackertstrasse_included(tmp_path):
    for map_file in MAP_FILES:
        lmap = load_map(map_file)
        net = build_network(lmap, tmp_path / map_file.stem, 50 / 3.6)
        root = ET.parse(net.net_file).getroot()
        normal = {e.get("id") for e in root.iter("edge") if e.get("function") is None}
        for route in lmap.all_routes():  # every route of the lane graph is drivable in SUMO
            edges = net.route(route.lanelets)
            assert edges and set(edges) <= normal
        assert {e for e in lmap.entries() if lmap.routes_from(e)} <= set(net.edges_of), "every entry with a route carries traffic"
        if map_file.stem == "DEU_Kackertstrasse-1":
            assert len(lmap.ring) == 8 and root.find("roundabout") is not None
            assert len(net.crossings) >= 2
        assert not lmap.ring & lmap.junction, "the ring stays a ring, where the map types a piece of it intersection too"
        for crossing in net.crossings:  # a car fits between a crossing and its junction
            assert all(net.room(crossing, e) > 9.0 for e in crossing.edges), crossing


def test_no_vehicle_waits_on_a_crossing_or_cuts_a_bend_into_another_lane(tmp_path):
    import natproj_core.twin.simulate as sim

    lmap = load_map(MAPS / "DEU_Kackertstrasse-1.xml")
    net = build_network(lmap, tmp_path, 50 / 3.6)
    cfg = SimConfig(duration=300.0, heavy_share=0.5, trailer_share=1.0)
    demand = sim._demand(lmap, net, [], cfg, "rounD", np.random.default_rng(0))
    heavy = [v for v in demand.vehicles if v.driver.trailer]
    assert len(heavy) >= 5, "rounD trucks with trailers still find routes"
    routes = {tuple(net.route(r.lanelets)): r for r in lmap.all_routes()}
    for v in demand.vehicles:
        assert v.driver.sumo_length <= net.waiting_room(v.edges)
        body = max(v.driver.length, v.driver.trailer)
        if body > sim.LONG_BODY:
            assert lmap.off_tracking(routes[tuple(v.edges)], body, v.driver.width) <= sim.OFF_TRACKING


def test_maps_are_read_by_commonroad_io_with_their_junctions_and_signs():
    frankenburg = load_map(MAPS / "DEU_AachenFrankenburg-1.xml")
    assert {108, 109, 112} <= frankenburg.junction  # typed as intersection
    assert any(ll.yields for ll in frankenburg.drivable.values())
    kackert = load_map(MAPS / "DEU_Kackertstrasse-1.xml")
    assert kackert.ring and not kackert.ring & set(kackert.entries())


def test_a_broken_map_names_its_file(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text("<commonRoad><lanelet id='1'><leftBound>")
    with pytest.raises(MapError, match="broken.xml"):
        load_map(bad)
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "missing.xml")


MINIMAL_MAP = """<?xml version='1.0' encoding='UTF-8'?>
<commonRoad commonRoadVersion="2020a" benchmarkID="DEU_Tiny-1" date="2020-01-01" author="natproj" affiliation="" source="" timeStepSize="0.1">
  <location><geoNameId>-999</geoNameId><gpsLatitude>999.0</gpsLatitude><gpsLongitude>999.0</gpsLongitude></location>
  <scenarioTags><urban/></scenarioTags>
  <lanelet id="1">
    <leftBound><point><x>0</x><y>1.75</y></point><point><x>60</x><y>1.75</y></point></leftBound>
    <rightBound><point><x>0</x><y>-1.75</y></point><point><x>60</x><y>-1.75</y></point></rightBound>
    <successor ref="2"/><laneletType>urban</laneletType>
  </lanelet>
  <lanelet id="2">
    <leftBound><point><x>60</x><y>1.75</y></point><point><x>90</x><y>11.75</y></point><point><x>100</x><y>41.75</y></point></leftBound>
    <rightBound><point><x>60</x><y>-1.75</y></point><point><x>93.5</x><y>9.5</y></point><point><x>103.5</x><y>41.75</y></point></rightBound>
    <predecessor ref="1"/><laneletType>urban</laneletType>
  </lanelet>
</commonRoad>
"""


@pytest.mark.parametrize("variant", [*VARIANTS, None], ids=lambda v: v.name if v else "doubled-parking")
@pytest.mark.parametrize("stem", ["DEU_Kackertstrasse-1", "DEU_AachenHeckstrasse-1"])
def test_maps_of_our_own_making_drive_without_overlaps(stem, variant, tmp_path):
    """The shipped maps mirrored, rotated, 10 % narrower or wider, or with twice the parked cars:
    a ring with its merges, and junctions with crossings. Failures found here are fixed in the
    twin (a crossing netconvert left out, lanes side by side that share a border)."""
    path = variant.write(MAPS / f"{stem}.xml", tmp_path) if variant else MAPS / f"{stem}.xml"
    lmap = load_map(path)
    cfg = SimConfig(duration=120.0, pedestrians_per_minute=4.0, bicycles_per_minute=2.0, parked=4 if variant else 8)
    r = run_simulation(lmap, 1, "rounD" if lmap.ring else "inD", 0, cfg, seed=1).interaction()
    assert r.overlap_frames_vehicles == 0 and r.overlap_frames_pedestrian == 0
    assert r.stop_causes[StopCause.NONE.value] <= 1, r.stop_causes
    assert r.speed_max < 1.2 * r.speed_limit
    # A mirrored map is left-hand traffic on links netconvert shapes for right-hand traffic,
    # which come out tighter: lateral acceleration is held to 4 m/s^2 here, 3.5 on the maps.
    assert r.lon_accel_p99 <= 4.0 and r.lat_accel_p99 <= 4.0


def test_lanes_drawn_a_little_wide_stay_lanes_of_one_road(tmp_path):
    """Widened by 10 %, lanes side by side overlap along their shared border: a sliver, not a
    merge, so they do not join a junction (every entry of the map used to vanish into one, and
    the map had no way in). One pair, an entry beside an exit on a wide two-way road, shares
    more than a sliver and joins."""
    wide = {v.name: v for v in VARIANTS}["wide"]
    original = load_map(MAPS / "DEU_AachenBendplatz-1.xml")
    widened = load_map(wide.write(MAPS / "DEU_AachenBendplatz-1.xml", tmp_path))
    assert len(widened.entries()) >= len(original.entries()) - 1
    assert len(widened.junction - original.junction) <= 2


def test_no_link_runs_backwards_from_its_lane(tmp_path):
    """netconvert cuts a lanelet shorter than its junctions' shapes to a stub past its own end
    and links it back into the next lane; such a lanelet joins the junction (Heckstrasse has
    two)."""
    import xml.etree.ElementTree as ET

    from natproj_core.twin.sumo_net import _turned_back

    net = build_network(load_map(MAPS / "DEU_AachenHeckstrasse-1.xml"), tmp_path, 50 / 3.6)
    lmap = load_map(MAPS / "DEU_AachenHeckstrasse-1.xml")
    assert _turned_back(ET.parse(net.net_file).getroot(), net, lmap) == set()
    assert {130, 133} <= {i for i in load_map(MAPS / "DEU_AachenHeckstrasse-1.xml").drivable} - set(net.edges_of)


def test_people_walk_only_over_crossings_netconvert_built(tmp_path):
    import xml.etree.ElementTree as ET

    net = build_network(load_map(MAPS / "DEU_AachenHeckstrasse-1.xml"), tmp_path, 50 / 3.6)
    requested = (tmp_path / "map.con.xml").read_text().count("<crossing ")
    built = {e.get("id") for e in ET.parse(net.net_file).getroot().iter("edge") if e.get("function") == "crossing"}
    assert 0 < len(net.crossings) < requested, "netconvert leaves one of this map's crossings out"
    assert all(any(b.startswith(f":{c.node}_c") for b in built) for c in net.crossings)


def test_any_lanelet_map_works(tmp_path):
    path = tmp_path / "tiny.xml"
    path.write_text(MINIMAL_MAP)
    lmap = load_map(path)
    assert lmap.entries() == [1] and [r.lanelets for r in lmap.all_routes()] == [(1, 2)]
    rec = simulate(lmap, 1, "inD", 9, SimConfig(duration=60.0, parked=1), seed=0)
    cars = rec.tracks_meta[rec.tracks_meta["class"] == "car"]
    assert len(cars) >= 3
    assert overlap_frames(rec.tracks, rec.tracks_meta) == (0, 0)


PERSON = '        <person id="p0" x="7.000" y="8.125" angle="180.00" speed="1.20" pos="0.50" edge=":n1_c0"/>\n'
FCD = """<?xml version="1.0" encoding="UTF-8"?>
<fcd-export>
    <timestep time="0.08">
        <vehicle id="v0" x="1.500" y="-2.250" angle="90.00" speed="3.10" pos="4.00" lane="L1_0" leaderID="" leaderGap="-1.00"/>
    </timestep>
    <timestep time="0.16">
{person}        <vehicle id="v0" x="1.750" y="-2.250" angle="90.00" speed="3.20" pos="4.25" lane="L1_0" leaderID="v1" leaderGap="12.50"/>
        <vehicle id="v1" x="14.250" y="-2.250" angle="90.00" speed="0.00" pos="16.75" lane="L1_0" leaderID="" leaderGap="-1.00"/>
    </timestep>
</fcd-export>
"""


def test_fcd_rows_read_back_with_their_numbers_and_names(tmp_path):
    path = tmp_path / "fcd.xml"
    path.write_text(FCD.format(person=PERSON))
    fcd = read_fcd(path)
    assert list(fcd["id"]) == ["v0", "v0", "v1", "p0"] and list(fcd["time"]) == [0.08, 0.16, 0.16, 0.16]
    assert fcd.loc[1, ["x", "y", "pos", "leaderGap"]].tolist() == [1.75, -2.25, 4.25, 12.5]
    assert list(fcd["leaderID"].astype(str)) == ["", "v1", "", ""] and fcd.loc[3, "edge"] == ":n1_c0"
    assert fcd.loc[3, "leaderGap"] == -1.0 and fcd.loc[3, "lane"] == ""
    assert all(fcd[c].dtype == float for c in ("time", "x", "y", "angle", "speed", "pos", "leaderGap"))
    path.write_text(FCD.format(person=""))  # a recording without people
    assert list(read_fcd(path)["id"].astype(str)) == ["v0", "v0", "v1"]


def test_fcd_rows_of_another_form_are_an_error_not_lost_rows(tmp_path):
    path = tmp_path / "fcd.xml"
    path.write_text(FCD.format(person=PERSON).replace(' leaderID="v1"', ""))  # SUMO asked for other attributes
    with pytest.raises(RuntimeError, match="unexpected form"):
        read_fcd(path)


def test_overlap_frames_counts_each_frame_with_touching_boxes_once():
    """Two cars that touch in frames 3 and 4 (twice in frame 4), a walker under a car in frame 5,
    two walkers together (no box of their own) and a car far away: 2 + 1 frames."""
    rows = [  # trackId, frame, x, y, heading
        *[(0, f, 0.0, 0.0, 0.0) for f in range(8)],
        *[(1, f, 4.0 if f in (3, 4) else 20.0, 0.5, 0.0) for f in range(8)],
        (2, 4, -4.0, 0.0, 180.0),
        (3, 5, 1.0, 0.2, 90.0), (4, 6, 50.0, 50.0, 0.0), (5, 6, 50.1, 50.0, 0.0),
        *[(6, f, 300.0, 300.0, 0.0) for f in range(8)],
    ]
    tracks = pd.DataFrame(rows, columns=["trackId", "frame", "xCenter", "yCenter", "heading"]).assign(length=4.5, width=1.8)
    meta = pd.DataFrame({"trackId": range(7), "class": ["car", "car", "car", "pedestrian", "pedestrian", "pedestrian", "truck"]})
    assert overlap_frames(tracks, meta) == (2, 1)


def test_waiting_is_summarised_per_approach_from_each_vehicles_standing_time():
    """Two vehicles from L1 stand 2 s and 0 s, one from L7 stands 1 s, at 25 Hz; rows without an
    approach (a parked car's) count for none."""
    fcd = pd.DataFrame({
        "trackId": [0] * 100 + [1] * 50 + [2] * 60 + [3] * 40,
        "speed": [0.0] * 50 + [5.0] * 50 + [5.0] * 50 + [0.01] * 25 + [3.0] * 35 + [0.0] * 40,
        "approach": ["L1"] * 150 + ["L7"] * 60 + [""] * 40,
    }).astype({"approach": "category"})
    w = waiting_by_approach(fcd, 25.0)
    assert set(w) == {"L1", "L7"}
    assert w["L1"]["vehicles"] == 2 and w["L1"]["max"] == pytest.approx(2.0) and w["L1"]["p50"] == pytest.approx(1.0)
    assert w["L7"] == {"vehicles": 1, "p50": 1.0, "p90": 1.0, "max": 1.0}


def test_delay_is_the_time_lost_against_the_drivers_own_cruising_speed():
    """At 10 Hz: track 0 cruises at 10 m/s for 8 s (no delay); track 1 cruises at 10 m/s, then
    stands 3 s (3 s lost); track 2 is cut off by the recording's end, track 3 by its start."""
    def trip(track, approach, start, speeds):
        return pd.DataFrame({"trackId": track, "frame": np.arange(start, start + len(speeds)), "approach": approach,
                             "speed": speeds})
    fcd = pd.concat([trip(3, "L1", 0, [10.0] * 20), trip(0, "L1", 5, [10.0] * 80),
                     trip(1, "L1", 5, [10.0] * 80 + [0.0] * 30), trip(2, "L7", 150, [10.0] * 50)])
    d = delay_by_approach(fcd.astype({"approach": "category"}), 10.0)
    assert set(d) == {"L1"} and d["L1"]["vehicles"] == 2
    assert d["L1"]["max"] == pytest.approx(3.0, abs=0.11) and d["L1"]["p50"] == pytest.approx(1.5, abs=0.11)


@pytest.mark.parametrize(("x", "y", "vy", "ahead"), [
    (5.0, 0.5, 0.0, True),      # standing in the path ahead
    (5.0, 14.0, -1.0, True),    # on the crossing, walking towards the path
    (5.0, 14.0, 1.0, False),    # walking away from it
    (-12.0, 0.5, 0.0, False),   # behind the vehicle
    (30.0, 0.5, 0.0, False),    # too far ahead for the crossing it waits at
    (1.0, 8.0, 0.0, False),     # near the front but standing beside the road, not on a crossing of the path
])
def test_a_stop_is_caused_by_a_pedestrian_on_or_entering_the_crossing_ahead(x, y, vy, ahead):
    peds = pd.DataFrame({"frame": [3], "trackId": [9], "xCenter": [x], "yCenter": [y], "xVelocity": [0.0],
                         "yVelocity": [vy]}).groupby("frame")
    assert _pedestrian_ahead(peds, 3, np.zeros(2), 0.0) == (9 if ahead else -1)
    assert _pedestrian_ahead(peds, 4, np.zeros(2), 0.0) == -1


# A waiting vehicle's path ahead runs along y = 0 from x = 2 to 30; the others' paths are sampled
# every 0.25 s over the critical gap.
PATH = np.column_stack([np.linspace(2.0, 30.0, 57), np.zeros(57)])
T = np.arange(0.0, CRITICAL_GAP + 1e-9, 0.25)


def _driving(x, y, vx, vy):
    return np.column_stack([x + vx * T, y + vy * T])


@pytest.mark.parametrize(("future", "caused"), [
    (_driving(10.0, -20.0, 0.0, 5.0), True),     # crossing the path, there in 4 s
    (_driving(10.0, -20.0, 0.0, 2.0), False),    # crossing, but 10 s away: beyond the critical gap
    (_driving(10.0, -3.0, 0.0, -5.0), False),    # beside the path, driving away from it
    (_driving(12.0, 0.5, 0.0, 0.0), True),       # standing in the conflict area
    (_driving(40.0, 20.0, 0.0, -4.0), False),    # crossing well past the path's 30 m
    # on a ring: a straight line from here would miss the path, the recorded arc meets it
    (np.column_stack([20.0 + 12.0 * np.cos(np.pi / 2 + 0.5 * T), 12.0 * np.sin(np.pi / 2 + 0.5 * T)]), True),
])
def test_a_stop_is_caused_by_a_vehicle_only_if_it_reaches_the_conflict_area_within_the_critical_gap(future, caused):
    assert CRITICAL_GAP < 10.0
    assert _first_to_conflict({7: future}, PATH) == (7 if caused else -1)


def test_the_earliest_vehicle_to_reach_the_conflict_area_is_the_cause():
    futures = {1: _driving(10.0, -25.0, 0.0, 5.0), 2: _driving(20.0, 12.0, 0.0, -6.0)}
    assert _first_to_conflict(futures, PATH) == 2


def test_a_follower_on_the_lane_behind_is_no_foe_but_a_vehicle_merging_from_beside_is():
    """Ego 0 stands at the origin facing +x; 1 follows on its lane, 2 comes up beside it (a merge)."""
    from natproj_core.twin.interaction import _Scene

    frames = np.arange(50)
    rows = [(0, f, 0.0, 0.0, 0.0) for f in frames] + [(1, f, -8.0 + 0.2 * f, 0.0, 0.0) for f in frames] \
        + [(2, f, -8.0 + 0.2 * f, 3.0, 0.0) for f in frames]
    tracks = pd.DataFrame(rows, columns=["trackId", "frame", "xCenter", "yCenter", "heading"]).assign(
        length=4.5, xVelocity=0.0, yVelocity=0.0)
    meta = pd.DataFrame({"trackId": [0, 1, 2], "class": ["car"] * 3})
    assert set(_Scene.of(tracks, meta, 25.0).futures(10, 0)) == {2}


def test_a_queue_creeping_forward_stops_once_until_it_drives_again():
    """Track 0 stops, creeps below MOVING and stops again (one stop), drives, stops (two);
    track 1 stands from its first row (no stop: never under way)."""
    speed = np.array([5.0, 0.0, 0.0, 0.5, 0.0, 0.0, 3.0, 0.0] + [0.0, 0.0, 2.0])
    track = np.array([0] * 8 + [1] * 3)
    assert _stop_starts(track, speed) == [1, 7]
    assert _stop_starts(track, speed, min_rows=2) == [1], "one row at zero speed is no full stop"
    assert _stop_starts(track, speed, min_rows=3) == [], "nor are two"


@pytest.mark.parametrize("share", [0.0, 1.0])
def test_lawful_drivers_stand_at_the_stop_sign_whichever_way_they_turn_and_rollers_do_not(share):
    """Heckstrasse's stop-sign lane has a movement with no foe, where SUMO's stop-sign junction
    halts no one: the monitor still finds every lawful driver's stop, and a roller's only where
    traffic with priority held them."""
    path = MAPS / "DEU_AachenHeckstrasse-1.xml"
    lmap = load_map(path)
    rec = run_simulation(lmap, 3, "inD", 3, SimConfig(duration=300.0, rolling_stop_share=share), seed=4).recording
    (stop,) = [r for name, r in Monitor.of(read_rules(path, lmap), lmap, 13.89).violation_rates(
        rec.tracks, rec.tracks_meta, rec.frame_rate, VEHICLE_CLASSES).items() if r["kind"] == "stop"]
    assert stop["vehicles"] >= 8
    if share == 0.0:
        assert stop["rate"] == 0.0
    else:
        assert stop["rate"] >= 0.8


@pytest.mark.parametrize("share", [0.0, 0.1, 0.3, 0.5])
def test_the_rolling_quota_gives_every_route_the_configured_share(share):
    quota = RollingQuota(share, np.random.default_rng(0))
    waits = {route: [quota.wait(route) for _ in range(n)] for route, n in (((1, 5, 9), 7), ((2, 5), 13), ((3,), 40))}
    for route, w in waits.items():
        rolled = sum(x == 0.0 for x in w)
        assert abs(rolled - share * len(w)) < 1.0, (route, rolled)
        assert all(STOP_SIGN_WAIT[0] <= x <= STOP_SIGN_WAIT[1] for x in w if x > 0)


def test_where_the_driver_decided_to_stop_is_the_last_row_under_way():
    """Track 0 brakes slowly (2.0, 0.9, 0.4) before it stands: it decided at the 2.0 m/s row."""
    speed = np.array([5.0, 2.0, 0.9, 0.4, 0.0, 0.0, 3.0, 0.0, 0.0])
    track = np.zeros(len(speed), int)
    rows = _stop_starts(track, speed)
    assert rows == [4, 7]
    assert _last_under_way(speed, rows).tolist() == [1, 6]


def test_cyclists_and_slow_outliers_cruise_at_their_own_speed_and_take_bends_like_others():
    rng = np.random.default_rng(0)
    riders = [_bicycle(rng) for _ in range(50)]
    assert all(r.speed_factor == 1.0 and CYCLING_SPEED[0] <= r.max_speed <= CYCLING_SPEED[1] for r in riders)
    drivers = [_draw_driver(rng, SimConfig(outlier_share=0.5, speeding_share=0.0), "inD") for _ in range(200)]
    slow = [d for d in drivers if d.max_speed < Driver.max_speed]
    assert 50 < len(slow) < 150
    assert all(d.max_speed == pytest.approx(OUTLIER_SPEED * d.speed_factor * SimConfig.speed_limit) for d in slow)
    assert min(d.speed_factor for d in slow) >= 0.6, "their share of a bend's speed is everyone's"


def test_drivers_see_the_traffic_they_yield_to_from_afar_and_zebra_crossings_from_nearer(tmp_path):
    build_network(load_map(MAPS / "DEU_AachenHeckstrasse-1.xml"), tmp_path, 50 / 3.6)
    conns = list(ET.parse(tmp_path / "map.con.xml").getroot().iter("connection"))
    over = [c for c in conns if c.get("from").rstrip("x") == c.get("to").rstrip("x")]  # a lanelet split at its crossing
    assert CROSSING_VISIBILITY < VISIBILITY
    assert over and all(float(c.get("visibility")) == CROSSING_VISIBILITY for c in over)
    others = [c for c in conns if c not in over]
    assert others and all(float(c.get("visibility")) == VISIBILITY for c in others)


def test_a_road_that_forks_before_its_stop_sign_is_a_minor_road(tmp_path):
    """Heckstrasse's lanelet 114 forks at junctions where it has right of way before every route
    from it stops at a sign or yields: it is a minor road."""
    lmap = load_map(MAPS / "DEU_AachenHeckstrasse-1.xml")
    net = build_network(lmap, tmp_path, 50 / 3.6)
    routes = [net.route(r.lanelets) for r in lmap.routes_from(114)]
    first = [next(e for e in edges if net.ends_at_junction(e)) for edges in routes]
    assert not set(first) & net.minor_approaches, "its first junctions give it right of way"
    assert net.on_minor_road(routes)
    assert not net.on_minor_road([net.route(r.lanelets) for r in lmap.routes_from(101)])


@pytest.mark.parametrize("stem", ["DEU_AachenBendplatz-1", "DEU_AachenHeckstrasse-1"])
def test_only_the_stop_sign_lanes_stop_and_the_major_road_turns_as_it_yields(stem, tmp_path):
    """The lanes into a stop sign's junction from the major road are no stop-sign lanes, and no
    link is a SUMO stop link: `priority_stop` would halt the major road's left turns too."""
    lmap = load_map(MAPS / f"{stem}.xml")
    net = build_network(lmap, tmp_path, 50 / 3.6)
    signed = {i for i, ll in lmap.drivable.items() if any(s.name == "STOP" for s in ll.signs)}
    assert net.stop_sign_lanes
    for lane in net.stop_sign_lanes:
        i = net.lanelet_of[lane.rsplit("_", 1)[0]]
        ways = [r.lanelets for e in lmap.entries() for r in lmap.routes_from(e) if i in r.lanelets]
        assert any(signed & set(w[w.index(i):]) for w in ways), lane
    states = {c.get("state") for c in ET.parse(net.net_file).getroot().iter("connection")}
    assert "s" not in states and "m" in states


def test_the_ring_keeps_right_of_way_where_entries_merge_into_it(tmp_path):
    """On Thiergarten three lanes merge into the ring at one node whose edges are stubs;
    netconvert took an entry for the main road there and had the ring yield to it."""
    lmap = load_map(MAPS / "DEU_Thiergarten-1.xml")
    net = build_network(lmap, tmp_path, 50 / 3.6)
    root = ET.parse(net.net_file).getroot()
    ring = {e for r in root.iter("roundabout") for e in r.get("edges").split()}
    into_ring = [c for c in root.iter("connection") if c.get("via") and not c.get("from").startswith(":")
                 and c.get("to") in ring]
    own = [c for c in into_ring if c.get("from") in ring]
    merging = [c for c in into_ring if c.get("from") not in ring]
    assert own and merging
    assert all(c.get("state") == "M" for c in own), "the ring's own links never yield"
    assert all(c.get("state") != "M" for c in merging), "whoever merges into the ring yields"


def test_an_entry_riding_on_the_ring_joins_it_upstream_of_the_entry_that_merges_where_the_map_ends_both(tmp_path):
    """On Thiergarten the north-east entry rides on the ring's lane for its last 15 m, where the
    map merges it with the ring and the north entry at one point: in one SUMO node, whichever
    entry yielded waited for both other streams (a waiting p90 of 21 to 57 s)."""
    lmap = load_map(MAPS / "DEU_Thiergarten-1.xml")
    rest = next(i for i in lmap.ring if set(lmap.graph.predecessors(i)) == {79, 103})
    assert lmap.drivable[103].length < 20.0 and set(lmap.graph.successors(rest)) == {102}
    assert set(lmap.graph.predecessors(102)) == {rest, 38}
    net = build_network(lmap, tmp_path, 50 / 3.6)
    root = ET.parse(net.net_file).getroot()
    ring = {e for r in root.iter("roundabout") for e in r.get("edges").split()}
    merge_node = {c.get("from"): c.get("via")[1:].rsplit("_", 2)[0] for c in root.iter("connection")
                  if c.get("via") and not c.get("from").startswith(":") and c.get("from") not in ring and c.get("to") in ring}
    assert len(merge_node) >= 4 and len(set(merge_node.values())) == len(merge_node), "each entry merges at a node of its own"


def test_the_rings_own_links_follow_the_maps_lanelets(tmp_path):
    """netconvert's own curves through Thiergarten's junctions on the ring (ring lanelets typed
    intersection) cut across the island and over the lanes beside it; the ring's way follows its
    lanelets (entries and exits keep netconvert's)."""
    from shapely.geometry import MultiLineString, Point

    lmap = load_map(MAPS / "DEU_Thiergarten-1.xml")
    net = build_network(lmap, tmp_path, 50 / 3.6)
    root = ET.parse(net.net_file).getroot()
    ring_edges = {e for r in root.iter("roundabout") for e in r.get("edges").split()}
    lanes = MultiLineString([lmap.drivable[i].center for i in lmap.ring])
    shapes = {lane.get("id"): np.array([p.split(",") for p in lane.get("shape").split()], float) for lane in root.iter("lane")}
    checked = 0
    for c in root.iter("connection"):
        via = c.get("via")
        if via and c.get("from") in ring_edges and c.get("to") in ring_edges:
            assert max(lanes.distance(Point(p)) for p in shapes[via]) < 1.0, via
            checked += 1
    assert checked >= 4


def test_few_drivers_take_a_u_turn_round_the_ring():
    """Drawn alike from a ring's routes, a U-turn would be every fourth or fifth driver, each
    passing every other entry."""
    lmap = load_map(MAPS / "DEU_Thiergarten-1.xml")
    routes = lmap.routes_from(106)
    assert sum(r.returns for r in routes) == 1 and len(routes) >= 4
    rng = np.random.default_rng(0)
    picks = [_choose_route(rng, routes, 0.03) for _ in range(4000)]
    assert abs(np.mean([r.returns for r in picks]) - 0.03) < 0.01
    others = [r for r in picks if not r.returns]
    assert len({r.lanelets for r in others}) == len(routes) - 1, "the other routes are all taken"
    assert not any(r.returns for e in load_map(MAPS / "DEU_AachenBendplatz-1.xml").entries()
                   for r in load_map(MAPS / "DEU_AachenBendplatz-1.xml").routes_from(e))

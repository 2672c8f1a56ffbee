"""Rules of the road from the maps, and the monitor that checks trajectories against them."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from commonroad.scenario.lanelet import StopLine as DrawnLine
from shapely.geometry import LineString, box

from natproj_core.data.lanelet import load_map, read_network
from natproj_core.rules.monitor import Monitor, MonitorConfig, RuleKind, Trajectory, check_speed, check_stop
from natproj_core.rules.road_rules import SpeedLimit, StopRule, read_rules
from tests.conftest import MAP_FILES, MAPS


def test_bendplatz_has_its_stop_sign_at_its_lines_and_its_defects_as_warnings():
    rules = read_rules(MAPS / "DEU_AachenBendplatz-1.xml")
    assert rules.speed_limits == ()
    (stop,) = rules.stops
    assert (stop.lanelet, stop.sign, stop.at_lanelet_end) == (5, 28, False), "the line that names the stop sign"
    text = " ".join(rules.warnings)
    assert "4000" in text, "stop lines naming a sign the map does not hold"
    assert "lanelet 4 carries a stop sign" in text, "the stop sign on lanes whose own line names another"
    assert "lanelet 22" in text, "a stop sign on a lane that leads out of the map"


def test_a_stop_line_drawn_short_of_its_lane_spans_the_lane():
    path = MAPS / "DEU_AachenBendplatz-1.xml"
    drawn = next(ll.stop_line for ll in read_network(path).lanelets if ll.lanelet_id == 5)
    assert isinstance(drawn, DrawnLine)
    (stop,) = read_rules(path).stops
    lane = load_map(path).lanelets[5].polygon
    length = float(np.linalg.norm(np.subtract(drawn.end, drawn.start)))
    assert np.linalg.norm(stop.line[1] - stop.line[0]) > length + 0.3, "longer than drawn"
    u = (stop.line[1] - stop.line[0]) / np.linalg.norm(stop.line[1] - stop.line[0])
    assert abs(u @ np.subtract(drawn.end, drawn.start)) == pytest.approx(length), "in the drawn line's direction"
    for end in stop.line:  # each end on the lane's bounds, not inside it
        assert lane.exterior.distance(LineString([end, end + 1e-9])) < 1e-6


def test_kackertstrasse_has_its_speed_limit_and_a_no_entry_sign_is_no_rule():
    rules = read_rules(MAPS / "DEU_Kackertstrasse-1.xml")
    (limit,) = rules.speed_limits
    assert limit.value == pytest.approx(13.89, abs=0.01) and 106 in limit.lanelets, "the north arm"
    assert rules.stops == ()
    assert any("no-entry" in w and "lanelet 52" in w for w in rules.warnings)
    assert any("no car drives" in w for w in rules.warnings)


@pytest.mark.parametrize("map_file", MAP_FILES, ids=lambda p: p.stem)
def test_natproj_rules_reads_every_shipped_map(map_file):
    done = subprocess.run([sys.executable, "-m", "pipelines.cli", "rules", "--map", str(map_file)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rules = read_rules(map_file)
    if not rules.speed_limits and not rules.stops:
        assert "no speed limit or stop sign" in done.stdout


def _straight(speeds: np.ndarray, dt: float = 0.1, x0: float = 0.0) -> Trajectory:
    """Along +x at the given speed profile."""
    x = x0 + np.concatenate([[0.0], np.cumsum(speeds[:-1] * dt)])
    return Trajectory(np.column_stack([x, np.zeros_like(x)]), np.column_stack([speeds, np.zeros_like(speeds)]), dt)


LIMIT = SpeedLimit((1,), 10.0, "sign 1")
ZONE = box(20.0, -2.0, 60.0, 2.0)


def test_speed_limit_reports_the_largest_excess_and_the_time_over():
    fast = check_speed(_straight(np.full(100, 12.0)), LIMIT, ZONE)
    assert fast.applies and not fast.passed
    assert fast.margin == pytest.approx(-2.0) and fast.time_over == pytest.approx(40.0 / 12.0, abs=0.11)
    slow = check_speed(_straight(np.full(100, 9.0)), LIMIT, ZONE)
    assert slow.passed and slow.margin == pytest.approx(1.0) and slow.time_over == 0.0
    away = check_speed(_straight(np.full(10, 15.0)), LIMIT, ZONE)
    assert not away.applies and away.passed, "never inside the limit's lanelets"


# A stop line across the lane at x = 30, crossed the lane's way in +x.
STOP = StopRule(1, np.array([[30.0, -2.0], [30.0, 2.0]]), 28, False, np.array([1.0, 0.0]))


def _approach(stand_s: float, creep: float = 0.0, dt: float = 0.1) -> Trajectory:
    """5 m/s to 2 m before the line, `stand_s` at `creep` m/s there, then on at 5 m/s."""
    speeds = np.concatenate([np.full(56, 5.0), np.full(int(round(stand_s / dt)), creep), np.full(40, 5.0)])
    return _straight(speeds, dt)


@pytest.mark.parametrize(("stand_s", "creep", "passed", "margin"), [
    (2.0, 0.0, True, 1.0),      # stood 2 s: 1 s beyond the dwell
    (0.5, 0.0, False, -0.5),    # too short a stop
    (3.0, 0.5, False, -1.0),    # rolled through at 0.5 m/s: never stood
])
def test_a_stop_sign_wants_a_standstill_for_the_dwell_before_the_line(stand_s, creep, passed, margin):
    c = check_stop(_approach(stand_s, creep), STOP)
    assert c.kind is RuleKind.STOP and c.applies
    assert c.passed is passed and c.margin == pytest.approx(margin, abs=0.11)


def test_a_stop_far_behind_the_line_or_a_crossing_the_other_way_is_not_the_stop():
    far = _straight(np.concatenate([np.full(20, 5.0), np.zeros(30), np.full(60, 5.0)]))  # stands at x = 9.5
    assert not check_stop(far, STOP, MonitorConfig(stop_distance=5.0)).passed
    back = Trajectory(_approach(0.0).xy[::-1].copy(), -_approach(0.0).velocity[::-1], 0.1)
    assert not check_stop(back, STOP).applies, "driving the other way never crosses the line the lane's way"


def test_check_applies_every_rule_of_a_map_to_a_trajectory():
    from natproj_core.data.lanelet import load_map

    rules, lmap = read_rules(MAPS / "DEU_AachenBendplatz-1.xml"), load_map(MAPS / "DEU_AachenBendplatz-1.xml")
    through = lmap.lanelets[5].center  # along the stop-sign lanelet, without stopping
    traj = Trajectory(through, np.gradient(through, axis=0) / 0.1, 0.1)
    results = Monitor.of(rules, lmap).check(traj)
    assert len(results) == len(rules.stops)
    crossed = [r for r in results if r.applies]
    assert crossed and not any(r.passed for r in crossed)


def test_violation_rates_count_the_vehicles_under_each_rule_and_those_that_broke_it():
    import pandas as pd

    from natproj_core.data.lanelet import load_map
    path = MAPS / "DEU_AachenBendplatz-1.xml"
    lmap, rules = load_map(path), read_rules(path)
    line = next(r for r in rules.stops if r.lanelet == 5)
    # Along the stop-sign lanelet at 25 Hz: track 0 drives through at 4 m/s, track 1 stands 2 s 1 m before the line.
    a, b = lmap.lanelets[5].center[0], lmap.lanelets[5].center[-1]
    u = (b - a) / np.linalg.norm(b - a)
    rows = []
    for track, stand in ((0, 0), (1, 50)):
        s = np.concatenate([np.arange(0.0, 2.0, 0.16), np.full(stand, 2.0), 2.0 + np.arange(1, 60) * 0.16])
        v = np.gradient(s, 0.04)
        for k, (sk, vk) in enumerate(zip(s, v)):
            p = line.middle - 3.0 * u + sk * u
            rows.append((track, k, p[0], p[1], vk * u[0], vk * u[1]))
    tracks = pd.DataFrame(rows, columns=["trackId", "frame", "xCenter", "yCenter", "xVelocity", "yVelocity"])
    meta = pd.DataFrame({"trackId": [0, 1], "class": ["car", "car"]})
    rates = Monitor.of(rules, lmap, default_limit=13.89).violation_rates(tracks, meta, 25.0, frozenset({"car"}))
    stop = rates["stop (sign 28) on lanelet 5"]
    assert stop == {"kind": RuleKind.STOP.value, "vehicles": 2, "violations": 1, "rate": 0.5}
    assert all(r["violations"] == 0 for name, r in rates.items() if name.startswith("speed"))

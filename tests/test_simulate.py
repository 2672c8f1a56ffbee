"""The digital twin: routes from any lanelet map, realistic kinematics, seeded determinism."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from natproj_core.lanelet import load_map
from natproj_core.levelx import VEHICLE_CLASSES, read_recording, write_recording
from natproj_core.simulate import SimConfig, simulate
from tests.conftest import MAP_FILES

DT = 1 / 25


@pytest.mark.parametrize("map_file", MAP_FILES, ids=lambda p: p.stem)
def test_every_shipped_map_gives_readable_realistic_recordings(map_file, tmp_path):
    dataset = "rounD" if map_file.stem in ("DEU_Kackertstrasse-1", "DEU_Neuweiler-1") else "inD"
    lmap = load_map(map_file)
    for route in lmap.all_routes():  # every route ends where the drivable graph ends
        assert not any(s in lmap.drivable for s in lmap.lanelets[route.lanelets[-1]].successors)
    rec = simulate(lmap, 3, dataset, 0, SimConfig(duration=90.0, bicycles_per_minute=4.0, pedestrians_per_minute=6.0), seed=5)
    write_recording(rec, tmp_path)
    back = read_recording(tmp_path, 3, dataset)  # the reader accepts what the simulator writes
    t = back.tracks.merge(back.tracks_meta[["trackId", "class"]], on="trackId")
    assert {"car", "pedestrian", "bicycle"} <= set(t["class"])

    for _, g in t.groupby("trackId"):
        x, y = g["xCenter"].to_numpy(), g["yCenter"].to_numpy()
        vx, vy = g["xVelocity"].to_numpy(), g["yVelocity"].to_numpy()
        # No teleporting: displacement per frame matches the reported velocity.
        assert np.abs(np.diff(x) / DT - 0.5 * (vx[1:] + vx[:-1])).max() < 0.25
        assert np.abs(np.diff(y) / DT - 0.5 * (vy[1:] + vy[:-1])).max() < 0.25
    veh = t[t["class"].isin(VEHICLE_CLASSES)]
    speed = np.hypot(veh["xVelocity"], veh["yVelocity"])
    acc = np.hypot(veh["xAcceleration"], veh["yAcceleration"])
    assert speed.max() < 17.0, "urban speeds (50 km/h limit)"
    assert np.percentile(speed[speed > 0.5], 50) > 3.0, "vehicles mostly move"
    assert acc.max() < 9.0 and np.percentile(acc, 99) < 5.0, "urban accelerations"


def test_seeded_and_deterministic(frankenburg):
    cfg = SimConfig(duration=40.0)
    a = simulate(frankenburg, 1, "inD", 2, cfg, seed=11)
    b = simulate(frankenburg, 1, "inD", 2, cfg, seed=11)
    c = simulate(frankenburg, 1, "inD", 2, cfg, seed=12)
    pd.testing.assert_frame_equal(a.tracks, b.tracks)
    assert not a.tracks.shape == c.tracks.shape or not np.allclose(a.tracks["xCenter"], c.tracks["xCenter"])


def test_parked_vehicles_stand_still(frankenburg):
    rec = simulate(frankenburg, 1, "inD", 2, SimConfig(duration=30.0, parked=3), seed=2)
    meta = rec.tracks_meta[rec.tracks_meta["numFrames"] == 30 * 25]
    parked = rec.tracks[rec.tracks["trackId"].isin(meta["trackId"])].groupby("trackId")
    assert (parked["xCenter"].agg(np.ptp) == 0).sum() >= 3


def test_human_variation_stops_and_offsets(frankenburg):
    rec = simulate(frankenburg, 1, "inD", 2, SimConfig(duration=300.0, parked=0), seed=4)
    t = rec.tracks.merge(rec.tracks_meta[["trackId", "class"]], on="trackId")
    cars = t[t["class"] == "car"]
    stopped = cars.assign(stop=np.hypot(cars["xVelocity"], cars["yVelocity"]) < 0.05).groupby("trackId")["stop"].any()
    assert 0.2 < stopped.mean() < 0.9, "some drivers stop at conflict points, others roll through"
    first = cars.groupby("trackId").head(1)
    assert first.groupby(first["xCenter"].round(-1))["yCenter"].std().max() > 0.1, "lateral offsets differ"


MINIMAL_MAP = """<?xml version='1.0' encoding='UTF-8'?>
<commonRoad commonRoadVersion="2020a">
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


def test_any_lanelet_map_works(tmp_path):
    path = tmp_path / "tiny.xml"
    path.write_text(MINIMAL_MAP)
    lmap = load_map(path)
    assert lmap.entries() == [1] and [r.lanelets for r in lmap.all_routes()] == [(1, 2)]
    rec = simulate(lmap, 1, "inD", 9, SimConfig(duration=60.0, parked=1), seed=0)
    cars = rec.tracks_meta[rec.tracks_meta["class"] == "car"]
    assert len(cars) >= 3

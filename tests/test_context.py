"""Interaction contexts from a recording alone: hand-made scenes, and the twin's record of why
its vehicles stopped (a ground truth the labels never read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from natproj_core.data.context import Context, ContextRules, Scene, label_contexts, stop_contexts
from natproj_core.data.lanelet import load_map
from natproj_core.data.levelx import to_canonical
from natproj_core.twin.interaction import StopCause
from natproj_core.twin.simulate import SimConfig, run_simulation

MAPS = Path(__file__).resolve().parents[1] / "maps"
RATE = 25.0
FRAMES = 250  # 10 s


def _track(tid: int, x0: float, y0: float, vx: float, vy: float, agent_class: str = "car",
           frames: int = FRAMES, length: float = 4.5) -> pd.DataFrame:
    """A road user at constant velocity from (x0, y0), one row per frame."""
    t = np.arange(frames) / RATE
    heading = np.degrees(np.arctan2(vy, vx)) if vx or vy else 0.0
    return pd.DataFrame({"dataset": "inD", "recording_id": 0, "track_id": tid, "frame": np.arange(frames),
                         "agent_class": agent_class, "x": x0 + vx * t, "y": y0 + vy * t, "heading": heading,
                         "vx": vx, "vy": vy, "length": length, "width": 1.8})


def _scene(*tracks: pd.DataFrame) -> Scene:
    return Scene(pd.concat(tracks, ignore_index=True), RATE)


def test_a_vehicle_close_ahead_on_the_path_is_followed():
    label = _scene(_track(1, 0, 0, 10, 0), _track(2, 22, 0, 10, 0)).label(1, 0)
    assert label.context is Context.FOLLOWING and label.other == 2
    assert label.distance == pytest.approx(22 - 4.5, abs=0.3)
    assert label.time_to_arrive == pytest.approx(1.75, abs=0.05)  # its time headway


def test_a_leader_far_ahead_or_in_the_next_lane_leaves_the_ego_free():
    assert _scene(_track(1, 0, 0, 10, 0), _track(2, 60, 0, 10, 0)).label(1, 0).context is Context.FREE
    assert _scene(_track(1, 0, 0, 10, 0), _track(2, 15, 3.5, 10, 0)).label(1, 0).context is Context.FREE


def test_oncoming_traffic_in_its_own_lane_is_no_conflict():
    assert _scene(_track(1, 0, 0, 10, 0), _track(2, 60, 3.5, -10, 0)).label(1, 0).context is Context.FREE


def test_a_pedestrian_walking_into_the_path_ahead_is_yielded_to():
    ego = _track(1, 0, 0, 3, 0)
    walking_in = _track(7, 10, -4, 0, 1.4, "pedestrian", length=0.5)
    label = _scene(ego, walking_in).label(1, 0)
    assert label.context is Context.YIELDING_PEDESTRIAN and label.other == 7
    walking_away = _track(7, 10, -4, 0, -1.4, "pedestrian", length=0.5)
    assert _scene(ego, walking_away).label(1, 0).context is Context.FREE


def test_a_car_that_takes_the_conflict_area_first_is_yielded_to():
    """The ego reaches the crossing point (0, 0) in 4 s; the crossing car in 1.5 s."""
    ego = _track(1, -20, 0, 5, 0)
    first = _track(2, 0, -15, 0, 10)
    label = _scene(ego, first).label(1, 0)
    assert label.context is Context.YIELDING_VEHICLE and label.other == 2
    assert label.time_to_arrive == pytest.approx(1.3, abs=0.3)  # within the conflict clearance before the centre line
    assert label.distance == pytest.approx(20 - 2.25, abs=0.5)  # from the ego's front to the crossing point
    later = _track(2, 0, -60, 0, 10)  # 6 s away: the ego is through first
    assert _scene(ego, later).label(1, 0).context is Context.FREE
    beyond = _track(2, 0, -15, 0, 10)
    assert Scene(pd.concat([ego, beyond]), RATE, ContextRules(critical_gap=1.0)).label(1, 0).context is Context.FREE


def test_a_stop_gets_the_context_of_when_its_driver_decided():
    """The crossing car has passed when the ego stands: the stop is still the car's."""
    t = np.arange(FRAMES) / RATE
    speed = np.clip(5 - 1.25 * t, 0, None)  # brakes to a stand at 4 s, 10 m on, 10 m before the crossing point
    x = -20 + np.cumsum(speed) / RATE
    ego = pd.DataFrame({"dataset": "inD", "recording_id": 0, "track_id": 1, "frame": np.arange(FRAMES), "agent_class": "car",
                        "x": x, "y": 0.0, "heading": 0.0, "vx": speed, "vy": 0.0, "length": 4.5, "width": 1.8})
    crossing = _track(2, 0, -35, 0, 10)  # within 2 m of the ego's path from 3.3 to 3.7 s
    tracks = pd.concat([ego, crossing], ignore_index=True)
    stand = int(np.argmax(speed < 0.05))
    stops = pd.DataFrame({"dataset": ["inD"], "recording_id": [0], "track_id": [1], "frame": [stand]})
    assert Scene(tracks, RATE).label(1, stand).context is Context.FREE
    got = stop_contexts(tracks, stops, RATE)
    assert got["context"].tolist() == [Context.YIELDING_VEHICLE.value] and got["other_id"].tolist() == [2]


def test_labels_keep_the_queries_and_add_one_column_each():
    tracks = pd.concat([_track(1, 0, 0, 10, 0), _track(2, 22, 0, 10, 0)], ignore_index=True)
    q = pd.DataFrame({"dataset": "inD", "recording_id": 0, "track_id": [1, 2], "frame": [0, 100], "step": [0, 50]})
    got = label_contexts(tracks, q, RATE)
    assert list(got.columns) == [*q.columns, "context", "other_id", "distance", "time_to_arrive"]
    assert got["context"].tolist() == ["following", "free"]
    empty = label_contexts(tracks, q.iloc[:0], RATE)
    assert len(empty) == 0 and "context" in empty.columns


MATCHING = {StopCause.LEADER.value: Context.FOLLOWING.value, StopCause.PEDESTRIAN.value: Context.YIELDING_PEDESTRIAN.value,
            StopCause.PRIORITY_VEHICLE.value: Context.YIELDING_VEHICLE.value}


def test_the_labels_agree_with_the_twins_record_of_why_vehicles_stopped():
    """Busy roundabouts (queues, ring traffic, people on the crossings): the twin's stop causes
    come from SUMO's leaders and its own conflict tests; the labels from the tracks alone."""
    found = []
    for stem, cfg, seed in (("DEU_Kackertstrasse-1", SimConfig(duration=300.0, arrivals_per_minute=8.0, pedestrians_per_minute=4.0), 3),
                            ("DEU_Thiergarten-1", SimConfig(duration=300.0, arrivals_per_minute=6.0, pedestrians_per_minute=4.0), 1)):
        sim = run_simulation(load_map(MAPS / f"{stem}.xml"), 1, "rounD", 1, cfg, seed=seed)
        st = sim.stops().stops
        st = st[st["cause"].isin(list(MATCHING))]
        stops = pd.DataFrame({"dataset": "rounD", "recording_id": 1, "track_id": st["trackId"].to_numpy(),
                              "frame": st["frame"].to_numpy(), "cause": st["cause"].to_numpy()})
        found.append(stop_contexts(to_canonical(sim.recording, "rounD"), stops, RATE))
    got = pd.concat(found, ignore_index=True)
    match = got["context"] == got["cause"].map(MATCHING)
    per_cause = match.groupby(got["cause"]).agg(["mean", "size"])
    assert (per_cause["size"] >= 8).all(), per_cause
    assert match.mean() >= 0.9, per_cause
    assert (per_cause["mean"] >= 0.8).all(), per_cause

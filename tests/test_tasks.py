"""The task filter: moving vehicles from S to E, re-timed to step 0 and downsampled."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from natproj_core.data.tasks import Region, TaskFilter, select, slices


def _track(tid, cls, x0, vx, n=50, y=0.0):
    frames = np.arange(10, 10 + n)
    return pd.DataFrame({
        "dataset": "inD", "recording_id": 1, "track_id": tid, "frame": frames, "time": frames / 25,
        "agent_class": cls, "x": x0 + vx * (frames - 10) / 25, "y": y, "vx": vx, "vy": 0.0, "speed_limit": 13.89,
    })


@pytest.fixture
def tracks():
    return pd.concat([
        _track(1, "car", 0.0, 10.0),          # kept: starts in S, ends in E
        _track(2, "car", 0.5, 0.0),           # parked in S
        _track(3, "pedestrian", 0.0, 10.0),   # not a vehicle
        _track(4, "bicycle", 0.0, 10.0),
        _track(5, "trailer", 0.0, 10.0),
        _track(6, "car", 50.0, 10.0),         # starts outside S
        _track(7, "truck_bus", 0.0, 6.0),     # ends short of E
        _track(8, "car", 0.0, 10.0, n=51),    # kept, one frame longer
    ], ignore_index=True)


def test_filter_keeps_moving_vehicles_from_start_to_end(tracks):
    task = TaskFilter(Region.from_params({"circle": {"center": [0, 0], "radius": 2}}),
                      Region.from_params({"polygon": [[15, -5], [25, -5], [25, 5], [15, 5]]}))
    out = select(tracks, task)
    assert sorted(out["track_id"].unique()) == [1, 8]
    one = out[out["track_id"] == 1]
    assert one["step"].tolist() == list(range(25)), "50 frames at rate 2"
    assert np.allclose(one["time"], one["step"] * 0.08) and one["time"].iloc[0] == 0.0
    assert np.allclose(np.diff(one["x"]), 10.0 * 0.08)


def test_no_end_set_means_anywhere(tracks):
    out = select(tracks, TaskFilter(Region.from_params({"circle": {"center": [0, 0], "radius": 2}})))
    assert sorted(out["track_id"].unique()) == [1, 7, 8]


def test_slices_are_hull_states_per_step(tracks):
    out = slices(select(tracks, TaskFilter(Region.from_params({"circle": {"center": [0, 0], "radius": 2}}))))
    assert list(out.columns) == ["step", "dataset", "recording_id", "track_id", "x", "y"]
    assert out.groupby("step").size().iloc[0] == 3 and out.groupby("step").size().iloc[-1] == 1


def test_bad_region():
    with pytest.raises(ValueError, match="circle"):
        Region.from_params({"square": 1})

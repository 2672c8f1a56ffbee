"""What a drive among replayed road users did with them, on tracks written here: crossings a
pedestrian stood on, post-encroachment times, and who had priority."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from natproj_core.projection.encounters import Replay, conflicts, crossing_check

DT = 0.08
MAPS = Path(__file__).resolve().parents[1] / "maps"
STEPS = 100


def _track(track_id: int, agent_class: str, xy: np.ndarray, v: np.ndarray, length: float = 4.5) -> pd.DataFrame:
    heading = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
    return pd.DataFrame({"track_id": track_id, "frame": 2 * np.arange(len(xy)), "agent_class": agent_class,
                         "x": xy[:, 0], "vx": v[:, 0], "y": xy[:, 1], "vy": v[:, 1], "heading": heading, "length": length})


def _replay(*tracks: pd.DataFrame) -> Replay:
    ego = _track(0, "car", np.zeros((STEPS + 1, 2)), np.zeros((STEPS + 1, 2)))
    return Replay.of(pd.concat([ego, *tracks], ignore_index=True), ego=0, start=0, rate=2, steps=STEPS, dt=DT)


def _along_x(speed: float, until: float = np.inf) -> np.ndarray:
    x = np.minimum(speed * DT * np.arange(STEPS + 1), until)
    return np.column_stack([x, np.zeros_like(x)])


def test_a_crossing_car_gives_the_time_between_the_passages():
    """The ego at 8 m/s passes x = 20 at 2.5 s; a car heading +y crosses its road there at 1.5 s."""
    t = DT * np.arange(STEPS + 1)
    car = _track(5, "car", np.column_stack([np.full(STEPS + 1, 20.0), 6.0 * (t - 1.5)]),
                 np.column_stack([np.zeros(STEPS + 1), np.full(STEPS + 1, 6.0)]))
    found = conflicts(_along_x(8.0), _replay(car), priority=lambda ego, other: True)
    assert len(found) == 1 and found[0].other == 5 and found[0].other_first and found[0].priority
    # Centres within the 2 m clearance at two times: less than the 1 s between the crossing point's passages.
    assert 0.4 <= found[0].pet <= 1.0


def test_a_leader_on_the_egos_way_is_no_conflict():
    leader = _track(6, "car", _along_x(8.0) + [6.0, 0.0], np.tile([8.0, 0.0], (STEPS + 1, 1)))
    assert conflicts(_along_x(8.0), _replay(leader), priority=lambda ego, other: True) == []


def test_a_pedestrian_standing_on_the_path_is_an_entry_only_if_the_ego_drives_over_them():
    standing = _track(7, "pedestrian", np.tile([30.0, 0.5], (STEPS + 1, 1)), np.zeros((STEPS + 1, 2)), length=0.5)
    through = crossing_check(_along_x(8.0), _replay(standing))
    assert through.pedestrians == 1 and through.entries > 0 and through.least_gap < 0
    stopped = crossing_check(_along_x(8.0, until=26.0), _replay(standing))  # stands with its front 1.75 m short
    assert stopped.pedestrians == 1 and stopped.entries == 0
    assert stopped.least_gap == pytest.approx(30.0 - 26.0 - 2.25, abs=0.01)
    too_far = crossing_check(_along_x(8.0, until=29.0), _replay(standing))  # its front 1.25 m past their place
    assert too_far.entries > 0


def test_driving_across_the_way_of_a_pedestrian_walking_in_is_counted():
    """A pedestrian walks at 1.3 m/s from y = 4 m towards the ego's path along y = 0, at x = 30:
    it reaches the path's half width at 1.9 s. At 16 m/s the ego's front passes x = 30 at 1.7 s,
    across their way before they get there; an ego standing short of their way waited."""
    t = DT * np.arange(STEPS + 1)
    walker = _track(8, "pedestrian", np.column_stack([np.full(STEPS + 1, 30.0), 4.0 - 1.3 * t]),
                    np.tile([0.0, -1.3], (STEPS + 1, 1)), length=0.5)
    assert crossing_check(_along_x(16.0), _replay(walker)).passed_ahead == 1
    waited = crossing_check(_along_x(8.0, until=25.0), _replay(walker))  # stands 2.75 m short of their way
    assert waited.passed_ahead == 0 and waited.entries == 0 and waited.pedestrians == 1


def test_the_encounters_are_the_longest_yielders_to_a_pedestrian_and_to_a_vehicle_by_turns():
    from pipelines.encounters import choose

    rows = []
    for track, (peds, cars) in {1: (0, 9), 2: (5, 8), 3: (2, 0), 4: (0, 0)}.items():
        contexts = ["yielding_pedestrian"] * peds + ["yielding_vehicle"] * cars + ["free"] * 3
        rows += [("inD", 23, track, k, 100 + k, c, True) for k, c in enumerate(contexts)]
    labels = pd.DataFrame(rows, columns=["dataset", "recording_id", "track_id", "step", "frame", "context", "held_out"])
    held = labels[labels["step"] == 0][["dataset", "recording_id", "track_id", "step"]].assign(x=0.0, vx=1.0, y=0.0, vy=0.0)
    chosen = choose(held, labels, 3)
    assert [e.track_id for e in chosen] == [2, 1, 3], "the pedestrians' longest, the vehicles' longest, then the next"
    assert chosen[0].start_frame == 100 and chosen[0].yield_steps == 13
    assert [e.track_id for e in choose(held, labels, 9)] == [2, 1, 3], "nobody who never yielded"


def test_an_encounter_is_drawn_with_the_pedestrians_near_its_path(tmp_path):
    from pipelines.encounters import Encounter, Panel, draw

    near = _track(8, "pedestrian", np.tile([30.0, 4.0], (STEPS + 1, 1)), np.zeros((STEPS + 1, 2)), length=0.5)
    far = _track(9, "pedestrian", np.tile([30.0, 40.0], (STEPS + 1, 1)), np.zeros((STEPS + 1, 2)), length=0.5)
    driven = _along_x(8.0)
    e = Encounter("inD", 1, 0, 0, np.zeros(4), 3)
    figures = {"conflicts": [], "least_pet_with_priority_s": None, "crossing_entries_while_occupied": 0,
               "passed_ahead_of_pedestrians_walking_in": 0}
    panel = Panel.of(e, driven, driven[::2], _replay(near, far), figures)
    assert len(panel.pedestrians) == 1 and panel.pedestrians[0][0] == pytest.approx([30.0, 4.0])
    assert panel.name == "inD01-0" and "0 entries while occupied" in panel.title
    draw(tmp_path / "one.png", [(str(MAPS / "DEU_AachenFrankenburg-1.xml"), [panel])])
    draw(tmp_path / "none.png", [])  # no encounters: a picture that says so
    assert all((tmp_path / f).read_bytes()[:4] == b"\x89PNG" for f in ("one.png", "none.png"))

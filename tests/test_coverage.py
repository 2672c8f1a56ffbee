"""What conditioning buys and costs: held-out humans located in the sets of the other recordings,
and the area of a yielding set past a crossing, on data written here."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from natproj_core.sets.clustering import Unimodal
from natproj_core.sets.coverage import inside, leave_one_recording_out, past_crossing, past_region, pooled
from natproj_core.sets.hulls import from_vertices
from natproj_core.sets.natset import NatSet

KEYS = ["dataset", "recording_id", "track_id", "step"]


def _recording(rec: int, yielding_lane: float, seed: int, steps: int = 10) -> pd.DataFrame:
    """Two lanes (y = 0 and y = 6) of five humans each at 0.5 m a step; those of `yielding_lane`
    yield to a pedestrian over their first five steps."""
    rng = np.random.default_rng(seed)
    rows = []
    for lane, y in enumerate((0.0, 6.0)):
        for i in range(5):
            for t in range(steps):
                context = "yielding_pedestrian" if y == yielding_lane and t < 5 else "free"
                rows.append(("inD", rec, 10 * lane + i, t, 0.5 * t + rng.normal(0, 0.2), y + rng.normal(0, 0.2), context))
    return pd.DataFrame(rows, columns=[*KEYS, "x", "y", "context"])


def test_held_out_humans_like_the_others_are_in_their_contexts_sets():
    points = pd.concat([_recording(1, 0.0, seed=1), _recording(2, 0.0, seed=2)])
    folds = leave_one_recording_out(points, Unimodal())
    assert [f.recording for f in folds] == [("inD", 1), ("inD", 2)]
    table = pooled(folds)
    assert table.loc["all", "points"] == len(points)
    assert table.loc["all", "share_all"] > 0.3  # ten humans a step: their hull leaves out another ten's outliers
    assert table.loc["all", "ratio"] >= 0.8


def test_held_out_humans_who_yield_where_nobody_did_are_outside_the_yielding_set():
    points = pd.concat([_recording(1, 0.0, seed=1), _recording(2, 6.0, seed=2)])
    table = pooled(leave_one_recording_out(points, Unimodal()))
    yielding = table.loc["yielding_pedestrian"]
    assert yielding["share_own"] < 0.2 < 0.5 < yielding["share_all"]


def test_one_recording_is_refused():
    with pytest.raises(ValueError, match="two recordings"):
        leave_one_recording_out(_recording(1, 0.0, seed=1), Unimodal())


def _square(x0: float, x1: float):
    return from_vertices(np.array([[x0, -1.0], [x1, -1.0], [x1, 1.0], [x0, 1.0]]))


def test_inside_counts_no_point_past_the_horizon():
    ns = NatSet(((_square(0, 1),), (_square(0, 1),)))
    pts = pd.DataFrame({"step": [0, 1, 2, 0], "x": [0.5, 0.5, 0.5, 1.5], "y": [0.0, 0.0, 0.0, 0.0]})
    assert inside(ns, pts).tolist() == [True, True, False, False]


def test_the_area_past_a_crossing_is_the_cut_of_each_set_by_it():
    """A pedestrian at x = 10 in the way of a driver heading +x: the region starts 1 m before
    them and reaches past the sets. The unconditioned set reaches x = 20, the yielding set
    x = 8.5 (before the region) at step 0 and x = 12 at step 1 (3 m into it)."""
    base = NatSet(((_square(0, 20),), (_square(0, 20),), (_square(0, 20),)))
    yielding = NatSet(((_square(0, 8.5),), (_square(0, 12),), (_square(0, 20),)))
    region = past_region(np.array([10.0, 0.0]), 0.0, setback=1.0, reach=50.0)
    past = past_crossing(yielding, (False, False, True), base, {0: [region], 1: [region], 2: [region]})
    assert past.steps == 2, "the step that fell back is left out"
    assert past.area_all == pytest.approx(2 * 2 * 11.0, rel=1e-6)  # x 9 .. 20, y -1 .. 1, twice
    assert past.area_yielding == pytest.approx(2 * 3.0, rel=1e-6)
    assert past.share == pytest.approx(6 / 44) and past.worst_step == pytest.approx(6 / 22)

"""Clustering strategies, the horizon rule and the naturalistic set's tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from natproj_core.sets.clustering import Hdbscan, KMeans, NotClusterable, Unimodal, make_strategy
from natproj_core.sets.natset import NatSet, build_natset


def _slices(counts, seed=0, spread=None):
    """Three lanes of points per step; counts[t] points at step t."""
    rng = np.random.default_rng(seed)
    rows = []
    for t, n in enumerate(counts):
        for i in range(n):
            lane = i % 3
            x, y = t * 1.0 + rng.normal(0, 0.5), 20.0 * lane + rng.normal(0, 0.5)
            if spread is not None and t in spread:
                x, y = rng.uniform(-500, 500, 2)
            rows.append(("inD", 1, i, t, x, y))
    return pd.DataFrame(rows, columns=["dataset", "recording_id", "track_id", "step", "x", "y"])


def test_kmeans_constant_k_and_deterministic():
    sl = _slices([30] * 10)
    a = build_natset(sl, KMeans(k=3), seed=1)
    b = build_natset(sl, KMeans(k=3), seed=1)
    assert a.natset.horizon == 10 and a.natset.horizon_reason == "the data ends"
    assert (a.steps["n_clusters"] == 3).all()
    pd.testing.assert_frame_equal(a.assignments, b.assignments)
    # The three lanes are found: each cluster holds one lane's points.
    lanes = a.assignments.assign(lane=a.assignments["track_id"] % 3)
    assert (lanes.groupby(["step", "cluster"])["lane"].nunique() == 1).all()


def test_every_point_of_a_cluster_in_its_hull():
    sl = _slices([25] * 5)
    built = build_natset(sl, KMeans(k=3))
    merged = sl.merge(built.assignments, on=["step", "dataset", "recording_id", "track_id"])
    for (t, j), g in merged.groupby(["step", "cluster"]):
        assert (built.natset.steps[t][j].violation(g[["x", "y"]].to_numpy()) <= 1e-9).all()


def test_horizon_ends_on_too_few_points():
    built = build_natset(_slices([12, 12, 12, 8, 12]), KMeans(k=3))
    assert built.natset.horizon == 3
    assert built.natset.horizon_reason == "step 3: 8 points, fewer than the 9 that kmeans needs"


def test_horizon_ends_when_hdbscan_finds_only_noise():
    built = build_natset(_slices([30, 30, 20, 30], spread={2}), Hdbscan(min_cluster_size=3, cluster_selection_epsilon=1.0))
    assert built.natset.horizon == 2
    assert "HDBSCAN labelled all 20 points noise" in built.natset.horizon_reason


def test_kmeans_infeasible_size_constraint_is_not_an_exception():
    with pytest.raises(NotClusterable, match="fewer than k \\* size_min = 12"):
        KMeans(k=4)(np.zeros((11, 2)), seed=0)

    class Unchecked(KMeans):  # let k-means-constrained itself refuse the constraint
        @property
        def min_points(self):
            return 0

    with pytest.raises(NotClusterable, match="infeasible"):
        Unchecked(k=4)(np.random.default_rng(0).normal(size=(11, 2)), 0)
    built = build_natset(_slices([30, 11]), Unchecked(k=4))
    assert built.natset.horizon == 1 and "infeasible" in built.natset.horizon_reason


def test_hdbscan_counts_invalid_points():
    sl = _slices([30] * 3)
    noisy = pd.concat([sl, pd.DataFrame({"dataset": "inD", "recording_id": 1, "track_id": 99, "step": [0, 1, 2],
                                         "x": 500.0, "y": -500.0})])
    built = build_natset(noisy, Hdbscan())
    assert (built.steps["n_invalid"] >= 1).all()
    assert (built.assignments.query("track_id == 99")["cluster"] == -1).all()


def test_table_round_trip_and_membership():
    built = build_natset(_slices([30] * 4), KMeans(k=3))
    ns = built.natset
    hs, vs = ns.halfspace_table(), ns.vertex_table()
    for back in (NatSet.from_tables(hs, vs), NatSet.from_tables(hs)):
        assert back.horizon == ns.horizon
        for t in range(ns.horizon):
            assert [round(h.area, 9) for h in back.steps[t]] == [round(h.area, 9) for h in ns.steps[t]]
    traj = np.array([[t * 1.0, 20.0] for t in range(4)])
    located = ns.locate_trajectory(traj)
    assert (located["cluster"] >= 0).all() and ns.contains_trajectory(traj)
    far = ns.locate_trajectory(traj + [0.0, 10.0])
    assert (far["cluster"] == -1).all() and (far["distance"] > 5).all()


def test_make_strategy_by_name():
    assert make_strategy("kmeans", k=5).min_points == 15
    assert isinstance(make_strategy("unimodal"), Unimodal)
    with pytest.raises(ValueError, match="unknown clustering strategy 'spectral'"):
        make_strategy("spectral")
    with pytest.raises(ValueError, match="kmeans"):
        make_strategy("kmeans", kk=3)

"""The stages on the default data, run in a scratch copy of the project."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

import schemas
from natproj_core.levelx import VEHICLE_CLASSES
from natproj_core.tableio import read_table
from pipelines import layout
from pipelines.cli import main
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    work = tmp_path_factory.mktemp("project")
    shutil.copy(ROOT / "params.yaml", work)
    shutil.copytree(ROOT / "maps", work / "maps")
    cwd = os.getcwd()
    os.chdir(work)
    try:
        for stage in ("simulate", "ingest", "select", "slice", "natset"):
            assert main(["stage", stage]) == 0
        yield work
    finally:
        os.chdir(cwd)


def test_roundabout_selection(project):
    traj = read_table(project / layout.TRAJECTORIES, schemas.TRAJECTORIES)
    rb = traj[traj["experiment"] == "roundabout"]
    ids = rb.groupby(["recording_id", "track_id"])
    assert 50 <= ids.ngroups <= 80
    assert set(rb["agent_class"]) <= VEHICLE_CLASSES and "trailer" not in set(rb["agent_class"])
    first = ids.head(1)
    assert np.hypot(first["x"] - 99.3, first["y"] + 0.3).max() <= 4.0, "all from the north arm"
    last = ids.tail(1)
    # Exits of the Kackertstrasse roundabout, by the side of the centre (115, -71) they leave on.
    angle = np.degrees(np.arctan2(last["y"] + 71.0, last["x"] - 115.0))
    exits = {int(((a + 45) % 360) // 90) for a in angle}
    assert len(exits) >= 3


def test_every_experiment_has_data_and_no_parked(project):
    traj = read_table(project / layout.TRAJECTORIES, schemas.TRAJECTORIES)
    for name, g in traj.groupby("experiment"):
        span = g.groupby("track_id").agg(dx=("x", np.ptp), dy=("y", np.ptp))
        assert (np.hypot(span.dx, span.dy) > 10).all(), name
        assert g.groupby("track_id").ngroups >= 20, name
    sl = read_table(project / layout.SLICES, schemas.SLICES)
    assert len(sl) == len(traj)


def _steps(project):
    return read_table(project / layout.NATSET / "natset_steps", schemas.NATSET_STEPS)


def _area(steps, experiment, method):
    return steps[(steps["experiment"] == experiment) & (steps["method"] == method)].set_index("step")["area"]


def test_multimodal_sets_are_much_tighter(project):
    steps = _steps(project)
    uni, k7 = _area(steps, "roundabout", "unimodal"), _area(steps, "roundabout", "kmeans7")
    common = min(len(uni), len(k7))
    middle = slice(common // 4, 3 * common // 4)
    ratio = uni.iloc[middle].sum() / k7.iloc[middle].sum()
    assert ratio >= 10.0, f"unimodal / 7-means area over the middle of the horizon: {ratio:.1f}"
    uni, k3 = _area(steps, "intersection", "unimodal"), _area(steps, "intersection", "kmeans3")
    common = min(len(uni), len(k3))
    assert k3.iloc[:common].sum() < uni.iloc[:common].sum()


def test_cluster_counts_and_invalid_points(project):
    steps = _steps(project)
    hd = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "hdbscan")]
    assert hd["n_clusters"].nunique() > 1, "HDBSCAN's k_t varies"
    assert hd["n_invalid"].sum() > 0
    km = steps[(steps["method"] == "kmeans7")]
    assert (km["n_clusters"] == 7).all()


def test_halfspaces_read_back_as_the_set(project):
    from natproj_core.natset import NatSet

    hs = read_table(project / layout.NATSET / "halfspaces", schemas.HALFSPACES)
    one = hs[(hs["experiment"] == "roundabout") & (hs["method"] == "kmeans7")]
    ns = NatSet.from_tables(one)
    steps = _steps(project)
    k7 = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "kmeans7")]
    assert ns.horizon == len(k7)
    assert np.allclose([sum(h.area for h in hulls) for hulls in ns.steps], k7["area"], rtol=1e-6)

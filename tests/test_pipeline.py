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
        for stage in ("simulate", "ingest", "select", "slice"):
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

"""Stage `slice`: per-step hull states of every experiment."""

from __future__ import annotations

import pandas as pd

import schemas
from natproj_core.tableio import read_table, write_table
from natproj_core.tasks import slices
from pipelines import layout
from pipelines.config import Params


def run(params: Params) -> None:
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    out = [slices(g).assign(experiment=name) for name, g in traj.groupby("experiment")]
    table = pd.concat(out, ignore_index=True)
    write_table(table, layout.SLICES, schemas.SLICES, ["experiment"])
    print(f"slice: {len(table)} hull states over {table['experiment'].nunique()} experiments")

"""Stage `slice`: per-step hull states of every experiment."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

import schemas
from natproj_core.data.tableio import read_table, write_table
from natproj_core.data.tasks import slices
from pipelines import layout
from pipelines.logs import lane_lines, stage_log
from pipelines.params import experiments, logs, select
from pipelines.params.base import Document, Params

HULL_STATES = (40, 120, 220)  # colour of the hull states in the viewer


def load(path: Path) -> Params:
    doc = Document.read(path)
    return Params(doc.path, select=select.read(doc), experiments=experiments.read(doc), logs=logs.read(doc))


def run(params: Params) -> None:
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    out = [slices(g).assign(experiment=name) for name, g in traj.groupby("experiment")]
    table = pd.concat(out, ignore_index=True)
    write_table(table, layout.SLICES, schemas.SLICES, ["experiment"])
    print(f"slice: {len(table)} hull states over {table['experiment'].nunique()} experiments")
    dt = params.select.dt
    for exp in params.experiments.values():
        sl = table[table["experiment"] == exp.name].sort_values("step")
        with stage_log(params, "slice", exp.name, experiment=exp.name, hull_states=len(sl)) as log:
            log.log_map(lane_lines(exp.map))
            steps = sl["step"].to_numpy()
            log.log_positions("world/slices", "/slices", steps, steps * dt, sl[["x", "y"]].to_numpy(), HULL_STATES)
            count = sl.groupby("step").size()
            log.log_series("metrics/hull_states", count.index, count.index * dt, count.to_numpy(), topic="/metrics")

"""Stage `select`: the task filter of every experiment, on its recordings (data/trajectories, the
sets' humans) and on the recordings it holds out (data/held_out: the humans the sets are measured
on and the road users the closed loop replays)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow.dataset as ds

import schemas
from natproj_core.common.errors import InputError
from natproj_core.data.tableio import Output, read_table, write_tables
from natproj_core.data.tasks import select
from pipelines import layout
from pipelines.logs import lane_lines, region_ring, stage_log
from pipelines.params import experiments, ingest, logs
from pipelines.params import select as select_section
from pipelines.params.base import Document, Params
from pipelines.params.experiments import Experiment


def load(path: Path) -> Params:
    doc = Document.read(path)
    return Params(doc.path, raw_dir=ingest.read(doc), select=select_section.read(doc),
                  experiments=experiments.read(doc), logs=logs.read(doc))


def run(params: Params) -> None:
    kept, held = {}, []
    for exp in params.experiments.values():
        kept[exp.name] = _selected(params, exp, exp.recordings, "recordings")
        if exp.held_out:
            held.append(_selected(params, exp, exp.held_out, "held_out"))
    for exp in params.experiments.values():
        traj = kept[exp.name]
        n = traj.groupby(["recording_id", "track_id"]).ngroups
        print(f"select: {exp.name}: {n} trajectories, {traj['step'].max() + 1} steps at most")
        with stage_log(params, "select", exp.name, experiment=exp.name, trajectories=n) as log:
            log.log_map(lane_lines(exp.map))
            log.log_tracks(traj, path="world/selected", topic="/tracks")
            log.log_regions({k: r for k, r in (("start_set", region_ring(exp.start_set)),
                                               ("end_set", region_ring(exp.end_set))) if r is not None})
    for traj in held:
        print(f"select: {traj['experiment'].iloc[0]}: {traj.groupby(['recording_id', 'track_id']).ngroups} trajectories "
              f"held out (recordings {sorted(traj['recording_id'].unique().tolist())})")
    empty = pd.DataFrame(columns=schemas.TRAJECTORIES.names)
    write_tables([Output(pd.concat(kept.values(), ignore_index=True), layout.TRAJECTORIES, schemas.TRAJECTORIES, ("experiment",)),
                  Output(pd.concat(held, ignore_index=True) if held else empty, layout.HELD_OUT, schemas.TRAJECTORIES,
                         ("experiment",))])


def _selected(params: Params, exp: Experiment, recordings: tuple[int, ...], key: str) -> pd.DataFrame:
    """The experiment's trajectories in these recordings (its `key` in params.yaml)."""
    where = (ds.field("dataset") == exp.dataset) & ds.field("recording_id").isin(list(recordings))
    tracks = read_table(layout.TRACKS, schemas.TRACKS, filters=where)
    if tracks.empty:  # some may be missing: a refresh brings recordings in as they come
        raise InputError(f"experiments.{exp.name}.{key}: no {exp.dataset} recording {list(recordings)} in the tracks "
                         f"(ingest.raw_dir {params.raw_dir})")
    traj = select(tracks, exp.task(params.select.rate, params.select.min_travel)).assign(experiment=exp.name)
    if traj.empty:
        raise InputError(f"experiments.{exp.name}.{key}: no vehicle of {exp.dataset} recordings {list(recordings)} "
                         "starts in the start set" + (" and ends in the end set" if exp.end_set else "")
                         + f" (and moves at least select.min_travel = {params.select.min_travel:g} m)")
    return traj

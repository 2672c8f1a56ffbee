"""Stage `context`: each experiment trajectory's interaction context at every step, from the
recordings alone (docs/interaction.md); and, where the recordings are the twin's, how the
labels of its full stops agree with its record of their causes."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pyarrow.dataset as ds

import schemas
from natproj_core.common.executor import in_order, local_pool
from natproj_core.data.context import Context, ContextRules, label_contexts, stop_contexts
from natproj_core.data.tableio import Output, json_text, read_table, write_tables
from pipelines import layout
from pipelines.logs import CONTEXT_COLOURS, lane_lines, stage_log
from pipelines.params import context, experiments, logs, select
from pipelines.params.base import FRAME_RATE, Document, Params

# The twin's stop causes and the context each should get; a stop sign's or a cautious driver's
# stop has no road user behind it.
MATCHING = {"leader": Context.FOLLOWING, "pedestrian": Context.YIELDING_PEDESTRIAN, "priority_vehicle": Context.YIELDING_VEHICLE}
RECORDING = ["dataset", "recording_id"]


def load(path: Path) -> Params:
    doc = Document.read(path)
    return Params(doc.path, select=select.read(doc), experiments=experiments.read(doc), logs=logs.read(doc),
                  context=context.read(doc))


def _tracks_of(recordings: pd.DataFrame) -> pd.DataFrame:
    """The tracks of these recordings (dataset, recording_id rows)."""
    keys = ds.field("dataset").isin(sorted(set(recordings["dataset"]))) & ds.field("recording_id").isin(
        sorted({int(r) for r in recordings["recording_id"]}))
    t = read_table(layout.TRACKS, schemas.TRACKS, filters=keys)
    return t.merge(recordings[RECORDING].drop_duplicates(), on=RECORDING)


def label_experiment(trajectories: pd.DataFrame, rate: int, rules: ContextRules) -> pd.DataFrame:
    """One experiment's trajectories (its own or those it holds out, as their `held_out` column
    says) with their context at every step (a worker's job)."""
    tracks = _tracks_of(trajectories)
    keys = [*RECORDING, "track_id"]
    first = tracks.groupby(keys)["frame"].min().rename("first").reset_index()
    q = trajectories[["experiment", *keys, "step", "held_out"]].merge(first, on=keys)
    q = q.assign(frame=q["first"] + rate * q["step"]).drop(columns="first")
    return label_contexts(tracks, q, FRAME_RATE, rules)


def stop_agreement(rules: ContextRules) -> dict:
    """The twin's full stops of the ingested recordings: per cause, how many get its context."""
    if not layout.STOPS.exists() or not any(layout.STOPS.glob("*.parquet")):
        return {}
    stops = read_table(layout.STOPS, schemas.STOPS)
    stops = stops[stops["cause"].isin(list(MATCHING))]
    if stops.empty:
        return {}
    tracks = _tracks_of(stops)
    stops = stops.merge(tracks[RECORDING].drop_duplicates(), on=RECORDING)  # the recordings ingested
    got = stop_contexts(tracks, stops, FRAME_RATE, rules)
    match = got["context"] == got["cause"].map({k: v.value for k, v in MATCHING.items()})
    out = {cause: {"stops": int(len(m)), "matching": int(m.sum()), "share": float(m.mean())} for cause, m in match.groupby(got["cause"])}
    out["all"] = {"stops": int(len(match)), "matching": int(match.sum()), "share": float(match.mean()) if len(match) else 1.0}
    return out


def run(params: Params) -> None:
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    held = read_table(layout.HELD_OUT, schemas.TRAJECTORIES)
    rate, rules = params.select.rate, params.context
    groups = [g.assign(held_out=False) for _, g in traj.groupby("experiment", sort=True)]
    groups += [g.assign(held_out=True) for _, g in held.groupby("experiment", sort=True)]
    with local_pool(len(groups) + 1) as pool:
        jobs = [pool.submit(label_experiment, g, rate, rules) for g in groups]
        agreement_job = pool.submit(stop_agreement, rules)
        labelled = list(in_order(jobs))
        agreement = agreement_job.result()
    table = pd.concat(labelled, ignore_index=True)
    report = {name: {"steps": int((~g["held_out"]).sum()), "held_out_steps": int(g["held_out"].sum()),
                     "shares": {c.value: float((g["context"] == c.value).mean()) for c in Context}}
              for name, g in table.groupby("experiment")}
    report["stops"] = agreement
    write_tables([Output(table, layout.CONTEXTS, schemas.CONTEXTS, ("experiment",))], {layout.CONTEXT_REPORT: json_text(report)})
    for name, r in report.items():
        if name != "stops":
            print(f"context: {name}: {r['steps']} steps, " + ", ".join(f"{c} {100 * s:.0f} %" for c, s in r["shares"].items()))
    if agreement:
        print("context: the twin's full stops: " + ", ".join(f"{c} {a['matching']}/{a['stops']}" for c, a in agreement.items()))
    _log(params, table, traj)


def _log(params: Params, table: pd.DataFrame, traj: pd.DataFrame) -> None:
    dt = params.select.dt
    keys = ["experiment", *RECORDING, "track_id", "step"]
    rows = table[~table["held_out"]].merge(traj[keys + ["x", "y"]], on=keys).sort_values("step")
    for exp in params.experiments.values():
        mine = rows[rows["experiment"] == exp.name]
        with stage_log(params, "context", exp.name, experiment=exp.name, steps=len(mine)) as log:
            log.log_map(lane_lines(exp.map))
            counts = pd.crosstab(mine["step"], mine["context"]).reindex(columns=[c.value for c in Context], fill_value=0)
            steps = counts.index.to_numpy()
            for c in Context:
                sel = mine[mine["context"] == c.value]
                log.log_positions(f"world/contexts/{c.value}", f"/contexts/{c.value}", sel["step"].to_numpy(),
                                  sel["step"].to_numpy() * dt, sel[["x", "y"]].to_numpy(), CONTEXT_COLOURS[c.value])
                log.log_series(f"metrics/contexts/{c.value}", steps, steps * dt, counts[c.value].to_numpy(), topic="/metrics")

"""Stage `coverage`: what the sets conditioned on the interaction context buy and cost
(docs/interaction.md, "Measured"). For every experiment that holds recordings out, each of its
recordings left out in turn, the share of its human positions inside the sets of the others
(the coverage methods, built again per fold); and for every set of the grid, the area of its
yielding-to-a-pedestrian set on and past the crossings against the unconditioned set's there."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.dataset as ds

import schemas
from natproj_core.common.executor import in_order, local_pool
from natproj_core.data.context import Context, ContextRules
from natproj_core.data.tableio import atomic_write_text, json_text, read_table
from natproj_core.sets.clustering import make_strategy
from natproj_core.sets.conditioned import UNCONDITIONED
from natproj_core.sets.coverage import leave_one_recording_out, past_crossing, past_region, pooled
from natproj_core.sets.natset import NatSet
from pipelines import layout
from pipelines.params import context, experiments, select
from pipelines.params import natset as natset_section
from pipelines.params.base import Document, Params
from pipelines.params.experiments import Experiment
from pipelines.params.natset import Method

KEYS = ["dataset", "recording_id", "track_id", "step"]
YIELDING = Context.YIELDING_PEDESTRIAN.value


def load(path: Path) -> Params:
    doc = Document.read(path)
    config, exps = natset_section.read(doc, experiments.read(doc))
    return Params(doc.path, select=select.read(doc), experiments=exps, natset=config, context=context.read(doc))


def held_out_coverage(points: pd.DataFrame, method: Method, seed: int, min_width: float) -> dict:
    """One (experiment, method) left one recording out at a time (a worker's job)."""
    folds = leave_one_recording_out(points, make_strategy(method.strategy, **method.options), seed, min_width)
    table = pooled(folds)
    return {"recordings": [f"{d} {r:02d}" for d, r in (f.recording for f in folds)],
            "contexts": {c: {"points": int(row["points"]), "share_own": round(float(row["share_own"]), 4),
                             "share_unconditioned": round(float(row["share_all"]), 4), "ratio": round(float(row["ratio"]), 4)}
                         for c, row in table.iterrows()}}


def _points(exp: Experiment, trajectories: pd.DataFrame, held: pd.DataFrame, labels: pd.DataFrame) -> pd.DataFrame:
    """The hull states of the experiment's own and held-out humans with their contexts."""
    both = pd.concat([trajectories[trajectories["experiment"] == exp.name], held[held["experiment"] == exp.name]])
    return both[[*KEYS, "x", "y"]].merge(labels[labels["experiment"] == exp.name][[*KEYS, "context"]], on=KEYS)


def crossing_regions(labels: pd.DataFrame, rules: ContextRules) -> dict[int, list]:
    """Per step, the places on and past the pedestrians the experiment's own humans yielded to."""
    mine = labels[(labels["context"] == YIELDING) & ~labels["held_out"]]
    if mine.empty:
        return {}
    where = (ds.field("dataset").isin(sorted(set(mine["dataset"])))
             & ds.field("recording_id").isin(sorted({int(r) for r in mine["recording_id"]})))
    tracks = read_table(layout.TRACKS, schemas.TRACKS, filters=where).set_index(["dataset", "recording_id", "track_id", "frame"])
    ego = tracks.loc[list(zip(mine["dataset"], mine["recording_id"], mine["track_id"], mine["frame"])), "heading"].to_numpy()
    ped = tracks.loc[list(zip(mine["dataset"], mine["recording_id"], mine["other_id"], mine["frame"])), ["x", "y"]].to_numpy()
    out: dict[int, list] = {}
    for t, p, h in zip(mine["step"], ped, np.radians(ego)):
        out.setdefault(int(t), []).append(past_region(p, float(h), rules.path_half_width, rules.crossing_ahead))
    return out


def past_crosswalks(halfspaces: pd.DataFrame, steps: pd.DataFrame, regions: dict[int, list]) -> dict:
    """One (experiment, method): its yielding-to-a-pedestrian set against the unconditioned set
    on and past the crossings."""
    def set_of(context: str) -> NatSet:
        return NatSet.from_tables(halfspaces[halfspaces["context"] == context])

    if not (halfspaces["context"] == YIELDING).any():
        return {"steps": 0}
    fallback = steps[steps["context"] == YIELDING].sort_values("step")["fallback"].to_numpy()
    past = past_crossing(set_of(YIELDING), fallback, set_of(UNCONDITIONED), regions)
    return {"steps": past.steps, "area_yielding_m2": round(past.area_yielding, 1), "area_unconditioned_m2": round(past.area_all, 1),
            "share": round(past.share, 4), "worst_step_share": round(past.worst_step, 4)}


def run(params: Params) -> None:
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    held = read_table(layout.HELD_OUT, schemas.TRAJECTORIES)
    labels = read_table(layout.CONTEXTS, schemas.CONTEXTS)
    hs = read_table(layout.NATSET / "halfspaces", schemas.HALFSPACES)
    steps = read_table(layout.NATSET / "natset_steps", schemas.NATSET_STEPS)
    cfg = params.natset
    jobs = [(exp, m) for exp in params.experiments.values() if exp.held_out for m in cfg.coverage_methods if m in exp.methods]
    with local_pool(len(jobs)) as pool:
        futures = [pool.submit(held_out_coverage, _points(exp, traj, held, labels), exp.methods[m], cfg.seed, cfg.min_width)
                   for exp, m in jobs]
        report: dict = {exp.name: {} for exp in params.experiments.values()}
        for exp in params.experiments.values():
            regions = crossing_regions(labels[labels["experiment"] == exp.name], params.context)
            for m in exp.methods:
                at = (hs["experiment"] == exp.name) & (hs["method"] == m)
                report[exp.name][m] = {"past_crosswalk": past_crosswalks(
                    hs[at], steps[(steps["experiment"] == exp.name) & (steps["method"] == m)], regions)}
        for (exp, m), coverage in zip(jobs, in_order(futures)):
            report[exp.name][m]["leave_one_recording_out"] = coverage
    atomic_write_text(layout.COVERAGE_REPORT, json_text(report))
    for name, methods in report.items():
        for m, r in methods.items():
            past, loro = r["past_crosswalk"], r.get("leave_one_recording_out")
            line = f"coverage: {name}/{m}:"
            if loro:
                c = loro["contexts"][UNCONDITIONED]
                line += (f" held-out positions in their context's set {100 * c['share_own']:.1f} %, in the unconditioned "
                         f"{100 * c['share_unconditioned']:.1f} % (ratio {c['ratio']:.3f});")
            if past["steps"]:
                line += f" past the crosswalk {100 * past['share']:.1f} % of the unconditioned area ({past['steps']} steps)"
            if loro or past["steps"]:
                print(line)

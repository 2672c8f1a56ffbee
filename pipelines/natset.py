"""Stage `natset`: the naturalistic set of every (experiment, method), the set of each interaction
context beside it (docs/interaction.md), and their per-step figures."""

from __future__ import annotations

import json
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

import schemas
from natproj_core.common.errors import InputError
from natproj_core.common.executor import in_order, local_pool
from natproj_core.data.tableio import Output, read_table, write_tables
from natproj_core.sets.clustering import make_strategy
from natproj_core.sets.conditioned import UNCONDITIONED, ConditionedSet, build_conditioned
from natproj_core.sets.natset import NatSetBuild, build_natset
from pipelines import layout
from pipelines.logs import CONTEXT_COLOURS, lane_lines, stage_log
from pipelines.params import experiments, logs, select
from pipelines.params import natset as natset_section
from pipelines.params.base import Document, Params
from pipelines.params.natset import Method

KEYS = ["experiment", "method"]
MIN_HORIZON = 2  # steps 0 and 1 at least: step 1 is the first a projection is held to


def _summary(built: NatSetBuild, seconds: float) -> dict:
    T = built.natset.horizon
    return {
        "horizon": T,
        "horizon_reason": built.natset.horizon_reason,
        "cumulative_area": round(float(built.steps["area"].sum()), 3),
        "mean_area": round(float(built.steps["area"].mean()), 3) if T else 0.0,
        "invalid_points": int(built.steps["n_invalid"].sum()),
        "seconds": round(seconds, 3),
    }


def _log_natset(log, method: str, built: NatSetBuild, slices: pd.DataFrame, dt: float) -> None:
    keys = ["step", "dataset", "recording_id", "track_id"]
    labelled = slices.merge(built.assignments, on=keys).sort_values("step")
    steps = labelled["step"].to_numpy()
    cut = np.flatnonzero(np.diff(steps)) + 1
    for xy, labels, t in zip(np.split(labelled[["x", "y"]].to_numpy(), cut), np.split(labelled["cluster"].to_numpy(), cut),
                             steps[np.concatenate([[0], cut])] if len(steps) else []):
        polygons = [h.vertices for h in built.natset.steps[t]]
        log.log_natset_step(method, int(t), t * dt, xy, labels, polygons)
    s = built.steps
    for col in ("n_clusters", "n_points", "n_invalid", "area"):
        log.log_series(f"metrics/{method}/{col}", s["step"], s["step"] * dt, s[col], topic="/metrics")


@dataclass(frozen=True)
class Built:
    """One (experiment, method): the unconditioned set, and the set of each interaction context."""

    base: NatSetBuild
    conditioned: dict[str, ConditionedSet]
    seconds: float


def _build(where: str, slices: pd.DataFrame, contexts: pd.DataFrame, spec: Method, seed: int, min_width: float) -> Built:
    """One (experiment, method) set and its conditioned sets, `where` naming it in params.yaml for an error."""
    start = time.perf_counter()
    strategy = make_strategy(spec.strategy, **spec.options)
    built = build_natset(slices, strategy, seed, min_width)
    if built.natset.horizon < MIN_HORIZON:  # no step a projection could be held to
        raise InputError(f"{where}: the set ends at step {built.natset.horizon} ({built.natset.horizon_reason}); "
                         "nothing to project into")
    conditioned = build_conditioned(slices, contexts, built.natset, min_width)
    return Built(built, conditioned, time.perf_counter() - start)


def _conditioned_tables(sets: dict[str, ConditionedSet]) -> dict[str, list[pd.DataFrame]]:
    """The conditioned sets' rows of the half-space, vertex and step tables."""
    out: dict[str, list[pd.DataFrame]] = {"halfspaces": [], "vertices": [], "natset_steps": []}
    for context, cs in sets.items():
        out["halfspaces"].append(cs.natset.halfspace_table().assign(context=context))
        out["vertices"].append(cs.natset.vertex_table().assign(context=context))
        hulls = cs.natset.steps
        out["natset_steps"].append(pd.DataFrame({
            "step": np.arange(len(hulls)), "n_clusters": [len(h) for h in hulls],
            "n_points": list(cs.points), "n_invalid": 0, "area": [sum(x.area for x in h) for h in hulls],
            "fallback": list(cs.fallback), "context": context}))
    return out


def _collect(params: Params, builds: list[Future], slices: dict[str, pd.DataFrame]) -> tuple[dict, dict]:
    """Each build's tables, summary and log, as the builds finish; `builds` holds one future per
    (experiment, method) in the order of params.yaml."""
    tables: dict[str, list[pd.DataFrame]] = {"halfspaces": [], "vertices": [], "natset_steps": [], "assignments": []}
    summary = {}
    results = in_order(builds)
    for exp in params.experiments.values():
        sl = slices[exp.name]
        with stage_log(params, "natset", exp.name, experiment=exp.name) as log:
            log.log_map(lane_lines(exp.map))
            for method in exp.methods:
                done = next(results)
                built, seconds = done.base, done.seconds
                key = {"experiment": exp.name, "method": method}
                tables["halfspaces"].append(built.natset.halfspace_table().assign(**key, context=UNCONDITIONED))
                tables["vertices"].append(built.natset.vertex_table().assign(**key, context=UNCONDITIONED))
                tables["natset_steps"].append(built.steps.assign(**key, context=UNCONDITIONED, fallback=False))
                tables["assignments"].append(built.assignments.assign(**key))
                for name, parts in _conditioned_tables(done.conditioned).items():
                    tables[name] += [part.assign(**key) for part in parts]
                summary[f"{exp.name}/{method}"] = _summary(built, seconds) | {"contexts": {
                    c: {"own_steps": cs.own_steps, "cumulative_area": round(float(sum(h.area for hs in cs.natset.steps for h in hs)), 3)}
                    for c, cs in done.conditioned.items()}}
                print(f"natset: {exp.name}/{method}: T = {built.natset.horizon} ({built.natset.horizon_reason}), "
                      f"cumulative area {summary[f'{exp.name}/{method}']['cumulative_area']:.1f} m^2, {seconds:.2f} s; "
                      + ", ".join(f"{c} {cs.own_steps} steps of its own" for c, cs in done.conditioned.items()))
                _log_natset(log, method, built, sl, params.select.dt)
                for c, cs in done.conditioned.items():
                    _log_conditioned(log, method, c, cs, params.select.dt, support=method == next(iter(exp.methods)))
    return tables, summary


def _log_conditioned(log, method: str, context: str, cs: ConditionedSet, dt: float, support: bool) -> None:
    """A conditioned set beside the unconditioned one: its hulls at the steps of its own, and
    (once per experiment, `support`) its context's support. The humans in each context are in
    the context stage's log."""
    rgb = CONTEXT_COLOURS[context]
    if support and cs.support:
        log.log_hulls(f"world/support/{context}", f"/support/{context}", None, 0.0, [h.vertices for h in cs.support], rgb)
    for t, hulls in enumerate(cs.natset.steps):
        if not cs.fallback[t]:
            log.log_hulls(f"world/natset/{method}/{context}", f"/natset/{method}/{context}", t, t * dt,
                          [h.vertices for h in hulls], rgb)


def load(path: Path) -> Params:
    doc = Document.read(path)
    config, exps = natset_section.read(doc, experiments.read(doc))
    return Params(doc.path, select=select.read(doc), experiments=exps, natset=config, logs=logs.read(doc))


def run(params: Params) -> None:
    table = read_table(layout.SLICES, schemas.SLICES)
    labels = read_table(layout.CONTEXTS, schemas.CONTEXTS)
    labels = labels[~labels["held_out"]]  # the humans held out never build a set
    slices = {name: table[table["experiment"] == name] for name in params.experiments}
    contexts = {name: labels[labels["experiment"] == name] for name in params.experiments}
    jobs = [(exp, method) for exp in params.experiments.values() for method in exp.methods]
    with local_pool(len(jobs)) as pool:  # every (experiment, method) is built on its own
        builds = [pool.submit(_build, f"natset.methods.{exp.name}.{method}", slices[exp.name], contexts[exp.name],
                              exp.methods[method], params.natset.seed, params.natset.min_width) for exp, method in jobs]
        try:
            tables, summary = _collect(params, builds, slices)
        except BaseException:
            pool.terminate_workers()  # an error says so now, not after the other builds
            raise
    write_tables([Output(pd.concat(parts, ignore_index=True), layout.NATSET / name, schemas.ALL[name], tuple(KEYS))
                  for name, parts in tables.items()],
                 texts={layout.NATSET_SUMMARY: json.dumps(summary, indent=2) + "\n"})

"""Stage `natset`: the naturalistic set of every (experiment, method) and its per-step figures."""

from __future__ import annotations

import json
import time

import pandas as pd

import schemas
from natproj_core.clustering import make_strategy
from natproj_core.natset import build_natset
from natproj_core.tableio import atomic_write_text, read_table, write_table
from pipelines import layout
from pipelines.config import Params

KEYS = ["experiment", "method"]


def run(params: Params) -> None:
    slices = read_table(layout.SLICES, schemas.SLICES)
    tables: dict[str, list[pd.DataFrame]] = {"halfspaces": [], "vertices": [], "natset_steps": [], "assignments": []}
    summary = {}
    for exp in params.experiments.values():
        sl = slices[slices["experiment"] == exp.name]
        for method, spec in exp.methods.items():
            start = time.perf_counter()
            built = build_natset(sl, make_strategy(spec.strategy, **spec.options), params.natset_seed, params.min_width)
            seconds = time.perf_counter() - start
            key = {"experiment": exp.name, "method": method}
            tables["halfspaces"].append(built.natset.halfspace_table().assign(**key))
            tables["vertices"].append(built.natset.vertex_table().assign(**key))
            tables["natset_steps"].append(built.steps.assign(**key))
            tables["assignments"].append(built.assignments.assign(**key))
            T = built.natset.horizon
            summary[f"{exp.name}/{method}"] = {
                "horizon": T,
                "horizon_reason": built.natset.horizon_reason,
                "cumulative_area": round(float(built.steps["area"].sum()), 3),
                "mean_area": round(float(built.steps["area"].mean()), 3) if T else 0.0,
                "invalid_points": int(built.steps["n_invalid"].sum()),
                "seconds": round(seconds, 3),
            }
            print(f"natset: {exp.name}/{method}: T = {T} ({built.natset.horizon_reason}), "
                  f"cumulative area {summary[f'{exp.name}/{method}']['cumulative_area']:.1f} m^2, {seconds:.2f} s")
    for name, parts in tables.items():
        write_table(pd.concat(parts, ignore_index=True), layout.NATSET / name, schemas.ALL[name], KEYS)
    atomic_write_text(layout.NATSET_SUMMARY, json.dumps(summary, indent=2) + "\n")

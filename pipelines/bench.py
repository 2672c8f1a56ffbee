"""`natproj bench`: the paper's runtime table on the roundabout, engine beside the paper formulation.

Solves run one at a time (one solver thread each, nothing else on the other core), so the ratios
in one run compare like with like.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import asdict

import numpy as np

import schemas
from natproj_core.benchmark import run_side_by_side, scaling, sequence_qp_floor
from natproj_core.solve import project
from natproj_core.tableio import atomic_write_text, read_table
from pipelines import layout
from pipelines.config import Params
from pipelines.project import experiment_cells

EXPERIMENT = "roundabout"


def _fmt_time(seconds: float, status: str, limit: float) -> str:
    return f">= {limit:.0f}" if status == "time_limit" else f"{seconds:.3f}"


def run_bench(params: Params, baseline_limit: float = 60.0, frame_skips: tuple[int, ...] | None = None,
              baseline: bool = True, with_scaling: bool = True) -> dict:
    cfg = params.project
    exp = params.experiments[EXPERIMENT]
    hs = read_table(layout.NATSET / "halfspaces", schemas.HALFSPACES)
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    cells = experiment_cells(exp, params, hs[hs["experiment"] == EXPERIMENT], traj[traj["experiment"] == EXPERIMENT])
    if frame_skips:
        cells = [c for c in cells if c.frame_skip in frame_skips]
    rows, floors = [], {}
    start = time.perf_counter()
    for i, cell in enumerate(cells):
        got = run_side_by_side(cell.problem, cell.key, baseline_limit, cfg.time_limit, cfg.gap, baseline)
        rows += got
        engine = got[0]
        if engine.status == "optimal":
            seq = project(cell.problem, "engine", cfg.time_limit, cfg.gap).hulls
            floors[(cell.method, cell.frame_skip, cell.reference)] = sequence_qp_floor(cell.problem, seq)
        print(f"bench: {i + 1}/{len(cells)} {cell.method} fs{cell.frame_skip} {cell.reference}: "
              + ", ".join(f"{r.formulation} {r.status} {r.seconds:.2f} s" for r in got), flush=True)
    result = {
        "experiment": EXPERIMENT, "baseline_time_limit": baseline_limit, "engine_time_limit": cfg.time_limit,
        "gap": cfg.gap, "wall_seconds": round(time.perf_counter() - start, 1),
        "rows": [asdict(r) for r in rows],
        "sequence_qp_floor": {f"{m}/fs{fs}/{r}": s for (m, fs, r), s in floors.items()},
    }
    eng = [r for r in rows if r.formulation == "engine"]
    fs1 = [r.seconds for r in eng if r.frame_skip == 1]
    result["engine"] = {
        "cells": len(eng), "total_seconds": round(sum(r.seconds for r in eng), 3),
        "all_within_gap": all(r.status == "optimal" and r.gap <= cfg.gap for r in eng),
        "max_gap": max((r.gap for r in eng), default=None),
        "fs1_median_seconds": statistics.median(fs1) if fs1 else None,
        "fs1_max_seconds": max(fs1) if fs1 else None,
    }
    if with_scaling:
        result["scaling"] = scaling(time_limit=cfg.time_limit, gap=cfg.gap)
    return result


def markdown(result: dict) -> str:
    limit = result["baseline_time_limit"]
    by_cell: dict[tuple, dict] = {}
    for r in result["rows"]:
        by_cell.setdefault((r["method"], r["frame_skip"], r["reference"]), {})[r["formulation"]] = r
    lines = [
        f"# Projection runtimes: {result['experiment']}",
        "",
        f"Engine beside the paper formulation (CVXPY + SCIP, one thread, time limit {limit:.0f} s), same instances, "
        f"same run; relative gap target {result['gap']:g}. Floor: one fixed-hull-sequence QP of the instance.",
        "",
        "| method | frame skip | reference | engine [s] | status | gap | nodes | objective | lower bound | paper [s] | paper status | paper gap | ratio | floor [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (m, fs, ref), f in sorted(by_cell.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
        e, p = f["engine"], f.get("paper")
        floor = result["sequence_qp_floor"].get(f"{m}/fs{fs}/{ref}")
        ratio = "-"
        if p is not None:
            ratio = (">= " if p["status"] == "time_limit" else "") + f"{p['seconds'] / max(e['seconds'], 1e-9):.0f}x"
        lines.append(
            f"| {m} | {fs} | {ref} | {e['seconds']:.3f} | {e['status']} | {e['gap']:.1e} | {e['nodes']} | "
            f"{e['objective']:.2f} | {e['lower_bound']:.2f} | "
            + (f"{_fmt_time(p['seconds'], p['status'], limit)} | {p['status']} | {p['gap']:.1e} | " if p else "- | - | - | ")
            + f"{ratio} | {'-' if floor is None else f'{floor:.4f}'} |")
    e = result["engine"]
    lines += ["", f"Engine: {e['cells']} cells in {e['total_seconds']:.1f} s; every cell within the gap: "
              f"{e['all_within_gap']}; frame skip 1 median {e['fs1_median_seconds']} s, worst {e['fs1_max_seconds']} s."]
    if "scaling" in result:
        s = result["scaling"]
        lines += ["", "## Scaling (synthetic fanning lanes)", "", "| steps | clusters | engine [s] | status | nodes |",
                  "|---|---|---|---|---|"]
        for r in s["horizon"] + s["clusters"]:
            lines.append(f"| {r['steps']} | {r['clusters']} | {r['seconds']:.3f} | {r['status']} | {r['nodes']} |")
        if "horizon_exponent" in s:
            lines += ["", f"Engine time grows as steps^{s['horizon_exponent']:.2f} over the horizon table."]
    return "\n".join(lines) + "\n"


def write(result: dict) -> None:
    layout.REPORTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(layout.BENCH_JSON, json.dumps(_json_ready(result), indent=1) + "\n")
    atomic_write_text(layout.BENCH_MD, markdown(result))


def run(params: Params) -> None:
    result = run_bench(params)
    write(result)
    print(markdown(result))


def _json_ready(v):
    """Non-finite numbers (no bound, no objective) as null, so the file is strict JSON."""
    if isinstance(v, dict):
        return {k: _json_ready(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_json_ready(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v

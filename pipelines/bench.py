"""`natproj bench`: the paper's runtime table on the roundabout: the engine, SCIP hosting the
engine, and the paper formulation side by side; and the same cells again with the road's rules
(the engine and SCIP), beside their rule-free twins.

Solves run one at a time (one solver thread each, nothing else on the other core), so the ratios
in one run compare like with like.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import asdict

import schemas
from natproj_core.common.errors import InputError
from natproj_core.data.tableio import atomic_write_text, json_text, read_table
from natproj_core.projection import defaults
from natproj_core.projection.benchmark import BenchRow, exponent, run_side_by_side, scip_checks, sequence_qp_floor
from natproj_core.projection.corpus import Instance, hard_instances
from natproj_core.projection.problem import ProjectionProblem
from natproj_core.projection.references import feasible_start, offset_reference
from natproj_core.projection.solve import project
from natproj_core.projection.status import Status
from natproj_core.sets.clustering import KMeans
from natproj_core.sets.conditioned import unconditioned
from natproj_core.sets.natset import build_natset
from pipelines import layout
from pipelines.params.base import Params
from natproj_core.projection.rules import RuleSet
from pipelines.project import experiment_cells, make_reference

EXPERIMENT = "roundabout"
STOP_EXPERIMENT = "stop_sign"  # its cells join the rules table, if params.yaml has it


def _fmt_time(seconds: float, status: str, limit: float) -> str:
    return f">= {limit:.0f}" if status == Status.TIME_LIMIT else f"{seconds:.3f}"


def run_bench(params: Params, baseline_limit: float = defaults.BENCH_BASELINE_TIME_LIMIT,
              frame_skips: tuple[int, ...] | None = None, baseline: bool = True, with_scaling: bool = True,
              repeats: int = defaults.BENCH_REPEATS, with_corpus: bool = True) -> dict:
    cfg = params.project
    exp = params.experiments[EXPERIMENT]
    hs = unconditioned(read_table(layout.NATSET / "halfspaces", schemas.HALFSPACES))
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    cells = experiment_cells(exp, params, hs[hs["experiment"] == EXPERIMENT], traj[traj["experiment"] == EXPERIMENT],
                             rule_sets=tuple(RuleSet))
    if frame_skips:
        cells = [c for c in cells if c.frame_skip in frame_skips]
    if STOP_EXPERIMENT in params.experiments:
        stop = params.experiments[STOP_EXPERIMENT]
        cells += experiment_cells(stop, params, hs[hs["experiment"] == STOP_EXPERIMENT],
                                  traj[traj["experiment"] == STOP_EXPERIMENT], rule_sets=tuple(RuleSet))
    rows, floors = [], {}
    start = time.perf_counter()
    for i, cell in enumerate(cells):
        # The paper formulation on the rule-free cells only: its times are the paper's table.
        results = run_side_by_side(cell.problem, baseline_limit, cfg.time_limit, cfg.gap,
                                   baseline and cell.rules == RuleSet.NONE and cell.experiment == EXPERIMENT, repeats)
        got = [BenchRow.of(cell.key, f, r) for f, r in results.items()]
        rows += got
        if results["engine"].status is Status.OPTIMAL:
            floors[got[0].cell] = sequence_qp_floor(cell.problem, results["engine"].hulls)
        print(f"bench: {i + 1}/{len(cells)} {cell.experiment} {cell.method} fs{cell.frame_skip} {cell.reference} rules {cell.rules}: "
              + ", ".join(f"{r.formulation} {r.status} {r.seconds:.2f} s" for r in got), flush=True)
    result = {
        "experiment": EXPERIMENT, "baseline_time_limit": baseline_limit, "engine_time_limit": cfg.time_limit,
        "gap": cfg.gap, "repeats": repeats, "wall_seconds": round(time.perf_counter() - start, 1),
        "rows": [asdict(r) for r in rows],
        "sequence_qp_floor": {_floor_key(*cell): s for cell, s in floors.items()},
    }
    paper_grid = [r for r in rows if r.rules == RuleSet.NONE and r.experiment == EXPERIMENT]
    for formulation in ("engine", "scip"):
        result[formulation] = _totals([r for r in paper_grid if r.formulation == formulation], cfg.gap)
    engine = {r.cell: r for r in rows if r.formulation == "engine"}
    checks = [scip_checks(engine[r.cell], r, cfg.gap) for r in paper_grid if r.formulation == "scip"]
    result["scip"]["cells_meeting"] = {k: sum(c[k] for c in checks) for k in (checks[0] if checks else {})}
    result["rules"] = _rules_summary(rows, cfg.gap)
    if with_scaling:
        result["scaling"] = scaling(params, cells, traj[traj["experiment"] == EXPERIMENT])
    if with_corpus:
        result["corpus"] = corpus(params, repeats)
    return result


# What the corpus holds `scip` and the engine to (issue 27): floors per instance, scip beside the
# engine, and SCIP's own time per node where the tree is more than a few nodes.
CORPUS_FLOORS = {"engine": 100, "scip": 125}
CORPUS_SCIP_RATIO, CORPUS_SCIP_SLACK = 1.25, 0.03  # s: scip <= max(ratio x engine, engine + slack)
CORPUS_OWN_MS_PER_NODE = 0.5


def corpus(params: Params, repeats: int, instances: list[Instance] | None = None) -> dict:
    """The engine and `scip` on the fixed corpus of hard instances (`natproj_core.projection.corpus`,
    unless `instances` are given): the same instances whatever the twin's data, so that speed
    compares across its changes."""
    cfg = params.project
    rows = []
    if instances is None:
        instances = hard_instances(cfg.dt, cfg.gamma, min_width=params.natset.min_width)
    for i, inst in enumerate(instances):
        got = run_side_by_side(inst.problem, 0.0, cfg.time_limit, cfg.gap, baseline=False, repeats=repeats)
        e, s = got["engine"], got["scip"]
        floor = sequence_qp_floor(inst.problem, e.hulls) if e.status is Status.OPTIMAL else None
        own = s.stats.get("scip_own_seconds")
        rows.append({"instance": inst.name, "clusters": inst.clusters, "steps": inst.steps, "reference": inst.reference,
                     "engine": {"status": e.status, "seconds": e.solve_seconds, "nodes": e.nodes, "objective": e.objective, "gap": e.gap},
                     "scip": {"status": s.status, "seconds": s.solve_seconds, "nodes": s.nodes, "objective": s.objective, "gap": s.gap,
                              "model_seconds": s.stats.get("model_seconds"), "scip_own_seconds": own},
                     "floor_seconds": floor})
        print(f"bench: corpus {i + 1}/{len(instances)} {inst.name}: engine {e.status} {e.solve_seconds:.2f} s, "
              f"scip {s.status} {s.solve_seconds:.2f} s", flush=True)
    return {"rows": rows, "summary": _corpus_summary(rows, cfg.gap)}


def _corpus_summary(rows: list[dict], gap: float) -> dict:
    floors = {f: [r[f]["seconds"] / r["floor_seconds"] for r in rows if r["floor_seconds"]] for f in CORPUS_FLOORS}
    per_node = [1e3 * r["scip"]["scip_own_seconds"] / r["scip"]["nodes"] for r in rows
                if r["scip"]["scip_own_seconds"] is not None and r["scip"]["nodes"] > MANY_NODES]
    return {
        "instances": len(rows),
        "all_within_gap": all(r[f]["status"] == Status.OPTIMAL and r[f]["gap"] <= gap for r in rows for f in CORPUS_FLOORS),
        "max_floors": {f: max(v, default=None) for f, v in floors.items()},
        "within_floors": {f: sum(x <= CORPUS_FLOORS[f] for x in v) for f, v in floors.items()},
        "scip_within_time": sum(r["scip"]["seconds"] <= max(CORPUS_SCIP_RATIO * r["engine"]["seconds"],
                                                             r["engine"]["seconds"] + CORPUS_SCIP_SLACK) for r in rows),
        "scip_own_ms_per_node_max": max(per_node, default=None),
        "many_node_instances": len(per_node),
    }


def _floor_key(experiment: str, method: str, frame_skip: int, reference: str, rules: str) -> str:
    return (("" if experiment == EXPERIMENT else f"{experiment}/") + f"{method}/fs{frame_skip}/{reference}"
            + ("" if rules == RuleSet.NONE else f"/{rules}"))


# What a cell with the road's rules may cost beside the same cell without them (issue 25).
RULES_TIME_RATIO = 2.0


def _rules_summary(rows: list[BenchRow], gap: float) -> dict:
    """Each ruled cell's time beside its rule-free twin's (engine and scip), and scip beside the
    engine on the ruled cells."""
    by = {(r.formulation, r.cell): r for r in rows}
    ratios: dict[str, list[float]] = {"engine": [], "scip": []}
    checks = []
    for (formulation, cell), r in by.items():
        if cell[4] == RuleSet.NONE or formulation not in ratios:
            continue
        free = by[(formulation, cell[:4] + (RuleSet.NONE.value,))]
        ratios[formulation].append(r.seconds / max(free.seconds, 1e-9))
        if formulation == "scip":
            checks.append(scip_checks(by[("engine", cell)], r, gap))
    ruled = [r for r in rows if r.rules != RuleSet.NONE]
    return {
        "cells": len(ratios["engine"]),
        "all_within_gap": all(r.status is Status.OPTIMAL and r.gap <= gap for r in ruled),
        "time_ratio_target": RULES_TIME_RATIO,
        **{f"{f}_time_ratio_max": max(v, default=None) for f, v in ratios.items()},
        **{f"{f}_time_ratio_median": statistics.median(v) if v else None for f, v in ratios.items()},
        **{f"{f}_cells_within_target": sum(x <= RULES_TIME_RATIO for x in v) for f, v in ratios.items()},
        "scip_cells_meeting": {k: sum(c[k] for c in checks) for k in (checks[0] if checks else {})},
    }


# The cells whose SCIP time per node is told apart: below this, the fixed cost of a solve dominates.
MANY_NODES = 20


def _totals(rows: list[BenchRow], gap: float) -> dict:
    fs1 = [r.seconds for r in rows if r.frame_skip == 1]
    model = [r.model_seconds for r in rows if r.model_seconds is not None]
    per_node = [r.scip_own_seconds / r.nodes for r in rows if r.scip_own_seconds is not None and r.nodes > MANY_NODES]
    return {
        "cells": len(rows), "total_seconds": round(sum(r.seconds for r in rows), 3),
        "all_within_gap": all(r.status is Status.OPTIMAL and r.gap <= gap for r in rows),
        "max_gap": max((r.gap for r in rows), default=None),
        "fs1_median_seconds": statistics.median(fs1) if fs1 else None,
        "fs1_max_seconds": max(fs1) if fs1 else None,
        "nodes": sum(r.nodes for r in rows),
        "model_seconds_median": statistics.median(model) if model else None,
        "model_seconds_max": max(model, default=None),
        "scip_own_seconds": round(sum(r.scip_own_seconds for r in rows if r.scip_own_seconds is not None), 3) if model else None,
        "many_node_cells": len(per_node),
        "scip_own_ms_per_node_median": 1e3 * statistics.median(per_node) if per_node else None,
        "scip_own_ms_per_node_max": 1e3 * max(per_node) if per_node else None,
    }


HORIZONS = (50, 100, 150, 200, 300, 400)
CLUSTERS = (1, 3, 5, 7, 9, 11, 13)
HORIZON_SET = "kmeans7"  # the grid's hardest set
HUMAN_OFFSET = 2.0  # m to the left of the recorded human: a plausible planner path, not a human one


def scaling(params: Params, cells, traj) -> dict:
    """Engine time against the horizon (7-means set, frame skip 1) and against the number of
    k-means clusters (150 steps, frame skip 4), on the roundabout data.

    Two references for the horizon: the longest recorded human trajectory moved sideways, which
    stays with the traffic for as long as it is recorded, and the grid's `left` reference, whose
    route ends after about 150 steps and which then drives straight on, away from every human.
    """
    cfg, exp = params.project, params.experiments[EXPERIMENT]
    base = next((c for c in cells if c.method == HORIZON_SET and c.reference == "left"), None)
    if base is None:
        raise InputError(f"the benchmark's horizon table needs the {HORIZON_SET!r} set of {EXPERIMENT!r} "
                         "(params.yaml natset.methods) and its 'left' reference")
    natset, dyn = base.problem.natset, base.problem.dynamics
    longest = traj.groupby(["recording_id", "track_id"]).size().idxmax()
    human = traj.set_index(["recording_id", "track_id"]).loc[longest].sort_values("step")
    human_ref = offset_reference(human[["x", "vx", "y", "vy"]].to_numpy(), HUMAN_OFFSET)
    human_ref[0] = feasible_start(human_ref[0], [natset.steps[1]], cfg.dt)
    references = {
        f"human +{HUMAN_OFFSET:g} m": lambda n: human_ref[:n + 1] if n < len(human_ref) else None,
        "left": lambda n: make_reference(exp.references["left"], base.problem.reference[0], n, cfg.dt),
    }
    out: dict = {"horizon": [], "clusters": [], "horizon_exponent": {}}
    for name, reference in references.items():
        for n in HORIZONS:
            ref = reference(n)
            if ref is None:
                continue
            p = ProjectionProblem(ref, natset, frame_skip=1, gamma=cfg.gamma, dynamics=dyn)
            r = project(p, "engine", cfg.time_limit, cfg.gap)
            out["horizon"].append({"steps": n, "reference": name, "clusters": HORIZON_SET, "frame_skip": 1,
                                   "enforced": len(p.enforced), "seconds": r.solve_seconds, "status": r.status,
                                   "gap": r.gap, "nodes": r.nodes, "objective": r.objective})
        solved = [r for r in out["horizon"] if r["reference"] == name and r["status"] == Status.OPTIMAL]
        if len(solved) >= 2:
            out["horizon_exponent"][name] = exponent([r["steps"] for r in solved], [r["seconds"] for r in solved])
    slices = read_table(layout.SLICES, schemas.SLICES)
    slices = slices[slices["experiment"] == EXPERIMENT]
    for k in CLUSTERS:
        kset = build_natset(slices, KMeans(k=k), params.natset.seed, params.natset.min_width).natset
        p = ProjectionProblem(base.problem.reference, kset, frame_skip=4, gamma=cfg.gamma, dynamics=dyn)
        r = project(p, "engine", cfg.time_limit, cfg.gap)
        out["clusters"].append({"steps": p.n_steps, "reference": "left", "clusters": k, "frame_skip": 4,
                                "enforced": len(p.enforced), "seconds": r.solve_seconds, "status": r.status,
                                "gap": r.gap, "nodes": r.nodes, "objective": r.objective})
    return out


def markdown(result: dict) -> str:
    limit = result["baseline_time_limit"]
    by_cell: dict[tuple, dict] = {}
    for r in result["rows"]:
        if r["rules"] == RuleSet.NONE and r["experiment"] == result["experiment"]:
            by_cell.setdefault((r["method"], r["frame_skip"], r["reference"]), {})[r["formulation"]] = r
    lines = [
        f"# Projection runtimes: {result['experiment']}",
        "",
        "The engine (its own search), `scip` (SCIP's branch-and-bound hosting the engine's plugins) and the "
        f"paper formulation (CVXPY + SCIP, one thread, time limit {limit:.0f} s), same instances, same run; "
        f"relative gap target {result['gap']:g}. Engine and scip times: the fastest of "
        f"{result.get('repeats', 1)} alternating runs of each. Floor: one fixed-hull-sequence QP of the instance.",
        "",
        "| method | frame skip | reference | engine [s] | nodes | scip [s] | nodes | scip / engine | scip status | "
        "scip gap | objective | lower bound | paper [s] | paper status | paper gap | paper / engine | floor [s] | "
        "engine / floor | scip model [ms] | SCIP own [ms / node] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (m, fs, ref), f in sorted(by_cell.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
        e, s, p = f["engine"], f.get("scip"), f.get("paper")
        floor = result["sequence_qp_floor"].get(f"{m}/fs{fs}/{ref}")
        ratio = "-"
        if p is not None:
            ratio = (">= " if p["status"] == Status.TIME_LIMIT else "") + f"{p['seconds'] / max(e['seconds'], 1e-9):.0f}x"
        floors = "-" if floor is None else f"{e['seconds'] / floor:.0f}"
        hosted = (f"{s['seconds']:.3f} | {s['nodes']} | {s['seconds'] / max(e['seconds'], 1e-9):.2f} | {s['status']} | "
                  f"{s['gap']:.1e} | " if s else "- | - | - | - | - | ")
        lines.append(
            f"| {m} | {fs} | {ref} | {e['seconds']:.3f} | {e['nodes']} | {hosted}"
            f"{e['objective']:.2f} | {e['lower_bound']:.2f} | "
            + (f"{_fmt_time(p['seconds'], p['status'], limit)} | {p['status']} | {p['gap']:.1e} | " if p else "- | - | - | ")
            + f"{ratio} | {'-' if floor is None else f'{floor:.4f}'} | {floors} | {_scip_split(s)} |")
    for name in ("engine", "scip"):
        e = result[name]
        fs1 = (f"frame skip 1 median {e['fs1_median_seconds']:.3f} s, worst {e['fs1_max_seconds']:.3f} s"
               if e["fs1_median_seconds"] is not None else "no frame skip 1 cells")
        lines += ["", f"{name}: {e['cells']} cells in {e['total_seconds']:.1f} s, {e['nodes']} nodes; every cell within "
                  f"the gap: {e['all_within_gap']}; {fs1}."]
    sc = result["scip"]
    if sc.get("model_seconds_median") is not None:
        per_node = (f"median {sc['scip_own_ms_per_node_median']:.2f} ms, worst {sc['scip_own_ms_per_node_max']:.2f} ms"
                    if sc["many_node_cells"] else "none")
        lines += ["", f"scip's own time: model build median {1e3 * sc['model_seconds_median']:.1f} ms (worst "
                  f"{1e3 * sc['model_seconds_max']:.1f} ms); SCIP's solve less the plugins {sc['scip_own_seconds']:.2f} s in "
                  f"all; per node on the {sc['many_node_cells']} cells with more than {MANY_NODES} nodes: {per_node}."]
    meeting = result["scip"].get("cells_meeting", {})
    if meeting:
        n = result["scip"]["cells"]
        lines += ["", "scip beside engine, cells meeting each target: "
                  f"optimal within the gap {meeting['optimal']}/{n}; time <= max(1.5 x engine, engine + 0.1 s) "
                  f"{meeting['time']}/{n}; nodes <= 1.5 x engine {meeting['nodes']}/{n}; objective within 1e-4 "
                  f"{meeting['objective']}/{n}."]
    lines += _rules_markdown(result)
    lines += _corpus_markdown(result.get("corpus"))
    if "scaling" in result:
        s = result["scaling"]
        lines += ["", "## Scaling (roundabout data)", "",
                  "| reference | steps | clusters | frame skip | enforced steps | engine [s] | status | gap | nodes | objective |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in s["horizon"] + s["clusters"]:
            lines.append(f"| {r['reference']} | {r['steps']} | {r['clusters']} | {r['frame_skip']} | {r['enforced']} | "
                         f"{r['seconds']:.3f} | {r['status']} | {r['gap']:.1e} | {r['nodes']} | {r['objective']:.1f} |")
        for name, slope in s["horizon_exponent"].items():
            rows = [r for r in s["horizon"] if r["reference"] == name]
            unsolved = sum(r["status"] != Status.OPTIMAL for r in rows)
            lines += ["", f"Reference {name}: engine time grows as steps^{slope:.2f} over the solved rows of the "
                      f"horizon table; {unsolved} of its {len(rows)} rows hit the time limit."]
    return "\n".join(lines) + "\n"


def _corpus_markdown(corpus: dict | None) -> list[str]:
    if not corpus:
        return []
    lines = ["", "## Hard-instance corpus", "",
             "Synthetic humans whose routes part (`natproj_core.projection.corpus`): k-means sets at frame skip 1, "
             "the same instances whatever the twin's data. Fastest of the same repeats.", "",
             "| instance | engine [s] | nodes | scip [s] | nodes | scip / engine | floor [s] | engine / floor | "
             "scip / floor | scip model [ms] | SCIP own [ms / node] | status |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in corpus["rows"]:
        e, s, floor = r["engine"], r["scip"], r["floor_seconds"]
        lines.append(f"| {r['instance']} | {e['seconds']:.3f} | {e['nodes']} | {s['seconds']:.3f} | {s['nodes']} | "
                     f"{s['seconds'] / max(e['seconds'], 1e-9):.2f} | {'-' if not floor else f'{floor:.4f}'} | "
                     f"{_in_floors(e['seconds'], floor)} | {_in_floors(s['seconds'], floor)} | {_scip_split(s)} | "
                     f"{e['status']}, {s['status']} |")
    m = corpus["summary"]
    n = m["instances"]
    worst = m["scip_own_ms_per_node_max"]
    most = {f: "-" if v is None else f"{v:.0f}" for f, v in m["max_floors"].items()}
    lines += ["", f"Corpus: {n} instances, every one within the gap: {m['all_within_gap']}; most floors engine "
              f"{most['engine']}, scip {most['scip']}; within {CORPUS_FLOORS['engine']} "
              f"floors (engine) {m['within_floors']['engine']}/{n}, within {CORPUS_FLOORS['scip']} (scip) "
              f"{m['within_floors']['scip']}/{n}; scip within max({CORPUS_SCIP_RATIO:g} x engine, engine + "
              f"{CORPUS_SCIP_SLACK:g} s) {m['scip_within_time']}/{n}; SCIP's own time per node, worst of the "
              f"{m['many_node_instances']} with more than {MANY_NODES} nodes: "
              + ("-" if worst is None else f"{worst:.2f} ms") + f" (target {CORPUS_OWN_MS_PER_NODE:g})."]
    return lines


def _in_floors(seconds: float, floor: float | None) -> str:
    return "-" if not floor else f"{seconds / floor:.0f}"


def _scip_split(row: dict | None) -> str:
    """scip's model build and its own time per node (SCIP's solve less the plugins'), in ms."""
    if row is None or row.get("model_seconds") is None:
        return "- | -"
    own = row["scip_own_seconds"] / max(row["nodes"], 1)
    return f"{1e3 * row['model_seconds']:.1f} | {1e3 * own:.2f}"


def _rules_markdown(result: dict) -> list[str]:
    by = {(r["formulation"], r["experiment"], r["method"], r["frame_skip"], r["reference"], r["rules"]): r
          for r in result["rows"]}
    ruled = sorted({k[1:] for k in by if k[5] != RuleSet.NONE})
    if not ruled:
        return []
    lines = ["", "## With the road's rules", "",
             "The same cells keeping the map's speed limits and stop lines (`project.rules: road`), beside the "
             "rule-free cell: times in seconds, fastest of the same repeats.", "",
             "| experiment | method | frame skip | reference | rules | engine [s] | / no rules | scip [s] | / no rules | "
             "scip / engine | status | objective | objective without rules |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for cell in ruled:
        e, s = by[("engine", *cell)], by[("scip", *cell)]
        free = (*cell[:4], RuleSet.NONE.value)
        e0, s0 = by[("engine", *free)], by[("scip", *free)]
        lines.append(f"| {' | '.join(map(str, cell))} | {e['seconds']:.3f} | "
                     f"{e['seconds'] / max(e0['seconds'], 1e-9):.2f} | {s['seconds']:.3f} | "
                     f"{s['seconds'] / max(s0['seconds'], 1e-9):.2f} | {s['seconds'] / max(e['seconds'], 1e-9):.2f} | "
                     f"{e['status']} | {e['objective']:.2f} | {e0['objective']:.2f} |")
    r = result["rules"]
    n = r["cells"]
    meeting = r["scip_cells_meeting"]
    lines += ["", f"With rules: {n} cells, every one within the gap: {r['all_within_gap']}; time beside the rule-free "
              f"cell, engine median {r['engine_time_ratio_median']:.2f} (worst {r['engine_time_ratio_max']:.2f}), "
              f"scip median {r['scip_time_ratio_median']:.2f} (worst {r['scip_time_ratio_max']:.2f}); cells within "
              f"{r['time_ratio_target']:g} x: engine {r['engine_cells_within_target']}/{n}, scip "
              f"{r['scip_cells_within_target']}/{n}; scip beside engine: time {meeting.get('time', 0)}/{n}, "
              f"objective {meeting.get('objective', 0)}/{n}."]
    return lines


def write(result: dict) -> None:
    layout.REPORTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(layout.BENCH_JSON, json_text(result))
    atomic_write_text(layout.BENCH_MD, markdown(result))

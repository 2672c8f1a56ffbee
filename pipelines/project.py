"""Stage `project` and the one-off `natproj project`: projections into naturalistic sets."""

from __future__ import annotations

import json
import math
import time
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

import schemas
from natproj_core.common.errors import InputError
from natproj_core.common.executor import make_executor
from natproj_core.data.lanelet import load_map
from natproj_core.data.tableio import Output, TableError, check_output, conform, read_table, write_table, write_tables
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.grid import Cell, HumanPaths, solve_cell, trajectory_table
from natproj_core.projection.problem import ProjectionProblem, ProjectionResult
from natproj_core.projection.references import feasible_start, polyline_reference, straight_reference
from natproj_core.projection.rules import RuleSet, SetRules, StopLine
from natproj_core.rules.monitor import Monitor, Trajectory
from natproj_core.rules.road_rules import read_rules
from natproj_core.sets.conditioned import UNCONDITIONED, unconditioned
from natproj_core.sets.natset import NatSet
from pipelines import layout
from pipelines.logs import lane_lines, stage_log
from pipelines.params import grid
from pipelines.params.base import Document, Params
from pipelines.params.experiments import Experiment
from pipelines.params.project import ReferenceKind, ReferenceSpec
from pipelines.progress import Progress

KEY_COLUMNS = ("experiment", "method")
CYAN, RED = (0, 200, 220), (220, 30, 30)  # references and projections, as in the paper's figures


def _one_set_table(path: Path, keys: tuple[str, ...]) -> pd.DataFrame:
    """A half-space file's rows, each of the key columns there holding one value."""
    path = Path(path)
    if not path.exists():
        raise TableError(f"{path}: no such file")
    try:
        df = pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise TableError(f"{path}: not a readable Parquet table ({exc})") from exc
    for key in keys:
        if key in df.columns and df[key].nunique() > 1:
            values = ", ".join(map(str, sorted(df[key].unique())[:5]))
            raise TableError(f"{path}: column '{key}' holds several sets ({values}); pass a file with one set")
    return df


def read_set(path: Path) -> NatSet:
    """One set from a half-space table; key columns may be present if they hold a single value."""
    df = _one_set_table(path, (*KEY_COLUMNS, "context"))
    table = conform(df, schemas.HALFSPACE_SET, str(path)).to_pandas()
    try:
        return NatSet.from_tables(table)
    except InputError as exc:
        raise TableError(f"{path}: {exc}") from exc


def read_context_sets(path: Path) -> dict[str, NatSet]:
    """The sets of a half-space table holding one (experiment, method)'s set per context, by
    context (`all`: the unconditioned one, which must be there)."""
    df = _one_set_table(path, KEY_COLUMNS)
    if "context" not in df.columns or not (df["context"] == UNCONDITIONED).any():
        raise TableError(f"{path}: --contexts needs the contexts' sets beside the unconditioned one ('{UNCONDITIONED}') "
                         "in column 'context' (the natset stage's rows of one experiment and method)")
    sets = {}
    for context, rows in df.groupby("context"):
        table = conform(rows.drop(columns="context"), schemas.HALFSPACE_SET, str(path)).to_pandas()
        try:
            sets[str(context)] = NatSet.from_tables(table)
        except InputError as exc:
            raise TableError(f"{path}: context {context!r}: {exc}") from exc
    return sets


def read_step_contexts(path: Path, sets: dict[str, NatSet]) -> dict[int, str]:
    """Each listed step's context (a `step_contexts` table), checked against the sets there are."""
    df = read_table(path, schemas.STEP_CONTEXTS)
    horizon = sets[UNCONDITIONED].horizon
    twice = df["step"].duplicated()
    if twice.any():
        raise TableError(f"{path}: row {int(np.flatnonzero(twice)[0])}: step {int(df['step'][twice].iloc[0])} is listed twice")
    for row, (step, context) in enumerate(zip(df["step"], df["context"])):
        if context not in sets:
            raise TableError(f"{path}: row {row}: context {context!r} has no set in the half-space file "
                             f"(it has: {', '.join(sorted(sets))})")
        if not 0 <= step < horizon:
            raise TableError(f"{path}: row {row}: step {int(step)} is outside the set's steps 0..{horizon - 1}")
    return {int(t): str(c) for t, c in zip(df["step"], df["context"])}


def conditioned_window(sets: dict[str, NatSet], contexts: dict[int, str]) -> NatSet:
    """The set whose step t is its context's set's (the unconditioned set's where none is given)."""
    base = sets[UNCONDITIONED]
    return NatSet(tuple(sets[contexts.get(t, UNCONDITIONED)].steps[t] for t in range(base.horizon)), base.horizon_reason)


def read_reference(path: Path) -> np.ndarray:
    df = read_table(path, schemas.REFERENCE).sort_values("step")
    steps = df["step"].to_numpy()
    if len(steps) < 2 or not np.array_equal(steps, np.arange(len(steps))):
        raise TableError(f"{path}: column 'step' must run 0, 1, ..., Ta (Ta >= 1) without gaps or repeats")
    return df[["x", "vx", "y", "vy"]].to_numpy()


def project_file(halfspaces: Path, reference: Path, out: Path, *, frame_skip: int, gamma: float, dt: float,
                 mass: float, time_limit: float, gap: float, formulation: str, force: bool = False,
                 rules: RuleSet = RuleSet.NONE, map_path: Path | None = None, speed_limit: float | None = None,
                 contexts: Path | None = None) -> dict:
    """Project one reference file into one set file, keeping the rules of `map_path` under
    `rules` road (with `speed_limit` wherever no sign sets one); given `contexts` (a table of
    each step's interaction context), each step into its context's set of the file. Afterwards
    `out` holds this run's trajectory, or does not exist (no trajectory found): never a file of
    an earlier run."""
    from natproj_core.projection.solve import project

    if rules is RuleSet.ROAD and map_path is None:
        raise InputError("--rules road needs the set's map (--map M.xml)")
    inputs = (halfspaces, reference) + ((map_path,) if map_path else ()) + ((contexts,) if contexts else ())
    check_output(out, schemas.PROJECTION, inputs=inputs, force=force)
    if contexts is None:
        natset = read_set(halfspaces)
    else:
        sets = read_context_sets(halfspaces)
        natset = conditioned_window(sets, read_step_contexts(contexts, sets))
    ref = read_reference(reference)
    problem = ProjectionProblem(ref, natset, frame_skip=frame_skip, gamma=gamma, dynamics=DoubleIntegrator(dt, mass))
    if not problem.enforced:
        raise InputError(f"{halfspaces}: frame skip {frame_skip} enforces no step (the set has steps up to "
                         f"{natset.horizon - 1}, the reference {problem.n_steps}): nothing to project into")
    if rules is RuleSet.ROAD:
        lmap = load_map(map_path)
        monitor = Monitor.of(read_rules(map_path, lmap), lmap, speed_limit)
        if not monitor.limits and not monitor.stops:
            raise InputError(f"{map_path}: the map sets no speed limit nor stop sign and --speed-limit is not given: "
                             "--rules road has no rule to keep")
        problem = replace(problem, rules=set_rules(monitor, natset, dt).for_problem(
            problem.enforced, problem.n_steps, start=problem.reference[0, [0, 2]]))
    result = project(problem, formulation, time_limit, gap)
    if result.states is not None:
        write_table(trajectory_table(problem, result), out, schemas.PROJECTION)
    elif Path(out).is_file():
        Path(out).unlink()
    return {**result.summary(), **result.stats}


# -- the grid stage -----------------------------------------------------------------------


def reference_speed(spec: ReferenceSpec, x0: np.ndarray) -> float:
    """A polyline's speed: its own, or the start state's."""
    return spec.speed if spec.speed is not None else float(np.hypot(x0[1], x0[3]))


def make_reference(spec: ReferenceSpec, x0: np.ndarray, steps: int, dt: float) -> np.ndarray:
    if spec.kind is ReferenceKind.STRAIGHT:
        return straight_reference(x0, steps, dt)
    if spec.kind is ReferenceKind.POLYLINE:
        return polyline_reference(x0, np.array(spec.waypoints), reference_speed(spec, x0), steps, dt)
    raise InputError(f"unknown reference kind {spec.kind!r} (straight or polyline)")


def road_monitor(exp: Experiment, traj: pd.DataFrame) -> Monitor:
    """The rules of the experiment's map, with its recordings' speed limit (the least, if they
    differ) wherever no sign sets another."""
    lmap = load_map(exp.map)
    return Monitor.of(read_rules(exp.map, lmap), lmap, float(traj["speed_limit"].min()))


def set_rules(monitor: Monitor, natset: NatSet, dt: float) -> SetRules:
    """The map's rules over the set's steps (`SetRules`), its stop lines as the monitor judges them."""
    cfg = monitor.config
    # The line as the monitor judges crossings of it (longer by line_slack at each end): a plan
    # may stand wherever the monitor's crossing begins.
    stops = tuple(StopLine(*map(tuple, r.extended(cfg.line_slack).tolist()), tuple(r.direction),
                           math.ceil(cfg.dwell / dt - 1e-9), cfg.standstill, cfg.stop_distance,
                           f"stop (sign {r.sign}) on lanelet {r.lanelet}")
                  for r in monitor.stops)
    return SetRules(tuple(monitor.limit_on([h.vertices for h in hulls]) if hulls else monitor.lowest
                          for hulls in natset.steps), monitor.lowest, stops)


def experiment_cells(exp: Experiment, params: Params, halfspaces: pd.DataFrame, traj: pd.DataFrame,
                     rule_sets: tuple[RuleSet, ...] | None = None, sets: dict[str, NatSet] | None = None) -> list[Cell]:
    """The experiment's cells, once per rule set (`project.rules` unless given); `sets`: its
    methods' sets from `halfspaces`, if the caller has them."""
    cfg = params.project
    sets = sets or {m: NatSet.from_tables(halfspaces[halfspaces["method"] == m]) for m in exp.methods}
    start = traj[traj["step"] == 0][["x", "vx", "y", "vy"]].mean().to_numpy()
    # The data's mean initial state, its velocity nudged so that p_1 lies in a hull of every set.
    x0 = feasible_start(start, [s.steps[1] for s in sets.values() if s.horizon > 1], cfg.dt)
    dyn = DoubleIntegrator(cfg.dt, cfg.mass)
    rule_sets = cfg.rules if rule_sets is None else rule_sets
    road = {}
    if RuleSet.ROAD in rule_sets:
        monitor = road_monitor(exp, traj)  # the map read once, for every set
        road = {m: set_rules(monitor, s, cfg.dt) for m, s in sets.items()}
    cells = []
    for name, spec in exp.references.items():
        ref = make_reference(spec, x0, exp.steps or cfg.steps, cfg.dt)
        for method, natset in sets.items():
            for fs in exp.frame_skips:
                problem = ProjectionProblem(ref, natset, frame_skip=fs, gamma=cfg.gamma, dynamics=dyn)
                for rules in rule_sets:
                    ruled = problem if rules is RuleSet.NONE else replace(
                        problem, rules=road[method].for_problem(problem.enforced, problem.n_steps, start=x0[[0, 2]]))
                    cells.append(Cell(exp.name, method, fs, name, ruled, cfg.formulation, cfg.time_limit, cfg.gap,
                                      rules))
    return cells


def rule_checks(exp: Experiment, monitor: Monitor, traj: pd.DataFrame, cells: list[tuple[Cell, ProjectionResult]],
                dt: float) -> pd.DataFrame:
    """The monitor on every human trajectory of the experiment, each reference and each projection."""
    rows = []

    def add(subject: str, name: str, states: np.ndarray) -> None:
        for c in monitor.check(Trajectory(states[:, [0, 2]], states[:, [1, 3]], dt)):
            if c.applies:
                rows.append((exp.name, subject, name, c.rule, c.kind.value, c.passed, c.margin, c.at, *states[c.at, [0, 2]]))

    for (dataset, rec, track), g in traj.groupby(["dataset", "recording_id", "track_id"]):
        add("human", f"{dataset}/{rec}/{track}", g.sort_values("step")[["x", "vx", "y", "vy"]].to_numpy())
    for ref in {c.reference: c.problem.reference for c, _ in cells}.items():
        add("reference", ref[0], ref[1])
    for cell, result in cells:
        if result.states is not None:
            add("projection", f"{cell.method}/fs{cell.frame_skip}/{cell.reference}/{cell.rules}", result.states)
    return pd.DataFrame(rows, columns=[f.name for f in schemas.RULE_CHECKS])


def load(path: Path) -> Params:
    return grid.read(Document.read(path))


def run(params: Params) -> None:
    hs = unconditioned(read_table(layout.NATSET / "halfspaces", schemas.HALFSPACES))
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    cells = []
    for exp in params.experiments.values():
        cells += experiment_cells(exp, params, hs[hs["experiment"] == exp.name], traj[traj["experiment"] == exp.name])
    start = time.perf_counter()
    paths, solves, done = [], [], []
    progress = Progress("project", len(cells))
    with make_executor() as pool, ExitStack() as stack:
        logs = {}
        for exp in params.experiments.values():
            logs[exp.name] = stack.enter_context(stage_log(params, "project", exp.name, experiment=exp.name))
            logs[exp.name].log_map(lane_lines(exp.map))
        for cell in cells:
            logs[cell.experiment].log_path(f"world/projection/{cell.reference}/reference", cell.problem.reference[:, [0, 2]],
                                           CYAN, f"/projection/{cell.reference}")
        humans = {exp.name: HumanPaths.of(traj[traj["experiment"] == exp.name]) for exp in params.experiments.values()}
        for cell, result in pool.map(solve_cell, cells):
            data = humans[cell.experiment]
            table = trajectory_table(cell.problem, result)
            ref = cell.problem.reference
            table = table.assign(**cell.key, ref_x=ref[:, 0], ref_y=ref[:, 2],
                                 distance=np.hypot(table["x"] - ref[:, 0], table["y"] - ref[:, 2]))
            horizon = min(cell.problem.natset.horizon, len(ref))
            solves.append({
                **cell.key, **result.summary(), **{k: result.stats.get(k) for k in schemas.SOLVE_STATS},
                "horizon": cell.problem.natset.horizon, "enforced_steps": len(cell.problem.enforced),
                "reference_to_data": data.distance(ref[:horizon, [0, 2]]),
                "projection_to_data": (data.distance(result.states[:horizon, [0, 2]])
                                       if result.states is not None else np.nan),
            })
            if result.states is not None:  # a cell without a trajectory has its status in the solves table only
                paths.append(table)
            done.append((cell, result))
            _log_cell(logs[cell.experiment], cell, result, table, params.project.dt)
            progress.step(f"{cell.experiment}/{cell.method}/fs{cell.frame_skip}/{cell.reference}: "
                          f"{result.status}, gap {result.gap:.1e}, {result.solve_seconds:.2f} s")
        checks = []
        for exp in params.experiments.values():
            monitor = road_monitor(exp, traj[traj["experiment"] == exp.name])
            checks.append(rule_checks(exp, monitor, traj[traj["experiment"] == exp.name],
                                      [d for d in done if d[0].experiment == exp.name], params.project.dt))
            log_rules(logs[exp.name], monitor, checks[-1], params.project.dt)
    solves_df = pd.DataFrame(solves)
    write_tables([Output(pd.concat(paths, ignore_index=True), layout.PROJECTIONS, schemas.PROJECTIONS, KEY_COLUMNS),
                  Output(solves_df, layout.SOLVES, schemas.SOLVES),
                  Output(pd.concat(checks, ignore_index=True), layout.RULE_CHECKS, schemas.RULE_CHECKS)],
                 texts={layout.PROJECT_SUMMARY: json.dumps(_summary(solves_df, time.perf_counter() - start), indent=2) + "\n"})
    progress.done()


def log_rules(log, monitor: Monitor, checks: pd.DataFrame, dt: float) -> None:
    """The map's stop lines and speed-limit zones, and a mark where each check (a `rule_checks`
    table: subject, name, rule, passed, margin, step, x, y) was broken."""
    zones = {}  # entity names without spaces; one per polygon of each limit's area
    for i, (limit, zone) in enumerate(monitor.limits):
        for k, part in enumerate(getattr(zone, "geoms", [zone])):
            zones[f"{limit.value:.2f}_mps_{i}_{k}"] = np.asarray(part.exterior.coords)
    log.log_rules({f"lanelet_{r.lanelet}": r.line for r in monitor.stops}, zones)
    broken = checks[~checks["passed"].astype(bool)]  # an empty table has no dtype to negate
    log.log_events("violations", broken["step"].to_numpy(), broken["step"].to_numpy() * dt, broken[["x", "y"]].to_numpy(),
                   [f"{s} {n}: {r} broken by {-m:.2f}" for s, n, r, m in
                    zip(broken["subject"], broken["name"], broken["rule"], broken["margin"])])


def _log_cell(log, cell: Cell, result, table: pd.DataFrame, dt: float) -> None:
    name = f"{cell.reference}/{cell.method}/fs{cell.frame_skip}" + ("" if cell.rules == RuleSet.NONE else f"/{cell.rules}")
    if result.states is not None:
        log.log_path(f"world/projection/{name}", result.states[:, [0, 2]], RED, f"/projection/{cell.reference}")
        log.log_series(f"metrics/distance/{name}", table["step"], table["step"] * dt, table["distance"], topic="/metrics")
    log.log_figures(f"metrics/solve/{name}", {**result.summary(), **result.stats})


def _summary(solves: pd.DataFrame, seconds: float) -> dict:
    out = {"cells": len(solves), "wall_seconds": round(seconds, 2),
           "statuses": solves["status"].value_counts().to_dict()}
    for (exp, method), g in solves[solves["rules"] == RuleSet.NONE].groupby(["experiment", "method"]):
        out[f"{exp}/{method}"] = {
            "mean_solve_seconds": round(float(g["solve_seconds"].mean()), 4),
            "max_gap": float(g["gap"].max()),
            "mean_reference_to_data": round(float(g["reference_to_data"].mean()), 3),
            "mean_projection_to_data": round(float(g["projection_to_data"].mean()), 3),
        }
    return out


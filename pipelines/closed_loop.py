"""`natproj closed-loop`: one experiment's set in a planning loop, through the online Projector,
beside the offline projection of the same reference. Reads the pipeline's outputs (dvc repro)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from concurrent.futures import Future, as_completed
from dataclasses import dataclass, replace
from functools import cached_property, partial
from pathlib import Path

import numpy as np
import pandas as pd

import schemas
from natproj_core.common.errors import InputError
from natproj_core.common.executor import local_pool
from natproj_core.common.runlog import RunLog
from natproj_core.data.tableio import FolderOutput, atomic_write_text, json_text, read_table
from natproj_core.projection.closed_loop import LoopConfig, LoopRun, summary
from natproj_core.projection.closed_loop import drive as drive_loop
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.grid import HumanPaths
from natproj_core.projection.online import Projector
from natproj_core.projection.problem import ProjectionProblem
from natproj_core.projection.references import Planner, PolylinePlanner, StraightPlanner
from natproj_core.projection.rules import RuleSet, SetRules
from natproj_core.projection.solve import project
from natproj_core.rules.monitor import Monitor, Trajectory
from natproj_core.sets.conditioned import unconditioned
from natproj_core.sets.natset import NatSet
from pipelines import encounters, layout
from pipelines.logs import lane_lines, stage_log
from pipelines.params import closed_loop as closed_loop_section
from pipelines.params import context as context_section
from pipelines.params import grid
from pipelines.params.base import Document, Params
from pipelines.params.closed_loop import ClosedLoopSpec
from pipelines.params.experiments import Experiment
from pipelines.params.project import ProjectConfig, ReferenceKind, ReferenceSpec
from pipelines.progress import Progress
from pipelines.project import CYAN, RED, experiment_cells, log_rules, reference_speed, road_monitor, set_rules

OUT = layout.REPORTS / "closed_loop"
ENCOUNTERS_FIGURE = "encounters.png"  # each encounter's drive among the others, a row per experiment
OUTPUT = FolderOutput("closed-loop report folder", ("closed_loop.json", ENCOUNTERS_FIGURE, "closed_loop-*.rrd",
                                                    "closed_loop-*.mcap", ".closed_loop*", ".encounters*"))
GREEN = (40, 200, 60)  # the driven trajectory


@dataclass(frozen=True)
class LoopSetup:
    """What one closed loop needs from the pipeline: the set, the start state, the grid's
    references (each with its offline problem), the human trajectories to measure against and,
    under rules, the map's rules over the set and their monitor."""

    natset: NatSet
    x0: np.ndarray
    references: dict[str, tuple[ReferenceSpec, ProjectionProblem]]
    humans: HumanPaths
    rules: SetRules | None = None
    monitor: Monitor | None = None


class Inputs:
    """The pipeline's tables the loops read, each read once, and each experiment's sets."""

    def __init__(self) -> None:
        self._sets: dict[str, dict[str, NatSet]] = {}

    @cached_property
    def halfspaces(self) -> pd.DataFrame:
        return read_table(layout.NATSET / "halfspaces", schemas.HALFSPACES)

    @cached_property
    def trajectories(self) -> pd.DataFrame:
        return read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)

    def sets(self, exp: Experiment, halfspaces: pd.DataFrame) -> dict[str, NatSet]:
        """Each method's unconditioned set of `exp` (`halfspaces`: its rows of the table)."""
        if exp.name not in self._sets:
            self._sets[exp.name] = {m: NatSet.from_tables(halfspaces[halfspaces["method"] == m]) for m in exp.methods}
        return self._sets[exp.name]


def setup(params: Params, experiment: str, method: str, rules: RuleSet = RuleSet.NONE,
          inputs: Inputs | None = None) -> LoopSetup:
    """One loop's inputs, checked (`inputs`: the tables, read once for several loops)."""
    inputs = inputs or Inputs()
    if experiment not in params.experiments:
        raise InputError(f"unknown experiment {experiment!r} (params.yaml has: {', '.join(params.experiments)})")
    exp = params.experiments[experiment]
    if method not in exp.methods:
        raise InputError(f"experiment {experiment!r} has no method {method!r} (params.yaml natset.methods has: "
                         f"{', '.join(exp.methods)})")
    if not exp.references:
        raise InputError(f"experiment {experiment!r} has no references (params.yaml project.grid)")
    hs, traj = unconditioned(inputs.halfspaces), inputs.trajectories
    hs, traj = hs[hs["experiment"] == experiment], traj[traj["experiment"] == experiment]
    if hs.empty or not (hs["method"] == method).any():
        raise InputError(f"{layout.NATSET / 'halfspaces'}: no set for {experiment}/{method}; run `dvc repro` first")
    cells = [c for c in experiment_cells(exp, params, hs, traj, (rules,), sets=inputs.sets(exp, hs)) if c.method == method]
    natset = cells[0].problem.natset
    refs = {c.reference: (exp.references[c.reference], c.problem) for c in cells}
    x0, humans = cells[0].problem.reference[0].copy(), HumanPaths.of(traj)
    if rules is RuleSet.NONE:
        return LoopSetup(natset, x0, refs, humans)
    monitor = road_monitor(exp, traj)
    return LoopSetup(natset, x0, refs, humans, set_rules(monitor, natset, params.project.dt), monitor)


def planner_for(spec: ReferenceSpec, x0: np.ndarray, dt: float) -> Planner:
    """The grid's reference, planned again at every call from the current state."""
    if spec.kind is ReferenceKind.STRAIGHT:
        return StraightPlanner(dt)
    return PolylinePlanner.along(x0[[0, 2]], np.array(spec.waypoints, dtype=float), reference_speed(spec, x0), dt)


def load(path: Path) -> Params:
    doc = Document.read(path)
    params = grid.read(doc)
    return replace(params, closed_loop=closed_loop_section.read(doc, params.experiments, params.project),
                   context=context_section.read(doc))


def run(params: Params) -> None:
    """Stage closed_loop: params.yaml's closed_loop section, its loop and then those it lists
    under `also`, in one report. Every loop's inputs are checked before any of them drives.
    The drives (a loop's references, or each encounter of one) and the offline projections are
    jobs of a process pool, one worker per core, so each drive has a core to itself: its
    latencies are its own."""
    if params.closed_loop is None:
        raise InputError("params.yaml has no closed_loop section (README: \"Online projection for planners\")")
    main, inputs = params.closed_loop, Inputs()
    loops = [_Loop.of(params, spec, inputs) for spec in (main, *main.also)]
    parts = [(k, j) for k, loop in enumerate(loops) for j in range(len(loop.parts))]
    parts.sort(key=lambda kj: -loops[kj[0]].cost(kj[1]))  # the longest drives first
    with local_pool(len(parts) + 1) as pool:
        offline = _submit_offline(pool, loops, params.project)
        driving = {kj: pool.submit(_drive_part, loops[kj[0]], params, kj[1]) for kj in parts}
        try:
            _wait(driving, loops, offline)
        except BaseException:
            pool.terminate_workers()  # an error says so now, not after the other drives
            raise
    result, *also = [loop.beside_offline(loop.report([driving[(k, j)].result() for j in range(len(loop.parts))], params.project),
                                         {name: f.result() for name, (_, f) in offline[k].items()})
                     for k, loop in enumerate(loops)]
    result["also"] = also
    OUT.mkdir(parents=True, exist_ok=True)
    encounters.draw(OUT / ENCOUNTERS_FIGURE, [
        (params.experiments[loop.spec.experiment].map,
         [driving[(k, j)].result().panel for j in range(len(loop.encounters.chosen))])
        for k, loop in enumerate(loops) if loop.encounters])
    atomic_write_text(OUT / "closed_loop.json", json_text(result))


def _drive_part(loop: _Loop, params: Params, part: int) -> dict:
    """One of a loop's drives, in a worker of the pool, into a run log of its own."""
    with stage_log(params, "closed_loop", loop.log_key(part)) as log:
        return loop.drive_part(params, part, log)


def _wait(driving: dict[tuple[int, int], Future], loops: list[_Loop],
          offline: list[dict[str, tuple[ProjectionProblem, Future]]]) -> None:
    """Every job done, a line of progress each; the first failure raised as it happens."""
    label = {f: f"{loops[k].spec.name}: {loops[k].parts[j]} driven" for (k, j), f in driving.items()}
    label |= {f: f"{loops[k].spec.name}: {name} projected offline" for k, row in enumerate(offline)
              for name, (_, f) in row.items()}
    progress = Progress("closed-loop", len(label))
    for future in as_completed(label):
        future.result()
        progress.step(label[future])
    progress.done()


def drive(params: Params, spec: ClosedLoopSpec, open_log: Callable[[], RunLog]) -> dict:
    """Every reference of `spec` through the loop (or its encounters, one after the other),
    beside its offline projection; the run log `open_log()` opens (once the inputs are known
    to be good) gets each run."""
    loop, cfg = _Loop.of(params, spec), params.project
    with open_log() as log:
        driven = loop.report([loop.drive_part(params, j, log) for j in range(len(loop.parts))], cfg)
    offline = {name: project(problem, cfg.formulation, cfg.time_limit, cfg.gap)
               for name, problem in loop.offline_problems(cfg).items()}
    return loop.beside_offline(driven, offline)


def _submit_offline(pool, loops: list[_Loop], cfg: ProjectConfig) -> list[dict[str, tuple[ProjectionProblem, Future]]]:
    """Every loop's offline projections, each with the future of its solve by `pool`, submitted
    the hardest kind first (rules over multimodal sets take the longest)."""
    problems = [loop.offline_problems(cfg) for loop in loops]
    jobs = [(k, name, problem) for k, row in enumerate(problems) for name, problem in row.items()]
    jobs.sort(key=lambda j: (j[2].rules.stop is None, -max(len(h) for h in j[2].natset.steps)))
    futures = {(k, name): pool.submit(project, problem, cfg.formulation, cfg.time_limit, cfg.gap) for k, name, problem in jobs}
    return [{name: (problem, futures[(k, name)]) for name, problem in row.items()} for k, row in enumerate(problems)]


@dataclass(frozen=True)
class _Loop:
    """One loop of the closed-loop report, its inputs checked: the set, its references, the
    loop's settings (steps cut to the set's last) and, for encounters, theirs. Its drives are
    its `parts`: all its references in one, or each encounter and the free trip."""

    spec: ClosedLoopSpec
    setup: LoopSetup
    names: list[str]
    config: LoopConfig
    encounters: encounters.EncounterLoop | None = None

    @classmethod
    def of(cls, params: Params, spec: ClosedLoopSpec, inputs: Inputs | None = None) -> _Loop:
        loop, inputs = spec.loop, inputs or Inputs()
        s = setup(params, spec.experiment, spec.method, spec.rules, inputs)
        names = list(spec.references) or list(s.references)
        unknown = [n for n in names if n not in s.references]
        if unknown:
            raise InputError(f"experiment {spec.experiment!r} has no reference {unknown[0]!r} (params.yaml "
                             f"project.grid has: {', '.join(s.references)})")
        last = s.natset.horizon - 1  # the set's last step
        if loop.horizon > last:
            raise InputError(f"a horizon of {loop.horizon} steps (closed_loop.horizon, --horizon) is beyond the set "
                             f"{spec.experiment}/{spec.method}, whose last step is {last}")
        if loop.steps > last:
            print(f"closed-loop: driving {last} steps, the last of the set {spec.experiment}/{spec.method} "
                  f"(asked for {loop.steps})", file=sys.stderr)
            loop = replace(loop, steps=last)
        if not spec.encounters:
            return cls(spec, s, names, loop)
        hs = inputs.halfspaces
        hs = hs[(hs["experiment"] == spec.experiment) & (hs["method"] == spec.method)]
        planner_of = partial(planner_for, s.references[names[0]][0], dt=params.project.dt)
        return cls(spec, s, names[:1], loop,
                   encounters.EncounterLoop.read(params, spec, s.natset, hs, inputs.trajectories, planner_of, loop))

    @property
    def parts(self) -> list[str]:
        return self.encounters.names() if self.encounters else ["references " + ", ".join(self.names)]

    def cost(self, part: int) -> int:
        """A measure of how long the part drives: its calls, times the most hulls a step of its set
        has (a call over a multimodal set searches longer)."""
        calls = self.config.steps * (1 if self.encounters else len(self.names) * (2 if self.spec.compare_cold else 1))
        return calls * max(len(hulls) for hulls in self.setup.natset.steps)

    def log_key(self, part: int) -> str:
        return f"{self.spec.name}-{self.encounters.names()[part]}" if self.encounters else self.spec.name

    def drive_part(self, params: Params, part: int, log: RunLog) -> dict:
        """Drive `part` into `log`: an encounter's figures, or every reference's run."""
        log.log_map(lane_lines(params.experiments[self.spec.experiment].map))
        if self.encounters:
            return self.encounters.drive(part, log)
        return {name: _drive_one(self.setup, self.spec, name, self.config, params.project, log) for name in self.names}

    def report(self, parts: list[dict], cfg: ProjectConfig) -> dict:
        """The loop's report from its parts' results, in the order of `parts`."""
        spec, loop = self.spec, self.config
        head = {"experiment": spec.experiment, "method": spec.method, "frame_skip": spec.frame_skip,
                "rules": spec.rules.value, "rate_hz": loop.rate, "horizon_steps": loop.horizon, "steps": loop.steps,
                "disturbance": loop.disturbance, "seed": loop.seed, "gap_target": cfg.gap}
        if self.encounters:
            return head | {"runs": {}, **self.encounters.report(parts), "reference": self.names[0]}
        return head | {"runs": parts[0]}

    def offline_problems(self, cfg: ProjectConfig) -> dict[str, ProjectionProblem]:
        """Each reference's offline projection problem: the steps the loop drives, the loop's rules
        (none for encounters, whose drives start where their humans did)."""
        s, spec, out = self.setup, self.spec, {}
        if spec.encounters:
            return out
        dyn = DoubleIntegrator(cfg.dt, cfg.mass)
        for name in self.names:
            reference = s.references[name][1].reference
            problem = ProjectionProblem(reference[: self.config.steps + 1], s.natset, frame_skip=spec.frame_skip,
                                        gamma=cfg.gamma, dynamics=dyn)
            if s.rules is not None:
                problem = replace(problem, rules=s.rules.for_problem(problem.enforced, problem.n_steps,
                                                                     start=reference[0, [0, 2]]))
            out[name] = problem
        return out

    def beside_offline(self, result: dict, offline: dict) -> dict:
        """The loop's report with each reference's offline projection (`offline`: a result per
        reference): its summary and its distance to the humans."""
        for name, r in result["runs"].items():
            solved = offline[name]
            r["distance_to_humans_m"]["offline_projection"] = (
                self.setup.humans.distance(solved.states[:, [0, 2]]) if solved.states is not None else None)
            r["offline"] = solved.summary()
        return result


def _drive_one(s: LoopSetup, spec: ClosedLoopSpec, name: str, loop: LoopConfig, cfg: ProjectConfig, log: RunLog) -> dict:
    """One reference through the loop (and, with compare_cold, without warm starts)."""
    dyn = DoubleIntegrator(cfg.dt, cfg.mass)
    options = dict(frame_skip=spec.frame_skip, gamma=cfg.gamma, gap=cfg.gap, rules=s.rules)
    ref_spec, problem = s.references[name]
    reference = problem.reference
    planner = planner_for(ref_spec, s.x0, cfg.dt)
    driven = drive_loop(Projector(s.natset, dyn, **options), planner, s.x0, loop)
    figures = summary(driven)
    if s.monitor is not None:
        path = driven.path
        checks = [c for c in s.monitor.check(Trajectory(path[:, [0, 2]], path[:, [1, 3]], cfg.dt)) if c.applies]
        figures["rule_checks"] = [{"rule": c.rule, "kind": c.kind.value, "passed": c.passed, "margin": c.margin,
                                   "step": c.at} for c in checks]
        log_rules(log, s.monitor, pd.DataFrame(
            [("driven", name, c.rule, c.passed, c.margin, c.at, *path[c.at, [0, 2]]) for c in checks],
            columns=["subject", "name", "rule", "passed", "margin", "step", "x", "y"]), cfg.dt)
    if spec.compare_cold:
        figures["cold"] = summary(drive_loop(Projector(s.natset, dyn, warm=False, **options), planner, s.x0, loop))
    figures["distance_to_humans_m"] = {
        "driven": s.humans.distance(driven.path[:, [0, 2]]),
        "reference": s.humans.distance(reference[: loop.steps + 1, [0, 2]]),
        "offline_projection": None,  # `_Loop.beside_offline`
    }
    _log_run(log, name, driven, cfg.dt)
    return figures


def _log_run(log: RunLog, name: str, run: LoopRun, dt: float) -> None:
    """Each call's reference and projection at its time; the driven path; latency and gap."""
    for c in run.cycles:
        seconds = c.step * dt
        log.log_line(f"world/{name}/reference", f"/{name}/reference", c.step, seconds, c.reference[:, [0, 2]], CYAN)
        if c.result.states is not None:
            log.log_line(f"world/{name}/projection", f"/{name}/projection", c.step, seconds,
                         c.result.states[:, [0, 2]], RED)
    path = run.path
    steps = np.arange(len(path))
    log.log_positions(f"world/{name}/vehicle", f"/{name}/vehicle", steps, steps * dt, path[:, [0, 2]], GREEN, size=1.5)
    log.log_path(f"world/{name}/driven", path[:, [0, 2]], GREEN, f"/{name}/driven")
    at = np.array([c.step for c in run.cycles])
    log.log_series(f"metrics/{name}/latency_ms", at, at * dt, [c.result.solve_seconds * 1e3 for c in run.cycles],
                   f"/{name}/metrics")
    log.log_series(f"metrics/{name}/gap", at, at * dt, [c.result.gap for c in run.cycles], f"/{name}/metrics")

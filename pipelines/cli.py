"""The `natproj` command: one-off tools and the DVC stages behind one face."""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
import traceback
from pathlib import Path

from natproj_core.common import checks
from natproj_core.common.checks import Range
from natproj_core.common.errors import EXIT_INPUT, EXIT_INTERNAL, EXIT_NO_TRAJECTORY, USER_ERRORS, InputError

STAGES = ("simulate", "ingest", "select", "context", "slice", "natset", "coverage", "project", "report", "closed_loop")


def _cmd_simulate(a: argparse.Namespace) -> None:
    from natproj_core.data.tableio import check_output
    from pipelines.params.simulate import SimRecording
    from pipelines.simulate import RECORDINGS, simulate_one, summary

    check_output(a.out, RECORDINGS, inputs=(a.map,), force=a.force)
    given = {k: getattr(a, k) for k in ("duration", "seed", "arrivals_per_minute", "minor_arrivals_per_minute") if getattr(a, k) is not None}
    sim = SimRecording(a.dataset, a.recording_id, a.location_id, str(a.map), **given)
    done = simulate_one(sim, a.out)
    print(f"wrote recording {a.recording_id:02d} to {a.out}: {summary(done.simulation, done.report)}")


def _cmd_twin(a: argparse.Namespace) -> None:
    from pipelines.simulate import twin_table

    print(twin_table(a.maps or sorted(Path("maps").glob("*.xml")), a.duration, a.seed))


def _cmd_rules(a: argparse.Namespace) -> None:
    from natproj_core.rules.road_rules import read_rules

    print(read_rules(a.map).describe())


def _cmd_ingest(a: argparse.Namespace) -> None:
    from pipelines.ingest import ingest_to

    n = ingest_to(a.raw, a.out, a.dataset, force=a.force)
    print(f"ingested {n} rows from {a.raw} into {a.out}")


def _cmd_project(a: argparse.Namespace) -> int:
    import json

    from natproj_core.projection.status import Status
    from natproj_core.projection.rules import RuleSet
    from pipelines.project import project_file

    summary = project_file(a.halfspaces, a.reference, a.out, frame_skip=a.frame_skip, gamma=a.gamma, dt=a.dt,
                           mass=a.mass, time_limit=a.time_limit, gap=a.gap, formulation=a.formulation, force=a.force,
                           rules=RuleSet(a.rules), map_path=a.map, speed_limit=a.speed_limit, contexts=a.contexts)
    print(json.dumps(summary))
    # The status decides, wherever it was decided: error and infeasible carry no trajectory.
    found = Status(summary["status"]).has_trajectory and summary["objective"] is not None
    return 0 if found else EXIT_NO_TRAJECTORY


def _cmd_view(a: argparse.Namespace) -> int:
    import os
    import shutil
    import subprocess

    paths = [str(p) for p in a.paths] or sorted(str(p) for p in Path("logs").glob("*/*.rrd"))
    if not paths:
        print("natproj view: no .rrd files (run `dvc repro` first, or pass paths)", file=sys.stderr)
        return 1
    command = ["rerun", *paths]
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or not shutil.which("rerun"):
        print("no display here; on a machine with one, run:\n  " + " ".join(command))
        return 0
    return subprocess.call(command)


def _cmd_refresh(a: argparse.Namespace) -> int:
    from natproj_core.data.refresh import RefreshLocked
    from pipelines.params.full import load_params
    from pipelines.refresh import EXIT_BUSY, refresh

    try:
        return refresh(load_params(a.params), a.source, prune=a.prune or a.prune_all, repro=not a.no_repro,
                       prune_all=a.prune_all)
    except RefreshLocked as exc:
        print(f"natproj refresh: {exc}; exiting", file=sys.stderr)
        return EXIT_BUSY


def _cmd_bench(a: argparse.Namespace) -> None:
    from pipelines.bench import markdown, run_bench, write
    from pipelines.params.full import load_params

    result = run_bench(load_params(a.params), baseline_limit=a.baseline_time_limit,
                       frame_skips=tuple(a.frame_skips) if a.frame_skips else None,
                       baseline=not a.no_baseline, with_scaling=not a.no_scaling, repeats=a.repeats,
                       with_corpus=not a.no_corpus)
    write(result)
    print(markdown(result))


def _cmd_closed_loop(a: argparse.Namespace) -> None:
    from dataclasses import replace

    from natproj_core.common.runlog import RunLog
    from natproj_core.data.tableio import atomic_write_text, check_output, json_text
    from natproj_core.projection.rules import RuleSet
    from pipelines import layout
    from pipelines.closed_loop import OUTPUT, drive, load
    from pipelines.params.closed_loop import ClosedLoopSpec

    check_output(a.out, OUTPUT, inputs=(a.params, layout.NATSET, layout.TRAJECTORIES), force=a.force)
    params = load(a.params)
    spec = params.closed_loop or ClosedLoopSpec(loop=replace(ClosedLoopSpec().loop, steps=params.project.steps))
    given = {k: getattr(a, k) for k in ("experiment", "method", "frame_skip", "compare_cold", "rules")
             if getattr(a, k) not in (None, False)}
    if a.references:
        given["references"] = tuple(a.references)
    loop = replace(spec.loop, **{k: getattr(a, k) for k in ("rate", "horizon", "steps", "disturbance", "seed")
                                 if getattr(a, k) is not None})
    if "rules" in given:
        given["rules"] = RuleSet(given["rules"])
    spec = replace(spec, **given, loop=loop, also=())
    if "experiment" in given and "references" not in given:
        spec = replace(spec, references=())  # the given experiment's own
    log = RunLog(a.out, f"closed_loop-{spec.name}", {"experiment": spec.experiment}, enabled=params.logs.enabled)
    result = drive(params, spec, lambda: log)
    a.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(a.out / "closed_loop.json", json_text(result))
    for name, r in result["runs"].items():
        d = r["distance_to_humans_m"]
        offline = "none" if d["offline_projection"] is None else f"{d['offline_projection']:.2f} m"
        print(f"{name}: {r['calls']} calls, deadline {r['deadline_ms']:.0f} ms, latency p50/p99/max "
              f"{r['latency_ms']['p50']:.1f}/{r['latency_ms']['p99']:.1f}/{r['latency_ms']['max']:.1f} ms, gap p50/p95 "
              f"{r['gap']['p50']:.1e}/{r['gap']['p95']:.1e}, {r['status_counts']}; distance to humans: driven "
              f"{d['driven']:.2f} m, offline projection {offline}, reference {d['reference']:.2f} m")
        for c in r.get("rule_checks", []):
            print(f"  {c['rule']}: {'kept' if c['passed'] else 'broken'} (margin {c['margin']:.2f})")
    print(f"wrote {a.out / 'closed_loop.json'}")


def _cmd_stage(a: argparse.Namespace) -> None:
    stage = importlib.import_module(f"pipelines.{a.name}")  # that stage's code and no other's
    stage.run(stage.load(a.params))


class Number:
    """An argparse type from a `Range`: argparse then names the option when a value is refused."""

    def __init__(self, rule: Range):
        self.rule = rule
        self.__name__ = str(rule)

    def __call__(self, text: str):
        try:
            return self.rule.check(text, "value")
        except InputError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {self.rule}") from None


POSITIVE, NON_NEGATIVE, COUNT, GAP = (Number(r) for r in (checks.POSITIVE, checks.NON_NEGATIVE, checks.COUNT, checks.GAP))


def parser(stage_only: bool = False) -> argparse.ArgumentParser:
    """The command line; `stage_only`: just `natproj stage`, which is what DVC runs, so that a
    stage runs no code but its own (dvc.yaml lists this module's top-level imports for every
    stage, and nothing the other commands' options need)."""
    p = argparse.ArgumentParser(prog="natproj", description="Naturalistic projection of planned trajectories.")
    sub = p.add_subparsers(dest="command", required=True)
    if not stage_only:
        _data_commands(sub)
        _run_commands(sub)
    _stage_command(sub)
    return p


def _data_commands(sub) -> None:
    """The commands that make or read data: simulate, twin, ingest, project."""
    from natproj_core.projection import defaults
    from natproj_core.projection.formulation import Formulation
    from natproj_core.projection.rules import RuleSet

    s = sub.add_parser("simulate", help="simulate a digital-twin recording on a lanelet map")
    s.add_argument("--map", type=Path, required=True, help="CommonRoad lanelet XML file")
    s.add_argument("--out", type=Path, required=True, help="folder for the NN_*.csv triplet")
    s.add_argument("--force", action="store_true", help="write into --out even if it holds other files")
    s.add_argument("--recording-id", type=int, required=True)
    s.add_argument("--dataset", choices=("inD", "rounD"), default="inD")
    s.add_argument("--location-id", type=int, default=0)
    s.add_argument("--duration", type=POSITIVE, help="seconds (default: the simulator's, 600)")
    s.add_argument("--seed", type=int)
    s.add_argument("--arrivals-per-minute", type=POSITIVE, help="vehicles per entry lane (default: the simulator's)")
    s.add_argument("--minor-arrivals-per-minute", type=POSITIVE,
                   help="vehicles per entry lane of a minor road, one that yields at its first junction (default: the simulator's)")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("twin", help="simulate each map once and print the interaction figures (overlaps, stops, ranges)")
    s.add_argument("maps", type=Path, nargs="*", help="CommonRoad lanelet XML files (default: maps/*.xml)")
    s.add_argument("--duration", type=POSITIVE, help="seconds per recording (default: the simulator's, 600)")
    s.add_argument("--seed", type=int, default=1)
    s.set_defaults(func=_cmd_twin)

    s = sub.add_parser("rules", help="the rules of the road a lanelet map states: speed limits, stop signs, its defects")
    s.add_argument("--map", type=Path, required=True, help="CommonRoad lanelet XML file")
    s.set_defaults(func=_cmd_rules)

    s = sub.add_parser("ingest", help="validate raw inD/rounD recordings into a tracks table")
    s.add_argument("--raw", type=Path, required=True, help="folder of NN_*.csv triplets (or inD/, rounD/ below it)")
    s.add_argument("--out", type=Path, required=True, help="output Parquet folder")
    s.add_argument("--force", action="store_true", help="replace --out even if it is not a previous tracks table")
    s.add_argument("--dataset", choices=("inD", "rounD"), default=None, help="default: from folder names")
    s.set_defaults(func=_cmd_ingest)

    s = sub.add_parser("project", help="project one trajectory into one naturalistic set")
    s.add_argument("--halfspaces", type=Path, required=True, help="one set's half-space table (Parquet)")
    s.add_argument("--reference", type=Path, required=True, help="Parquet with step, x, vx, y, vy (step 0..Ta)")
    s.add_argument("--out", type=Path, required=True, help="projected trajectory (Parquet)")
    s.add_argument("--force", action="store_true", help="replace --out even if it is not a previous projection")
    s.add_argument("--frame-skip", type=COUNT, default=1, help="enforce the set every N steps (default 1)")
    s.add_argument("--gamma", type=NON_NEGATIVE, default=defaults.GAMMA,
                   help=f"control effort weight (default {defaults.GAMMA:g})")
    s.add_argument("--dt", type=POSITIVE, default=defaults.DT, help=f"time step, s (default {defaults.DT:g})")
    s.add_argument("--mass", type=POSITIVE, default=defaults.MASS, help=f"vehicle mass (default {defaults.MASS:g})")
    s.add_argument("--time-limit", type=POSITIVE, default=defaults.TIME_LIMIT,
                   help=f"seconds (default {defaults.TIME_LIMIT:g})")
    s.add_argument("--gap", type=GAP, default=defaults.GAP,
                   help=f"relative optimality gap, in [0, 1) (default {defaults.GAP:g})")
    s.add_argument("--formulation", choices=[f.value for f in Formulation], default=defaults.FORMULATION.value,
                   help=f"scip: SCIP's tree hosting the engine; engine: the engine's own search; paper: CVXPY + SCIP, "
                        f"big-M 1000 (default {defaults.FORMULATION.value})")
    s.add_argument("--rules", choices=[r.value for r in RuleSet], default=RuleSet.NONE.value,
                   help="none: wherever the humans were (the paper's problem); road: keep the speed limits and the "
                        "stop line of --map (docs/rules.md) (default none)")
    s.add_argument("--map", type=Path, default=None, help="the set's lanelet map (CommonRoad XML), for --rules road")
    s.add_argument("--speed-limit", type=POSITIVE, default=None,
                   help="m/s wherever no sign of --map sets a limit (the recording's speedLimit); default: only the signs")
    s.add_argument("--contexts", type=Path, default=None,
                   help="Parquet table (step, context): each step's interaction context, projected into that context's "
                        "set; --halfspaces then holds one set's rows of every context (docs/interaction.md)")
    s.set_defaults(func=_cmd_project)



def _run_commands(sub) -> None:
    """The commands that run or inspect the pipeline: view, refresh, bench, closed-loop."""
    from natproj_core.projection import defaults
    from natproj_core.projection.rules import RuleSet

    s = sub.add_parser("view", help="open the run logs in the Rerun viewer")
    s.add_argument("paths", nargs="*", type=Path, help=".rrd files (default: logs/*/*.rrd)")
    s.set_defaults(func=_cmd_view)

    s = sub.add_parser("refresh", help="take new or changed recordings from a folder in, then dvc repro")
    s.add_argument("--source", type=Path, required=True, help="folder of NN_*.csv triplets (or inD/, rounD/ below it)")
    s.add_argument("--prune", action="store_true", help="also drop recordings that left the source")
    s.add_argument("--prune-all", action="store_true", help="confirm a prune that drops every recording")
    s.add_argument("--no-repro", action="store_true", help="take the data in but do not run the pipeline")
    s.add_argument("--params", type=Path, default=Path("params.yaml"))
    s.set_defaults(func=_cmd_refresh)

    s = sub.add_parser("bench", help="the roundabout runtime table: engine, scip and the paper formulation")
    s.add_argument("--baseline-time-limit", type=POSITIVE, default=defaults.BENCH_BASELINE_TIME_LIMIT,
                   help=f"seconds per paper solve (default {defaults.BENCH_BASELINE_TIME_LIMIT:g})")
    s.add_argument("--frame-skips", type=COUNT, nargs="*", help="only these frame skips (default: the grid's)")
    s.add_argument("--no-baseline", action="store_true", help="engine and scip only, no paper formulation")
    s.add_argument("--no-scaling", action="store_true", help="skip the horizon / cluster scaling table")
    s.add_argument("--no-corpus", action="store_true", help="skip the fixed corpus of hard instances")
    s.add_argument("--repeats", type=COUNT, default=defaults.BENCH_REPEATS,
                   help="runs of engine and scip per cell, alternating; the fastest of each is reported "
                        f"(default {defaults.BENCH_REPEATS})")
    s.add_argument("--params", type=Path, default=Path("params.yaml"))
    s.set_defaults(func=_cmd_bench)

    s = sub.add_parser("closed-loop", help="drive an experiment's set in a planning loop through the online Projector",
                       description="Options left out come from params.yaml's closed_loop section.")
    s.add_argument("--experiment", help="an experiment of params.yaml, e.g. roundabout")
    s.add_argument("--method", help="one of its sets, e.g. kmeans7")
    s.add_argument("--frame-skip", type=COUNT, help="enforce the set every N steps")
    s.add_argument("--rate", type=POSITIVE, help="planning calls per second; each call's deadline is 1/rate")
    s.add_argument("--reference", dest="references", nargs="+", help="the grid's references to drive (default: all)")
    s.add_argument("--horizon", type=COUNT, help="steps planned ahead at every call")
    s.add_argument("--steps", type=COUNT, help="steps driven")
    s.add_argument("--disturbance", type=NON_NEGATIVE, help="m/s^2, std of the acceleration disturbance")
    s.add_argument("--seed", type=int)
    s.add_argument("--compare-cold", action="store_true", help="also drive each loop with warm starts off")
    s.add_argument("--rules", choices=[r.value for r in RuleSet],
                   help="none: the paper's problem; road: every plan keeps the map's speed limits and stop signs")
    s.add_argument("--out", type=Path, default=Path("reports/closed_loop"), help="folder for closed_loop.json and the run log")
    s.add_argument("--force", action="store_true", help="write into --out even if it holds other files")
    s.add_argument("--params", type=Path, default=Path("params.yaml"))
    s.set_defaults(func=_cmd_closed_loop)


def _stage_command(sub) -> None:
    s = sub.add_parser("stage", help="run one pipeline stage on params.yaml (what dvc.yaml calls)")
    s.add_argument("name", choices=STAGES)
    s.add_argument("--params", type=Path, default=Path("params.yaml"))
    s.set_defaults(func=_cmd_stage)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser(stage_only=argv[:1] == ["stage"]).parse_args(argv)
    try:
        return args.func(args) or 0
    except USER_ERRORS as exc:
        print(f"natproj {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except Exception:  # a bug, not bad input: its traceback, and an exit status of its own
        traceback.print_exc()
        print(f"natproj {args.command}: internal error (the traceback above); please report it", file=sys.stderr)
        return EXIT_INTERNAL


def run() -> None:
    """The `natproj` console script: `main`, then an exit that skips the interpreter's teardown.

    Native threads of pyarrow (and of other libraries) can still be alive while CPython tears
    its modules down, and the race ends the process with SIGABRT ("terminate called without an
    active exception") after all its work is done (apache/arrow#34314). So the exit handlers run
    and the streams are flushed here, explicitly, and the process then ends at once with main's
    status: a clean exit whatever those threads are doing, and a failure still reads as one."""
    try:
        code = main()
    except SystemExit as exc:  # argparse's usage errors, --help
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    atexit._run_exitfuncs()  # what the teardown would run: solver processes, log writers, ...
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to say
            pass
    os._exit(code)


if __name__ == "__main__":
    run()

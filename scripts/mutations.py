"""The mutation check of docs/testing.md: break each guarded behaviour on purpose, in a scratch
copy of the repository, and run the tests that must catch it.

    python scripts/mutations.py            # every mutation; exit 1 if one survives
    python scripts/mutations.py --list     # the table of docs/testing.md
    python scripts/mutations.py NAME ...   # only these

A mutation is caught when its tests fail in the copy. The copy's code runs (the tests run with
the copy as working directory and PYTHONPATH), never the checkout's."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("natproj_core", "pipelines", "schemas", "tests", "maps", "params.yaml", "dvc.yaml", "pyproject.toml",
          "README.md")


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str  # the behaviour it breaks
    path: str
    old: str
    new: str
    tests: tuple[str, ...]  # pytest node ids that must fail


MUTATIONS = (
    Mutation("engine-bound-is-incumbent", "the engine reports its incumbent as the lower bound when it stops",
             "natproj_core/projection/engine.py",
             "return _finish(problem, status, search.best, min(lower, search.best_obj), nodes, start, stats=stats)",
             "return _finish(problem, status, search.best, search.best_obj, nodes, start, stats=stats)",
             ("tests/test_limits.py::test_the_engine_bound_holds_when_its_time_limit_stops_the_search",)),
    Mutation("scip-dual-bound-unused", "the SCIP host's certificate leaves out SCIP's dual bound",
             "natproj_core/projection/scip_host.py", "lower = min(dual, host.closed)",
             "lower = host.closed if np.isfinite(host.closed) else dual",
             ("tests/test_limits.py::test_the_scip_certificate_holds_under_time_limits_that_stop_mid_search",)),
    Mutation("deadline-ignored", "the online projector ignores its deadline",
             "natproj_core/projection/online.py", "limit = NO_DEADLINE if deadline is None else float(deadline)",
             "limit = NO_DEADLINE",
             ("tests/test_limits.py::test_a_deadline_that_lets_a_few_nodes_run_returns_the_warm_incumbent_and_a_valid_bound",)),
    Mutation("no-warm-start", "the online projector drops the previous plan",
             "natproj_core/projection/online.py", "warm = [seq] if seq else []", "warm = []",
             ("tests/test_limits.py::test_a_deadline_that_lets_a_few_nodes_run_returns_the_warm_incumbent_and_a_valid_bound",
              "tests/test_online.py::test_a_warm_call_finds_the_optimum_of_a_cold_one")),
    Mutation("certificate-check-off", "a solver's claim of optimality is taken without its bound",
             "natproj_core/projection/solve.py",
             "if result.status is Status.OPTIMAL and not result.gap", "if False and not result.gap",
             ("tests/test_cli_project.py::test_a_result_the_certificate_check_refuses_exits_3_and_leaves_no_out",)),
    Mutation("error-keeps-trajectory", "a result refused by the certificate keeps its trajectory",
             "natproj_core/projection/solve.py", "        result.states = result.controls = None\n", "",
             ("tests/test_cli_project.py::test_a_result_the_certificate_check_refuses_exits_3_and_leaves_no_out",)),
    Mutation("refresh-lock-off", "two refreshes may run at once",
             "natproj_core/data/refresh.py", "fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)", "pass",
             ("tests/test_refresh.py::test_lock", "tests/test_refresh.py::test_two_real_refreshes_at_once_take_the_data_in_once")),
    Mutation("refresh-under-repro", "a refresh takes data in under a running dvc repro",
             "pipelines/refresh.py", "        if running:  # new data must not go in under a running pipeline",
             "        if False:",
             ("tests/test_refresh.py::test_a_refresh_during_a_manual_repro_changes_nothing_and_says_try_later",)),
    Mutation("params-strings-as-numbers", "a number in params.yaml may be a string",
             "pipelines/params/base.py", "return rule.check(value, self.where(key), text=False)",
             "return rule.check(value, self.where(key))", ("tests/test_config.py::test_a_bad_value_names_its_key",)),
    Mutation("params-k-unchecked", "a k-means k is not checked by value",
             "natproj_core/sets/clustering.py", '        for option in ("k", "size_min", "n_init"):',
             '        for option in ("size_min", "n_init"):', ("tests/test_config.py::test_a_bad_value_names_its_key",)),
    Mutation("params-radius-unchecked", "a start set's radius may be negative",
             "pipelines/params/experiments.py",
             '        doc.number(c.get("radius"), f"{key}.circle.radius", checks.POSITIVE)\n', "",
             ("tests/test_config.py::test_a_bad_value_names_its_key",)),
    Mutation("params-duplicates-allowed", "a recording may be listed twice",
             "pipelines/params/experiments.py", "    if len(set(ids)) < len(ids):", "    if False:",
             ("tests/test_config.py::test_a_bad_value_names_its_key",)),
)


def apply(mutation: Mutation, root: Path) -> None:
    path = root / mutation.path
    text = path.read_text()
    if text.count(mutation.old) != 1:
        raise SystemExit(f"{mutation.name}: {mutation.path} holds the text to break {text.count(mutation.old)} times, "
                         "not once: update scripts/mutations.py")
    path.write_text(text.replace(mutation.old, mutation.new))


def caught(mutation: Mutation) -> tuple[bool, str]:
    """Whether the mutation's tests fail in a scratch copy that carries it, and pytest's last line."""
    with tempfile.TemporaryDirectory(prefix=f"mutation-{mutation.name}-") as tmp:
        work = Path(tmp)
        for name in COPIED:
            source = ROOT / name
            if source.is_dir():
                shutil.copytree(source, work / name, ignore=shutil.ignore_patterns("__pycache__"))
            else:
                shutil.copy(source, work / name)
        apply(mutation, work)
        env = {**os.environ, "PYTHONPATH": str(work),
               "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
        out = subprocess.run([sys.executable, "-m", "pytest", "-n", "0", "-p", "no:randomly", *mutation.tests],
                             cwd=work, env=env, capture_output=True, text=True, timeout=1800)
        last = (out.stdout.strip().splitlines() or [""])[-1]
        return out.returncode not in (0, 5), last


def table() -> str:
    lines = ["| mutation | what it breaks | where | tests that catch it |", "|---|---|---|---|"]
    for m in MUTATIONS:
        tests = "<br>".join(f"`{t}`" for t in m.tests)
        lines.append(f"| `{m.name}` | {m.what} | `{m.path}` | {tests} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="only these mutations (default: all)")
    p.add_argument("--list", action="store_true", help="print the table of docs/testing.md and stop")
    a = p.parse_args(argv)
    if a.list:
        print(table())
        return 0
    unknown = set(a.names) - {m.name for m in MUTATIONS}
    if unknown:
        p.error(f"unknown mutation(s): {', '.join(sorted(unknown))}")
    survived = []
    for m in MUTATIONS:
        if a.names and m.name not in a.names:
            continue
        ok, last = caught(m)
        print(f"{'caught  ' if ok else 'SURVIVED'} {m.name}: {last}", flush=True)
        if not ok:
            survived.append(m.name)
    if survived:
        print(f"{len(survived)} mutation(s) survived: {', '.join(survived)}")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())

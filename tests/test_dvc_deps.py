"""dvc.yaml lists, for every stage, all project code the stage runs (so that DVC re-runs it when
that code changes): its pipelines module and every project module that one imports, transitively."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("natproj_core", "pipelines", "schemas")
ENTRY = "pipelines/cli.py"  # `natproj stage NAME` runs through the command line module


def _module_file(name: str) -> Path | None:
    if name.split(".")[0] not in PACKAGES:
        return None
    path = ROOT.joinpath(*name.split("."))
    if path.with_suffix(".py").exists():
        return path.with_suffix(".py")
    if (path / "__init__.py").exists():
        return path / "__init__.py"
    return None


def _type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"


def _walk(tree: ast.AST):
    """Every node, except what `if TYPE_CHECKING:` guards (it never runs)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        todo += [c for c in ast.iter_child_nodes(node) if not _type_checking(c)]


def _imports(path: Path, top_level_only: bool = False) -> set[Path]:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else _walk(tree)
    found = set()
    for node in nodes:
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            for k in range(1, len(name.split(".")) + 1):  # a package's __init__ runs too
                f = _module_file(".".join(name.split(".")[:k]))
                if f is not None:
                    found.add(f)
    return found


def stage_code(stage: str) -> set[str]:
    """Every project file `natproj stage <stage>` imports, transitively (as repository paths)."""
    todo = {ROOT / "pipelines" / f"{stage}.py"} | _imports(ROOT / ENTRY, top_level_only=True)
    seen: set[Path] = set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        todo |= _imports(f) - seen
    return {str(f.relative_to(ROOT)) for f in seen | {ROOT / ENTRY}}


SECTION_ORDER = ("simulate", "ingest", "select", "context", "experiments", "natset", "project", "closed_loop", "logs")


def stage_params(stage: str) -> list[str]:
    """The params.yaml sections the stage reads: one `pipelines/params/<section>.py` each."""
    code = stage_code(stage)
    return [s for s in SECTION_ORDER if f"pipelines/params/{s}.py" in code]


def _covered(path: str, deps: list[str]) -> bool:
    return any(path == d or path.startswith(d.rstrip("/") + "/") for d in deps)


def test_every_stage_depends_on_exactly_the_code_it_runs():
    """No code a stage runs is missing from its deps, and no code it does not run is there."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    missing, extra = {}, {}
    for name, stage in stages.items():
        assert stage["cmd"] == f"natproj stage {name}", name
        deps = [d for d in stage.get("deps", []) if isinstance(d, str)]
        code = stage_code(name)
        lacking = sorted(p for p in code if not _covered(p, deps))
        listed = sorted(d for d in deps if d.split("/")[0] in PACKAGES and d not in code)
        if lacking:
            missing[name] = lacking
        if listed:
            extra[name] = listed
    assert not missing, f"dvc.yaml misses code dependencies: {missing}"
    assert not extra, f"dvc.yaml lists code the stage does not run: {extra}"


def test_the_early_stages_do_not_run_the_sets_or_the_solvers():
    """Clustering and solver code are natset's and project's: simulate, ingest, select and slice
    never import them (so an edit there leaves the twin and the data alone)."""
    for stage in ("simulate", "ingest", "select", "slice"):
        code = stage_code(stage)
        assert not {p for p in code if p.startswith(("natproj_core/sets/", "natproj_core/projection/engine",
                                                     "natproj_core/projection/scip_host"))}, stage
    assert not {p for p in stage_code("natset") if p.startswith("natproj_core/twin/")}


def test_every_stage_lists_exactly_the_params_sections_it_reads():
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    listed = {name: stage.get("params", []) for name, stage in stages.items()}
    assert listed == {name: stage_params(name) for name in stages}
    assert "project" not in listed["slice"] and "natset" not in listed["select"]


@pytest.mark.parametrize("stage", ["simulate", "select", "natset", "report"])
def test_a_stage_imports_no_project_module_its_deps_leave_out(stage):
    """What `natproj stage NAME` imports when it starts, seen in a fresh interpreter, is within the
    code its deps list (the static walk above also sees the imports inside functions)."""
    script = ("import sys; from pipelines.cli import parser; parser(stage_only=True); "
              f"import pipelines.{stage}; print('\\n'.join(m.__file__ for m in list(sys.modules.values()) "
              "if getattr(m, '__file__', None)))")
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    loaded = {str(Path(f).resolve().relative_to(ROOT)) for f in out.stdout.split() if Path(f).resolve().is_relative_to(ROOT)}
    project = {f for f in loaded if f.split("/")[0] in PACKAGES}
    assert project and project <= stage_code(stage), sorted(project - stage_code(stage))


def test_the_check_sees_an_import_inside_a_function():
    """The project stage imports the solvers inside its functions; they must still count."""
    code = stage_code("project")
    assert {"natproj_core/projection/solve.py", "natproj_core/projection/scip_host.py", "schemas/tables.py",
            "pipelines/project.py"} <= code


def test_dvc_lock_is_not_git_ignored():
    """`dvc repro` refuses to run when git ignores dvc.lock; the lock stays untracked instead."""
    ignored = [line.strip() for line in (ROOT / ".gitignore").read_text().splitlines()]
    assert not {"dvc.lock", "/dvc.lock", "*.lock"} & set(ignored)


def rewrite(path: Path = ROOT / "dvc.yaml") -> None:
    """Replace each stage's code dependencies and params sections in dvc.yaml by the current ones,
    keeping its data dependencies and everything else as written (`python -m tests.test_dvc_deps`)."""
    lines, out, stage, i = path.read_text().split("\n"), [], None, 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("  ") and not line.startswith("   ") and line.endswith(":"):
            stage = line.strip()[:-1]
        out.append(line)
        i += 1
        if line == "    deps:" and stage:
            data = []
            while i < len(lines) and lines[i].startswith("      - "):
                dep = lines[i][len("      - "):]
                if dep.split("/")[0] not in PACKAGES:
                    data.append(dep)
                i += 1
            out += [f"      - {d}" for d in data + sorted(stage_code(stage))]
        elif line == "    params:" and stage:
            while i < len(lines) and lines[i].startswith("      - "):
                i += 1
            out += [f"      - {s}" for s in stage_params(stage)]
    path.write_text("\n".join(out))


if __name__ == "__main__":
    rewrite()

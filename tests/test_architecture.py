"""The layers of docs/architecture.md: imports run one way, and the library never reaches up."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Package -> the packages it may import (docs/architecture.md's picture).
ALLOWED = {
    "natproj_core.common": set(),
    "natproj_core.data": {"natproj_core.common"},
    "natproj_core.sets": {"natproj_core.common"},
    "natproj_core.twin": {"natproj_core.common", "natproj_core.data"},
    "natproj_core.rules": {"natproj_core.common", "natproj_core.data"},
    "natproj_core.projection": {"natproj_core.common", "natproj_core.data", "natproj_core.sets"},
    "schemas": {"natproj_core.projection"},  # the Status enum, for the doc of the status column
}


def _package(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] == "natproj_core" and len(parts) > 1:
        return ".".join(parts[:2])
    return parts[0] if parts[0] in ("pipelines", "schemas") else None


def imported_packages(package: str) -> dict[str, set[str]]:
    """For each file of `package`, the project packages it imports (anywhere in the file)."""
    found = {}
    for path in sorted((ROOT / package.replace(".", "/")).rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        found[str(path.relative_to(ROOT))] = {p for p in map(_package, names) if p and p != package}
    return found


def test_imports_follow_the_layers():
    wrong = {f: sorted(used - ALLOWED[package]) for package in ALLOWED
             for f, used in imported_packages(package).items() if used - ALLOWED[package]}
    assert not wrong, f"imports against docs/architecture.md: {wrong}"


def test_every_library_package_has_a_layer():
    packages = {f"natproj_core.{p.name}" for p in (ROOT / "natproj_core").iterdir() if (p / "__init__.py").exists()}
    assert packages == {p for p in ALLOWED if p.startswith("natproj_core.")}
    assert [p.name for p in (ROOT / "natproj_core").glob("*.py")] == ["__init__.py"], "library code lives in a package"

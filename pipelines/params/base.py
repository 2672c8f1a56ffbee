"""The shared part of reading params.yaml: the document, its top-level keys, and the checks of
keys, numbers, files and flags that name the key path and the value when they refuse."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import yaml

from natproj_core.common import checks
from natproj_core.common.errors import InputError

if TYPE_CHECKING:  # the sections' own types; importing them here would make every stage depend on every check
    from natproj_core.data.context import ContextRules
    from pipelines.params.closed_loop import ClosedLoopSpec
    from pipelines.params.experiments import Experiment
    from pipelines.params.logs import LogsConfig
    from pipelines.params.natset import NatsetConfig
    from pipelines.params.project import ProjectConfig
    from pipelines.params.select import SelectConfig
    from pipelines.params.simulate import SimRecording

# Top-level key -> the keys it may hold (None: any key, checked by the section's reader).
SECTIONS: dict[str, frozenset[str] | None] = {
    "simulate": frozenset({"recordings"}), "ingest": frozenset({"raw_dir"}),
    "select": frozenset({"rate", "min_travel"}), "experiments": None,
    "natset": frozenset({"seed", "min_width", "coverage_methods", "methods"}), "project": None, "logs": frozenset({"enabled", "maps"}),
    "closed_loop": None, "context": None,
}
REQUIRED = ("simulate", "ingest", "select", "experiments", "natset")
DATASETS = ("inD", "rounD")
FRAME_RATE = 25.0  # Hz, of every inD / rounD recording: select.rate frames make one step dt


class ParamsError(InputError):
    """params.yaml breaks its contract; the message names the file and the key."""


@dataclass(frozen=True)
class Document:
    """params.yaml as read: its path (for messages) and its top-level mapping, keys checked."""

    path: Path
    data: Mapping[str, Any]

    @classmethod
    def read(cls, path: str | Path) -> Document:
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ParamsError(f"{path}: cannot read ({exc})") from exc
        keys(data, SECTIONS, str(path))
        for key in REQUIRED:
            if key not in data:
                raise ParamsError(f"{path}: missing key {key!r}")
        return cls(path, data)

    def where(self, key: str) -> str:
        return f"{self.path}: {key}"

    def section(self, name: str) -> Mapping[str, Any]:
        """The section's mapping ({} when absent or empty), its keys checked when they are fixed."""
        spec = self.data.get(name) or {}
        allowed = SECTIONS[name]
        return keys(spec, spec if allowed is None else allowed, self.where(name))

    def number(self, value, key: str, rule: checks.Range):
        """`value` of params key `key` (dotted) checked against `rule`."""
        if value is None:
            raise ParamsError(f"{self.where(key)}: missing")
        try:  # a YAML number, not a string that looks like one
            return rule.check(value, self.where(key), text=False)
        except InputError as exc:
            raise ParamsError(str(exc)) from None

    def file(self, value, key: str) -> str:
        if not isinstance(value, str) or not Path(value).is_file():
            raise ParamsError(f"{self.where(key)}: {value!r} is not a file")
        return value

    def flag(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            raise ParamsError(f"{self.where(key)}: {value!r} is not true or false")
        return value

    def point(self, value, key: str) -> tuple[float, float]:
        """An [x, y] pair of finite numbers."""
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise ParamsError(f"{self.where(key)}: {value!r} is not an [x, y] pair")
        return self.number(value[0], key, checks.FINITE), self.number(value[1], key, checks.FINITE)

    def points(self, value, key: str, least: int = 1) -> tuple[tuple[float, float], ...]:
        """A list of at least `least` [x, y] pairs of finite numbers."""
        if not isinstance(value, (list, tuple)) or len(value) < least or not all(
                isinstance(p, (list, tuple)) and len(p) == 2 for p in value):
            raise ParamsError(f"{self.where(key)}: {value!r} is not a list of at least {least} [x, y] pairs")
        return tuple(self.point(p, key) for p in value)

    def text(self, value, key: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or (choices is not None and value not in choices):
            what = f"one of {', '.join(choices)}" if choices else "a string"
            raise ParamsError(f"{self.where(key)}: {value!r} is not {what}")
        return value


def keys(spec, allowed, where: str) -> Mapping:
    """`spec` if it is a mapping whose keys are all in `allowed`; a ParamsError naming the others."""
    if not isinstance(spec, Mapping):
        raise ParamsError(f"{where}: expected a mapping, got {spec!r}")
    unknown = set(spec) - set(allowed)
    if unknown:
        raise ParamsError(f"{where}: unknown key(s) {', '.join(sorted(map(str, unknown)))} "
                          f"(allowed: {', '.join(sorted(map(str, allowed)))})")
    return spec


def build(cls, spec: Mapping[str, Any], where: str):
    """A dataclass from a params mapping: unknown keys and a constructor's refusal name `where`."""
    keys(spec, {f.name for f in fields(cls)}, where)
    try:
        return cls(**spec)
    except (TypeError, InputError) as exc:
        raise ParamsError(f"{where}: {exc}") from exc


@dataclass(frozen=True)
class Params:
    """The sections a stage read; a section it did not read is None (reading it is a bug)."""

    path: Path
    simulations: tuple[SimRecording, ...] | None = None
    raw_dir: Path | None = None
    select: SelectConfig | None = None
    experiments: Mapping[str, Experiment] = field(default_factory=dict)
    natset: NatsetConfig | None = None
    project: ProjectConfig | None = None
    logs: LogsConfig | None = None
    closed_loop: ClosedLoopSpec | None = None  # also None when params.yaml has no closed_loop section
    context: ContextRules | None = None

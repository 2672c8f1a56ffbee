"""params.yaml as frozen, typed configs; unknown or missing keys are errors that name the key."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import yaml

from natproj_core.errors import InputError
from natproj_core.formulation import DEFAULT_FORMULATION, formulation
from natproj_core.tasks import Region, TaskFilter


class ParamsError(InputError):
    """params.yaml breaks its contract; the message names the file and the key."""


def _build(cls, spec: Mapping[str, Any], where: str):
    if not isinstance(spec, Mapping):
        raise ParamsError(f"{where}: expected a mapping, got {spec!r}")
    names = {f.name for f in fields(cls)}
    unknown = set(spec) - names
    if unknown:
        raise ParamsError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} (allowed: {', '.join(sorted(names))})")
    try:
        return cls(**spec)
    except (TypeError, InputError) as exc:
        raise ParamsError(f"{where}: {exc}") from exc


@dataclass(frozen=True)
class SimRecording:
    dataset: str
    recording_id: int
    location_id: int
    map: str
    duration: float = 600.0
    seed: int = 0
    arrivals_per_minute: float = 6.0


@dataclass(frozen=True)
class Method:
    strategy: str
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ReferenceSpec:
    kind: str  # "straight": constant velocity from the start; "polyline": along waypoints
    waypoints: tuple[tuple[float, float], ...] = ()
    speed: float | None = None


@dataclass(frozen=True)
class ProjectConfig:
    formulation: str = DEFAULT_FORMULATION.value
    time_limit: float = 20.0
    gap: float = 1e-4
    gamma: float = 0.1
    mass: float = 1.0
    dt: float = 0.08
    steps: int = 150

    def __post_init__(self):
        formulation(self.formulation)  # an InputError naming the known ones


@dataclass(frozen=True)
class Experiment:
    name: str
    dataset: str
    recordings: tuple[int, ...]
    map: str
    start_set: Mapping[str, Any]
    end_set: Mapping[str, Any] | None
    methods: Mapping[str, Method]
    frame_skips: tuple[int, ...] = (1,)
    references: Mapping[str, ReferenceSpec] = field(default_factory=dict)

    def task(self, rate: int, min_travel: float) -> TaskFilter:
        start = Region.from_params(self.start_set)
        if start is None:
            raise ParamsError(f"experiments.{self.name}.start_set: a start set is required")
        return TaskFilter(start, Region.from_params(self.end_set), rate=rate, min_travel=min_travel)


@dataclass(frozen=True)
class Params:
    raw_dir: Path
    simulations: tuple[SimRecording, ...]
    rate: int
    min_travel: float
    experiments: Mapping[str, Experiment]
    natset_seed: int = 0
    min_width: float = 0.1
    project: ProjectConfig = ProjectConfig()
    logs: bool = True
    location_maps: Mapping[tuple[str, int], str] = field(default_factory=dict)


def load_params(path: str | Path = "params.yaml") -> Params:
    path = Path(path)
    try:
        p = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParamsError(f"{path}: cannot read ({exc})") from exc
    try:
        sims = tuple(
            _build(SimRecording, r, f"{path}: simulate.recordings[{i}]")
            for i, r in enumerate(p["simulate"]["recordings"])
        )
        methods_by_exp = p["natset"].get("methods", {})
        grid_by_exp = p.get("project", {}).get("grid", {})
        experiments = {}
        for name, e in p["experiments"].items():
            where = f"{path}: experiments.{name}"
            if name not in methods_by_exp:
                raise ParamsError(f"{path}: natset.methods.{name}: every experiment needs its methods")
            methods = {
                m: Method(spec["strategy"], {k: v for k, v in spec.items() if k != "strategy"})
                for m, spec in methods_by_exp[name].items()
            }
            grid = grid_by_exp.get(name, {})
            refs = {
                r: _build(ReferenceSpec, {**spec, "waypoints": tuple(map(tuple, spec.get("waypoints", ())))},
                          f"{path}: project.grid.{name}.references.{r}")
                for r, spec in grid.get("references", {}).items()
            }
            e = {**e, "recordings": tuple(e["recordings"]), "end_set": e.get("end_set"), "references": refs,
                 "frame_skips": tuple(grid.get("frame_skips", (1,))), "methods": methods, "name": name}
            experiments[name] = _build(Experiment, e, where)
        return Params(
            raw_dir=Path(p["ingest"]["raw_dir"]),
            simulations=sims,
            rate=int(p["select"]["rate"]),
            min_travel=float(p["select"]["min_travel"]),
            experiments=experiments,
            natset_seed=int(p["natset"]["seed"]),
            min_width=float(p["natset"]["min_width"]),
            logs=bool(p.get("logs", {}).get("enabled", True)),
            location_maps={(ds, int(loc)): m for ds, locs in p.get("logs", {}).get("maps", {}).items()
                           for loc, m in locs.items()},
            project=_build(ProjectConfig, {k: v for k, v in p.get("project", {}).items() if k != "grid"},
                           f"{path}: project"),
        )
    except KeyError as exc:
        raise ParamsError(f"{path}: missing key {exc}") from exc

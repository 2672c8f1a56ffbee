"""params.yaml as frozen, typed configs; unknown or missing keys are errors that name the key."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import yaml

from natproj_core.common import checks
from natproj_core.projection.closed_loop import LoopConfig
from natproj_core.sets.clustering import make_strategy
from natproj_core.common.errors import InputError
from natproj_core.sets.hulls import MIN_WIDTH
from natproj_core.projection.formulation import DEFAULT_FORMULATION, formulation
from natproj_core.data.tasks import Region, TaskFilter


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


REFERENCE_KINDS = ("straight", "polyline")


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
class ClosedLoopSpec:
    """Stage closed_loop: which set the online Projector drives the grid's references through."""

    experiment: str = "roundabout"
    method: str = "kmeans7"
    frame_skip: int = 1
    references: tuple[str, ...] = ()  # the grid's references to drive; () is all of the experiment's
    loop: LoopConfig = LoopConfig()
    compare_cold: bool = False  # also drive each loop with warm starts off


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
    min_width: float = MIN_WIDTH
    project: ProjectConfig = ProjectConfig()
    logs: bool = True
    location_maps: Mapping[tuple[str, int], str] = field(default_factory=dict)
    closed_loop: ClosedLoopSpec | None = None  # None: params.yaml has no closed_loop section


SECTIONS = {  # top-level key -> the keys it may hold (None: any key, checked where it is read)
    "simulate": {"recordings"}, "ingest": {"raw_dir"}, "select": {"rate", "min_travel"}, "experiments": None,
    "natset": {"seed", "min_width", "methods"}, "project": {f.name for f in fields(ProjectConfig)} | {"grid"},
    "logs": {"enabled", "maps"},
    "closed_loop": {f.name for f in fields(ClosedLoopSpec) if f.name != "loop"} | {f.name for f in fields(LoopConfig)},
}
REQUIRED = ("simulate", "ingest", "select", "experiments", "natset")
DATASETS = ("inD", "rounD")
FRAME_RATE = 25.0  # Hz, of every inD / rounD recording: select.rate frames make one step dt
NUMBERS = {  # key -> what its value must be
    "select.rate": checks.COUNT, "select.min_travel": checks.NON_NEGATIVE,
    "natset.seed": checks.ANY_INT, "natset.min_width": checks.POSITIVE,
    "project.time_limit": checks.POSITIVE, "project.gap": checks.GAP, "project.gamma": checks.NON_NEGATIVE,
    "project.mass": checks.POSITIVE, "project.dt": checks.POSITIVE, "project.steps": checks.COUNT,
    "closed_loop.frame_skip": checks.COUNT, "closed_loop.rate": checks.POSITIVE, "closed_loop.horizon": checks.COUNT,
    "closed_loop.steps": checks.COUNT, "closed_loop.disturbance": checks.NON_NEGATIVE, "closed_loop.seed": checks.ANY_INT,
}
SIM_NUMBERS = {"recording_id": checks.INDEX, "location_id": checks.INDEX, "duration": checks.POSITIVE,
               "seed": checks.ANY_INT, "arrivals_per_minute": checks.POSITIVE}


def _keys(spec, allowed, where: str) -> Mapping:
    if not isinstance(spec, Mapping):
        raise ParamsError(f"{where}: expected a mapping, got {spec!r}")
    unknown = set(spec) - set(allowed)
    if unknown:
        raise ParamsError(f"{where}: unknown key(s) {', '.join(sorted(map(str, unknown)))} "
                          f"(allowed: {', '.join(sorted(allowed))})")
    return spec


def _number(value, key: str, path: Path, rule=None):
    """`value` of params key `key` (dotted) checked against its rule (NUMBERS[key] by default)."""
    where = f"{path}: {key}"
    if value is None:
        raise ParamsError(f"{where}: missing")
    try:
        return (rule or NUMBERS[key]).check(value, where)
    except InputError as exc:
        raise ParamsError(str(exc)) from None


def _file(value, where: str) -> str:
    if not isinstance(value, str) or not Path(value).is_file():
        raise ParamsError(f"{where}: {value!r} is not a file")
    return value


def _region(spec, where: str, required: bool):
    if spec is None and required:
        raise ParamsError(f"{where}: a start set is required")
    try:
        Region.from_params(spec)
    except (InputError, KeyError, TypeError, ValueError) as exc:
        raise ParamsError(f"{where}: {exc}") from None
    return spec


def load_params(path: str | Path = "params.yaml") -> Params:
    """params.yaml, checked whole when it is read: every key known, every value of its type and
    range, and the sections agreeing with each other; a ParamsError names the key otherwise."""
    path = Path(path)
    try:
        p = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParamsError(f"{path}: cannot read ({exc})") from exc
    _keys(p, SECTIONS, str(path))
    for key in REQUIRED:
        if key not in p:
            raise ParamsError(f"{path}: missing key {key!r}")
    sections = {k: _keys(p.get(k) or {}, SECTIONS[k], f"{path}: {k}") if SECTIONS[k] else p.get(k) or {}
                for k in SECTIONS}
    sim, select_, natset, project, logs = (sections[k] for k in ("simulate", "select", "natset", "project", "logs"))
    sims = []
    for i, r in enumerate(sim.get("recordings") or []):
        where = f"{path}: simulate.recordings[{i}]"
        built = _build(SimRecording, r, where)
        for key, rule in SIM_NUMBERS.items():
            _number(getattr(built, key), f"simulate.recordings[{i}].{key}", path, rule)
        if built.dataset not in DATASETS:
            raise ParamsError(f"{where}.dataset: {built.dataset!r} is not one of {', '.join(DATASETS)}")
        _file(built.map, f"{where}.map")
        sims.append(built)
    rate = _number(select_.get("rate"), "select.rate", path)
    min_travel = _number(select_.get("min_travel"), "select.min_travel", path)
    cfg = _build(ProjectConfig, {k: v for k, v in project.items() if k != "grid"}, f"{path}: project")
    for f in fields(ProjectConfig):
        if f"project.{f.name}" in NUMBERS:
            _number(getattr(cfg, f.name), f"project.{f.name}", path)
    if abs(cfg.dt * FRAME_RATE - rate) > 1e-9:
        raise ParamsError(f"{path}: project.dt is {cfg.dt:g} s, but select.rate {rate} at {FRAME_RATE:g} Hz makes "
                          f"steps of {rate / FRAME_RATE:g} s")
    experiments_spec = _keys(sections["experiments"], sections["experiments"], f"{path}: experiments")
    if not experiments_spec:
        raise ParamsError(f"{path}: experiments: at least one experiment is needed")
    methods_by_exp = _keys(natset.get("methods") or {}, experiments_spec, f"{path}: natset.methods")
    grid_by_exp = _keys(project.get("grid") or {}, experiments_spec, f"{path}: project.grid")
    experiments = {}
    for name, e in experiments_spec.items():
        where = f"{path}: experiments.{name}"
        e = _keys(e, {f.name for f in fields(Experiment)} - {"name", "methods", "frame_skips", "references"}, where)
        if name not in methods_by_exp or not methods_by_exp[name]:
            raise ParamsError(f"{path}: natset.methods.{name}: every experiment needs its methods")
        methods = {}
        for m, spec in _keys(methods_by_exp[name], methods_by_exp[name], f"{path}: natset.methods.{name}").items():
            spec = _keys(spec, spec, f"{path}: natset.methods.{name}.{m}")
            options = {k: v for k, v in spec.items() if k != "strategy"}
            try:
                make_strategy(spec.get("strategy"), **options)
            except InputError as exc:
                raise ParamsError(f"{path}: natset.methods.{name}.{m}: {exc}") from None
            methods[m] = Method(spec["strategy"], options)
        grid = _keys(grid_by_exp.get(name) or {}, {"frame_skips", "references"}, f"{path}: project.grid.{name}")
        skips = grid.get("frame_skips", [1])
        if not isinstance(skips, list) or not skips:
            raise ParamsError(f"{path}: project.grid.{name}.frame_skips: a non-empty list of frame skips is needed")
        skips = tuple(_number(s, f"project.grid.{name}.frame_skips", path, checks.COUNT) for s in skips)
        refs = {}
        for r, spec in (grid.get("references") or {}).items():
            rwhere = f"{path}: project.grid.{name}.references.{r}"
            spec = _keys(spec, {f.name for f in fields(ReferenceSpec)}, rwhere)
            ref = _build(ReferenceSpec, {**spec, "waypoints": tuple(map(tuple, spec.get("waypoints", ())))}, rwhere)
            if ref.kind not in REFERENCE_KINDS or (ref.kind == "polyline" and not ref.waypoints):
                raise ParamsError(f"{rwhere}: kind {ref.kind!r} is not one of {', '.join(REFERENCE_KINDS)}"
                                  if ref.kind not in REFERENCE_KINDS else f"{rwhere}: a polyline needs waypoints")
            if ref.speed is not None:
                _number(ref.speed, f"project.grid.{name}.references.{r}.speed", path, checks.POSITIVE)
            refs[r] = ref
        if "dataset" in e and e["dataset"] not in DATASETS:
            raise ParamsError(f"{where}.dataset: {e['dataset']!r} is not one of {', '.join(DATASETS)}")
        recordings = e.get("recordings")
        if not isinstance(recordings, list) or not recordings:
            raise ParamsError(f"{where}.recordings: a non-empty list of recording ids is needed")
        recordings = tuple(_number(r, f"experiments.{name}.recordings", path, checks.INDEX) for r in recordings)
        _file(e.get("map"), f"{where}.map")
        _region(e.get("start_set"), f"{where}.start_set", required=True)
        _region(e.get("end_set"), f"{where}.end_set", required=False)
        e = {**e, "recordings": recordings, "end_set": e.get("end_set"), "references": refs,
             "frame_skips": skips, "methods": methods, "name": name}
        experiments[name] = _build(Experiment, e, where)
    maps = _keys(logs.get("maps") or {}, DATASETS, f"{path}: logs.maps")
    enabled = logs.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ParamsError(f"{path}: logs.enabled: {enabled!r} is not true or false")
    closed_loop = _closed_loop(sections["closed_loop"], experiments, cfg, path)
    if "raw_dir" not in sections["ingest"]:
        raise ParamsError(f"{path}: ingest.raw_dir: missing")
    return Params(
        raw_dir=Path(sections["ingest"]["raw_dir"]),
        simulations=tuple(sims),
        rate=rate,
        min_travel=min_travel,
        experiments=experiments,
        natset_seed=_number(natset.get("seed", 0), "natset.seed", path),
        min_width=_number(natset.get("min_width", MIN_WIDTH), "natset.min_width", path),
        logs=enabled,
        location_maps={(ds, _number(loc, f"logs.maps.{ds}", path, checks.INDEX)): _file(m, f"{path}: logs.maps.{ds}.{loc}")
                       for ds, locs in maps.items() for loc, m in (locs or {}).items()},
        project=cfg,
        closed_loop=closed_loop,
    )


def _closed_loop(spec: Mapping, experiments: Mapping[str, Experiment], project: ProjectConfig,
                 path: Path) -> ClosedLoopSpec | None:
    """The closed_loop section; the loop drives project.steps steps unless it says otherwise."""
    if not spec:
        return None
    where = f"{path}: closed_loop"
    loop_keys = {f.name for f in fields(LoopConfig)}
    numbers = {k: _number(v, f"closed_loop.{k}", path) for k, v in spec.items() if f"closed_loop.{k}" in NUMBERS}
    loop = LoopConfig(**{"steps": project.steps, **{k: v for k, v in numbers.items() if k in loop_keys}})
    built = _build(ClosedLoopSpec, {**{k: v for k, v in spec.items() if k not in loop_keys}, **{
        k: v for k, v in numbers.items() if k not in loop_keys}, "loop": loop}, where)
    if built.experiment not in experiments:
        raise ParamsError(f"{where}.experiment: {built.experiment!r} is not an experiment "
                          f"(experiments: {', '.join(experiments)})")
    exp = experiments[built.experiment]
    if built.method not in exp.methods:
        raise ParamsError(f"{where}.method: {built.method!r} is not a method of {built.experiment} "
                          f"(natset.methods.{built.experiment}: {', '.join(exp.methods)})")
    refs = tuple(spec.get("references") or ())
    unknown = [r for r in refs if r not in exp.references]
    if unknown or (not refs and not exp.references):
        raise ParamsError(f"{where}.references: {unknown[0]!r} is not a reference of {built.experiment} "
                          f"(project.grid.{built.experiment}.references: {', '.join(exp.references) or 'none'})"
                          if unknown else f"{where}: experiment {built.experiment} has no references to drive")
    if not isinstance(built.compare_cold, bool):
        raise ParamsError(f"{where}.compare_cold: {built.compare_cold!r} is not true or false")
    return ClosedLoopSpec(built.experiment, built.method, built.frame_skip, refs, loop, built.compare_cold)

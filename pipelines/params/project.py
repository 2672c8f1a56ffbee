"""Section `project`: the solver's settings and, per experiment, the grid's frame skips and
references."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from enum import StrEnum
from typing import Mapping

from natproj_core.common import checks
from natproj_core.projection import defaults
from natproj_core.projection.formulation import Formulation
from natproj_core.projection.rules import RuleSet
from pipelines.params.base import FRAME_RATE, Document, ParamsError, build, keys
from pipelines.params.experiments import Experiment
from pipelines.params.select import SelectConfig


class ReferenceKind(StrEnum):
    STRAIGHT = "straight"  # constant velocity from the start
    POLYLINE = "polyline"  # along waypoints


@dataclass(frozen=True)
class ReferenceSpec:
    kind: ReferenceKind
    waypoints: tuple[tuple[float, float], ...] = ()
    speed: float | None = None  # m/s along a polyline; None: the start's speed


@dataclass(frozen=True)
class ProjectConfig:
    formulation: str = defaults.FORMULATION.value
    time_limit: float = defaults.TIME_LIMIT
    gap: float = defaults.GAP
    gamma: float = defaults.GAMMA
    mass: float = defaults.MASS
    dt: float = defaults.DT
    steps: int = 150  # Ta of every reference (an experiment's own `steps` in its grid overrides it)
    rules: tuple[RuleSet, ...] = (RuleSet.NONE,)  # the grid solves every cell once per rule set


NUMBERS = {"time_limit": checks.POSITIVE, "gap": checks.GAP, "gamma": checks.NON_NEGATIVE, "mass": checks.POSITIVE,
           "dt": checks.POSITIVE, "steps": checks.COUNT}
GRID = frozenset({"frame_skips", "references", "steps"})


def read(doc: Document, experiments: Mapping[str, Experiment],
         select: SelectConfig) -> tuple[ProjectConfig, dict[str, Experiment]]:
    """The solver's settings, and the experiments with their frame skips and references."""
    spec = doc.section("project")
    keys(spec, {f.name for f in fields(ProjectConfig)} | {"grid"}, doc.where("project"))
    given = {k: doc.number(v, f"project.{k}", NUMBERS[k]) for k, v in spec.items() if k in NUMBERS}
    if "formulation" in spec:
        given["formulation"] = doc.text(spec["formulation"], "project.formulation",
                                        tuple(f.value for f in Formulation))
    if "rules" in spec:
        given["rules"] = _rule_sets(doc, spec["rules"])
    config = ProjectConfig(**given)
    if abs(config.dt - select.dt) > 1e-9:
        raise ParamsError(f"{doc.path}: project.dt is {config.dt:g} s, but select.rate {select.rate} at "
                          f"{FRAME_RATE:g} Hz makes steps of {select.dt:g} s")
    grid = keys(spec.get("grid") or {}, experiments, doc.where("project.grid"))
    return config, {name: _grid(doc, exp, grid.get(name) or {}) for name, exp in experiments.items()}


def _rule_sets(doc: Document, spec) -> tuple[RuleSet, ...]:
    names = tuple(r.value for r in RuleSet)
    if not isinstance(spec, list) or not spec:
        raise ParamsError(f"{doc.where('project.rules')}: a non-empty list of rule sets ({', '.join(names)}) is needed")
    sets = tuple(RuleSet(doc.text(r, "project.rules", names)) for r in spec)
    if len(set(sets)) < len(sets):
        raise ParamsError(f"{doc.where('project.rules')}: {list(spec)} lists a rule set twice")
    return sets


def _grid(doc: Document, exp: Experiment, spec) -> Experiment:
    key = f"project.grid.{exp.name}"
    spec = keys(spec, GRID, doc.where(key))
    skips = spec.get("frame_skips", [1])
    if not isinstance(skips, list) or not skips:
        raise ParamsError(f"{doc.where(f'{key}.frame_skips')}: a non-empty list of frame skips is needed")
    skips = tuple(doc.number(s, f"{key}.frame_skips", checks.COUNT) for s in skips)
    if len(set(skips)) < len(skips):
        raise ParamsError(f"{doc.where(f'{key}.frame_skips')}: {list(skips)} lists a frame skip twice")
    refs = keys(spec.get("references") or {}, spec.get("references") or {}, doc.where(f"{key}.references"))
    steps = doc.number(spec["steps"], f"{key}.steps", checks.COUNT) if "steps" in spec else None
    return replace(exp, frame_skips=skips, steps=steps,
                   references={str(r): _reference(doc, f"{key}.references.{r}", s) for r, s in refs.items()})


def _reference(doc: Document, key: str, spec) -> ReferenceSpec:
    spec = dict(keys(spec, {f.name for f in fields(ReferenceSpec)}, doc.where(key)))
    kinds = tuple(k.value for k in ReferenceKind)
    if not isinstance(spec.get("kind"), str) or spec["kind"] not in kinds:
        raise ParamsError(f"{doc.where(key)}: kind {spec.get('kind')!r} is not one of {', '.join(kinds)}")
    spec["kind"] = ReferenceKind(spec["kind"])
    if spec["kind"] is ReferenceKind.POLYLINE:
        if not spec.get("waypoints"):
            raise ParamsError(f"{doc.where(key)}: a polyline needs waypoints")
        spec["waypoints"] = doc.points(spec["waypoints"], f"{key}.waypoints")
    elif spec.get("waypoints"):
        raise ParamsError(f"{doc.where(key)}: a straight reference takes no waypoints")
    if spec.get("speed") is not None:
        spec["speed"] = doc.number(spec["speed"], f"{key}.speed", checks.POSITIVE)
    return build(ReferenceSpec, spec, doc.where(key))

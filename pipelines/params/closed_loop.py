"""Section `closed_loop`: which set the online Projector drives the grid's references through,
under which rules, and the planning loop's settings; `also` lists more loops, each with the
section's settings unless it says otherwise."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

from natproj_core.common import checks
from natproj_core.projection.closed_loop import LoopConfig
from natproj_core.projection.rules import RuleSet
from pipelines.params.base import Document, ParamsError, keys
from pipelines.params.experiments import Experiment
from pipelines.params.project import ProjectConfig


@dataclass(frozen=True)
class ClosedLoopSpec:
    experiment: str = "roundabout"
    method: str = "kmeans7"
    frame_skip: int = 1
    references: tuple[str, ...] = ()  # the grid's references to drive; () is all of the experiment's
    loop: LoopConfig = LoopConfig()
    compare_cold: bool = False  # also drive each loop with warm starts off
    rules: RuleSet = RuleSet.NONE  # the rules of the road every plan keeps (road: the map's, as project.rules)
    # > 0: instead of the references from the set's start, this many humans of the experiment's
    # held-out recordings replaced in turn, among their recording's road users (pipelines/encounters.py)
    encounters: int = 0
    also: tuple[ClosedLoopSpec, ...] = ()  # more loops the stage drives after this one

    @property
    def name(self) -> str:
        return (f"{self.experiment}-{self.method}" + ("" if self.rules is RuleSet.NONE else f"-{self.rules}")
                + ("-encounters" if self.encounters else ""))


LOOP_NUMBERS = {"rate": checks.POSITIVE, "horizon": checks.COUNT, "steps": checks.COUNT,
                "disturbance": checks.NON_NEGATIVE, "seed": checks.ANY_INT}
LOOP_KEYS = frozenset({f.name for f in fields(ClosedLoopSpec)} - {"loop", "also"} | set(LOOP_NUMBERS))

KEYS = LOOP_KEYS | {"also"}


def read(doc: Document, experiments: Mapping[str, Experiment], project: ProjectConfig) -> ClosedLoopSpec | None:
    """The section (None when params.yaml has none). A loop drives the experiment's steps
    (project.steps unless project.grid.<experiment>.steps says otherwise) unless it says otherwise."""
    spec = keys(doc.section("closed_loop"), KEYS, doc.where("closed_loop"))
    if not spec:
        return None
    main = _loop(doc, spec, "closed_loop", ClosedLoopSpec(), experiments, project)
    also = spec.get("also") or []
    if not isinstance(also, list):
        raise ParamsError(f"{doc.where('closed_loop.also')}: {also!r} is not a list of loops")
    more = []
    for i, entry in enumerate(also):
        where = f"closed_loop.also[{i}]"
        entry = keys(entry, LOOP_KEYS, doc.where(where))
        # the section's settings, but the loop's own experiment's set, references and steps
        inherited = replace(main, method=ClosedLoopSpec.method, references=(), rules=RuleSet.NONE, encounters=0)
        more.append(_loop(doc, entry, where, inherited, experiments, project,
                          inherit_steps="steps" in spec))
    names = [main.name] + [m.name for m in more]
    for i, name in enumerate(names[1:]):
        if name in names[:i + 1]:
            raise ParamsError(f"{doc.where(f'closed_loop.also[{i}]')}: drives {name} again (each loop once)")
    return replace(main, also=tuple(more))


def _loop(doc: Document, spec: Mapping[str, Any], where: str, default: ClosedLoopSpec,
          experiments: Mapping[str, Experiment], project: ProjectConfig, inherit_steps: bool = False) -> ClosedLoopSpec:
    experiment = doc.text(spec.get("experiment", default.experiment), f"{where}.experiment")
    if experiment not in experiments:
        raise ParamsError(f"{doc.where(f'{where}.experiment')}: {experiment!r} is not an experiment "
                          f"(experiments: {', '.join(experiments)})")
    exp = experiments[experiment]
    steps = default.loop.steps if inherit_steps else (exp.steps or project.steps)
    loop = replace(default.loop, **{"steps": steps, **{
        k: doc.number(v, f"{where}.{k}", LOOP_NUMBERS[k]) for k, v in spec.items() if k in LOOP_NUMBERS}})
    method = doc.text(spec.get("method", default.method), f"{where}.method")
    if method not in exp.methods:
        raise ParamsError(f"{doc.where(f'{where}.method')}: {method!r} is not a method of {experiment} "
                          f"(natset.methods.{experiment}: {', '.join(exp.methods)})")
    refs = spec.get("references") or []
    if not isinstance(refs, list):
        raise ParamsError(f"{doc.where(f'{where}.references')}: {refs!r} is not a list of reference names")
    refs = tuple(doc.text(r, f"{where}.references") for r in refs)
    unknown = [r for r in refs if r not in exp.references]
    if unknown:
        raise ParamsError(f"{doc.where(f'{where}.references')}: {unknown[0]!r} is not a reference of {experiment} "
                          f"(project.grid.{experiment}.references: {', '.join(exp.references) or 'none'})")
    if not exp.references:
        raise ParamsError(f"{doc.where(where)}: experiment {experiment} has no references to drive")
    rules = RuleSet(doc.text(spec.get("rules", default.rules.value), f"{where}.rules", tuple(r.value for r in RuleSet)))
    encounters = doc.number(spec.get("encounters", default.encounters), f"{where}.encounters", checks.INDEX)
    if encounters and not exp.held_out:
        raise ParamsError(f"{doc.where(f'{where}.encounters')}: experiment {experiment} holds no recording out of its "
                          f"sets to replay (experiments.{experiment}.held_out)")
    if encounters and rules is not RuleSet.NONE:
        raise ParamsError(f"{doc.where(f'{where}.encounters')}: encounters drive without rules (rules: none)")
    return ClosedLoopSpec(experiment, method,
                          doc.number(spec.get("frame_skip", default.frame_skip), f"{where}.frame_skip", checks.COUNT),
                          refs, loop, doc.flag(spec.get("compare_cold", default.compare_cold), f"{where}.compare_cold"),
                          rules, encounters=int(encounters))

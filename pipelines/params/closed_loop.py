"""Section `closed_loop`: which set the online Projector drives the grid's references through,
and the planning loop's settings."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Mapping

from natproj_core.common import checks
from natproj_core.projection.closed_loop import LoopConfig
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


LOOP_NUMBERS = {"rate": checks.POSITIVE, "horizon": checks.COUNT, "steps": checks.COUNT,
                "disturbance": checks.NON_NEGATIVE, "seed": checks.ANY_INT}
KEYS = frozenset({f.name for f in fields(ClosedLoopSpec)} - {"loop"} | set(LOOP_NUMBERS))


def read(doc: Document, experiments: Mapping[str, Experiment], project: ProjectConfig) -> ClosedLoopSpec | None:
    """The section (None when params.yaml has none); the loop drives project.steps steps unless it
    says otherwise."""
    spec = keys(doc.section("closed_loop"), KEYS, doc.where("closed_loop"))
    if not spec:
        return None
    loop = LoopConfig(**{"steps": project.steps, **{
        k: doc.number(v, f"closed_loop.{k}", LOOP_NUMBERS[k]) for k, v in spec.items() if k in LOOP_NUMBERS}})
    default = ClosedLoopSpec()
    experiment = doc.text(spec.get("experiment", default.experiment), "closed_loop.experiment")
    if experiment not in experiments:
        raise ParamsError(f"{doc.where('closed_loop.experiment')}: {experiment!r} is not an experiment "
                          f"(experiments: {', '.join(experiments)})")
    exp = experiments[experiment]
    method = doc.text(spec.get("method", default.method), "closed_loop.method")
    if method not in exp.methods:
        raise ParamsError(f"{doc.where('closed_loop.method')}: {method!r} is not a method of {experiment} "
                          f"(natset.methods.{experiment}: {', '.join(exp.methods)})")
    refs = spec.get("references") or []
    if not isinstance(refs, list):
        raise ParamsError(f"{doc.where('closed_loop.references')}: {refs!r} is not a list of reference names")
    refs = tuple(doc.text(r, "closed_loop.references") for r in refs)
    unknown = [r for r in refs if r not in exp.references]
    if unknown:
        raise ParamsError(f"{doc.where('closed_loop.references')}: {unknown[0]!r} is not a reference of {experiment} "
                          f"(project.grid.{experiment}.references: {', '.join(exp.references) or 'none'})")
    if not exp.references:
        raise ParamsError(f"{doc.where('closed_loop')}: experiment {experiment} has no references to drive")
    return ClosedLoopSpec(experiment, method,
                          doc.number(spec.get("frame_skip", default.frame_skip), "closed_loop.frame_skip", checks.COUNT),
                          refs, loop, doc.flag(spec.get("compare_cold", default.compare_cold), "closed_loop.compare_cold"))

"""Section `experiments`: each experiment's dataset, recordings, map and start and end sets. The
sections natset and project add each experiment's methods and grid (`Experiment`'s last fields)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping

from natproj_core.common import checks
from natproj_core.common.errors import InputError
from natproj_core.data.tasks import Region, TaskFilter
from pipelines.params.base import DATASETS, Document, ParamsError, keys

if TYPE_CHECKING:
    from pipelines.params.natset import Method
    from pipelines.params.project import ReferenceSpec

CORE = frozenset({"dataset", "recordings", "map", "start_set", "end_set"})


@dataclass(frozen=True)
class Experiment:
    name: str
    dataset: str
    recordings: tuple[int, ...]
    map: str
    start_set: Mapping[str, Any]
    end_set: Mapping[str, Any] | None
    methods: Mapping[str, Method] = field(default_factory=dict)  # natset.methods.<name>
    frame_skips: tuple[int, ...] = (1,)  # project.grid.<name>
    references: Mapping[str, ReferenceSpec] = field(default_factory=dict)  # project.grid.<name>
    steps: int | None = None  # project.grid.<name>.steps: Ta of its references, if not project.steps

    def task(self, rate: int, min_travel: float) -> TaskFilter:
        return TaskFilter(Region.from_params(self.start_set), Region.from_params(self.end_set), rate=rate,
                          min_travel=min_travel)


def read(doc: Document) -> dict[str, Experiment]:
    spec = doc.section("experiments")
    if not spec:
        raise ParamsError(f"{doc.where('experiments')}: at least one experiment is needed")
    return {name: _experiment(doc, str(name), e) for name, e in spec.items()}


def _experiment(doc: Document, name: str, e) -> Experiment:
    key = f"experiments.{name}"
    e = keys(e, CORE, doc.where(key))
    for required in ("dataset", "recordings", "map"):
        if required not in e:
            raise ParamsError(f"{doc.where(f'{key}.{required}')}: missing")
    recordings = e["recordings"]
    if not isinstance(recordings, list) or not recordings:
        raise ParamsError(f"{doc.where(f'{key}.recordings')}: a non-empty list of recording ids is needed")
    recordings = tuple(doc.number(r, f"{key}.recordings", checks.INDEX) for r in recordings)
    if len(set(recordings)) < len(recordings):
        raise ParamsError(f"{doc.where(f'{key}.recordings')}: {list(recordings)} lists a recording twice")
    if e.get("start_set") is None:
        raise ParamsError(f"{doc.where(f'{key}.start_set')}: a start set is required")
    return Experiment(name, doc.text(e["dataset"], f"{key}.dataset", DATASETS), recordings,
                      doc.file(e["map"], f"{key}.map"), region(doc, e["start_set"], f"{key}.start_set"),
                      None if e.get("end_set") is None else region(doc, e["end_set"], f"{key}.end_set"))


def region(doc: Document, spec, key: str) -> Mapping[str, Any]:
    """A start or end set, checked by value: a circle's centre is an [x, y] pair and its radius
    positive, a polygon at least three [x, y] pairs that make a simple polygon with area."""
    where = doc.where(key)
    if not isinstance(spec, Mapping) or len(spec) != 1 or not {"circle", "polygon"} & set(spec):
        raise ParamsError(f"{where}: a region is {{circle: {{center, radius}}}} or {{polygon: [[x, y], ...]}}, "
                          f"got {spec!r}")
    if "circle" in spec:
        c = keys(spec["circle"], {"center", "radius"}, f"{where}.circle")
        doc.point(c.get("center"), f"{key}.circle.center")
        doc.number(c.get("radius"), f"{key}.circle.radius", checks.POSITIVE)
    else:
        doc.points(spec["polygon"], f"{key}.polygon", least=3)
    try:
        Region.from_params(spec)
    except InputError as exc:
        raise ParamsError(f"{where}: {exc}") from None
    return spec

"""Section `experiments`: each experiment's dataset, recordings, map and start and end sets, and
the recordings held out of its sets (to measure them on, and to replay in the closed loop). The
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

CORE = frozenset({"dataset", "recordings", "held_out", "map", "start_set", "end_set"})


@dataclass(frozen=True)
class Experiment:
    name: str
    dataset: str
    recordings: tuple[int, ...]
    map: str
    start_set: Mapping[str, Any]
    end_set: Mapping[str, Any] | None
    held_out: tuple[int, ...] = ()  # recordings of the dataset never in its sets (docs/interaction.md)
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
    recordings = _ids(doc, recordings, f"{key}.recordings")
    held_out = e.get("held_out") or []
    if not isinstance(held_out, list):
        raise ParamsError(f"{doc.where(f'{key}.held_out')}: a list of recording ids is needed, got {held_out!r}")
    held_out = _ids(doc, held_out, f"{key}.held_out")
    if set(held_out) & set(recordings):
        raise ParamsError(f"{doc.where(f'{key}.held_out')}: recording {sorted(set(held_out) & set(recordings))[0]} is "
                          "also in recordings: a recording held out of the sets cannot build them")
    if e.get("start_set") is None:
        raise ParamsError(f"{doc.where(f'{key}.start_set')}: a start set is required")
    return Experiment(name, doc.text(e["dataset"], f"{key}.dataset", DATASETS), recordings,
                      doc.file(e["map"], f"{key}.map"), region(doc, e["start_set"], f"{key}.start_set"),
                      None if e.get("end_set") is None else region(doc, e["end_set"], f"{key}.end_set"), held_out)


def _ids(doc: Document, values: list, key: str) -> tuple[int, ...]:
    ids = tuple(doc.number(r, key, checks.INDEX) for r in values)
    if len(set(ids)) < len(ids):
        raise ParamsError(f"{doc.where(key)}: {list(ids)} lists a recording twice")
    return ids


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

"""Section `select`: the task filter's downsampling and its least travel."""

from __future__ import annotations

from dataclasses import dataclass

from natproj_core.common import checks
from pipelines.params.base import FRAME_RATE, Document


@dataclass(frozen=True)
class SelectConfig:
    rate: int  # frames of the recording per step
    min_travel: float  # m; a vehicle that never gets this far from its start is parked

    @property
    def dt(self) -> float:
        """s, the step of every table after `select`."""
        return self.rate / FRAME_RATE


def read(doc: Document) -> SelectConfig:
    spec = doc.section("select")
    return SelectConfig(doc.number(spec.get("rate"), "select.rate", checks.COUNT),
                        doc.number(spec.get("min_travel"), "select.min_travel", checks.NON_NEGATIVE))

"""Section `logs`: whether stages write run logs, and the map of each dataset location."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from natproj_core.common import checks
from pipelines.params.base import DATASETS, Document, keys


@dataclass(frozen=True)
class LogsConfig:
    enabled: bool = True
    maps: Mapping[tuple[str, int], str] = field(default_factory=dict)  # (dataset, location id) -> lanelet map


def read(doc: Document) -> LogsConfig:
    spec = doc.section("logs")
    enabled = doc.flag(spec.get("enabled", True), "logs.enabled")
    maps = {}
    for dataset, locations in keys(spec.get("maps") or {}, DATASETS, doc.where("logs.maps")).items():
        for loc, path in keys(locations or {}, locations or {}, doc.where(f"logs.maps.{dataset}")).items():
            key = f"logs.maps.{dataset}.{loc}"
            maps[dataset, doc.number(loc, key, checks.INDEX)] = doc.file(path, key)
    return LogsConfig(enabled, maps)

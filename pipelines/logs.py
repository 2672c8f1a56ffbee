"""The run log of a stage: where it goes, and the map drawn under everything."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from natproj_core.common.runlog import RunLog
from natproj_core.data.lanelet import load_map
from natproj_core.data.tasks import Region
from pipelines import layout
from pipelines.params.base import Params

# Each interaction context's colour (by its name in the contexts table), wherever a log draws it:
# its humans, its sets, its support. Not by the Context enum: every stage's log imports this
# module, and only some stages depend on the labels' code.
CONTEXT_COLOURS = {"free": (150, 150, 150), "following": (31, 119, 180), "yielding_vehicle": (214, 39, 40),
                   "yielding_pedestrian": (255, 127, 14)}


def stage_log(params: Params, stage: str, key: str, **metadata) -> RunLog:
    folder = layout.LOGS / stage
    folder.mkdir(parents=True, exist_ok=True)  # the stage's DVC output, even with logging off
    return RunLog(folder, f"{stage}-{key}", {"stage": stage, "key": key, **metadata}, enabled=params.logs.enabled)


@lru_cache(maxsize=8)
def lane_lines(map_path: str) -> list[np.ndarray]:
    lmap = load_map(map_path)
    return [b for ll in lmap.lanelets.values() for b in (ll.left, ll.right)]


def region_ring(spec) -> np.ndarray | None:
    region = Region.from_params(spec)
    return None if region is None else np.asarray(region.shape.exterior.coords)

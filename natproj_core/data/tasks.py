"""The task filter: which human trajectories form an experiment's data, re-timed and downsampled.

Kept are moving vehicles (not parked; no pedestrians, bicycles or trailers) whose first state
lies in the start set S and whose last state lies in the end set E (or anywhere, E = None).
Each kept trajectory is re-timed so that step 0 is its first frame and downsampled by `rate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import pandas as pd
from shapely import contains_xy
from shapely.geometry import Point, Polygon

from natproj_core.common.errors import InputError
from natproj_core.data.levelx import VEHICLE_CLASSES


@dataclass(frozen=True)
class Region:
    """A start or end set: a circle or a polygon in the local metric frame."""

    shape: Polygon

    @classmethod
    def from_params(cls, spec: Mapping[str, Any] | None) -> "Region | None":
        if spec is None:
            return None
        if "circle" in spec:
            c = spec["circle"]
            return cls(Point(*c["center"]).buffer(float(c["radius"]), quad_segs=32))
        if "polygon" in spec:
            poly = Polygon(spec["polygon"])
            if not poly.is_valid or poly.area <= 0:
                raise InputError(f"region polygon {spec['polygon']} is not a simple polygon with area")
            return cls(poly)
        raise InputError(f"a region is {{circle: {{center, radius}}}} or {{polygon: [[x, y], ...]}}, got {dict(spec)}")

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return contains_xy(self.shape, x, y)


@dataclass(frozen=True)
class TaskFilter:
    start: Region
    end: Region | None = None
    rate: int = 2  # keep every `rate`-th frame: 25 Hz -> 12.5 Hz, dt = 0.08 s
    min_travel: float = 10.0  # m; less than this over the whole track is a parked vehicle
    classes: frozenset[str] = VEHICLE_CLASSES


def select(tracks: pd.DataFrame, task: TaskFilter) -> pd.DataFrame:
    """Trajectories (TRAJECTORIES columns but `experiment`) kept by the task filter."""
    keys = ["dataset", "recording_id", "track_id"]
    t = tracks[tracks["agent_class"].isin(task.classes)].sort_values(keys + ["frame"])
    g = t.groupby(keys, sort=False)
    first, last = g.head(1).set_index(keys), g.tail(1).set_index(keys)
    travel = np.hypot(t["x"] - g["x"].transform("first"), t["y"] - g["y"].transform("first"))
    moved = travel.groupby([t[k] for k in keys]).max() >= task.min_travel
    ok = moved.reindex(first.index).to_numpy() & task.start.contains(first["x"].to_numpy(), first["y"].to_numpy())
    if task.end is not None:
        ok &= task.end.contains(last["x"].to_numpy(), last["y"].to_numpy())
    kept = first.index[ok]
    t = t.set_index(keys).loc[kept].reset_index()
    grouped = t.groupby(keys)
    offset = t["frame"] - grouped["frame"].transform("first")
    t = t.assign(time=t["time"] - grouped["time"].transform("first"))[offset % task.rate == 0]
    t["step"] = (offset[offset % task.rate == 0] // task.rate).astype(np.int32)
    cols = keys + ["agent_class", "step", "time", "x", "vx", "y", "vy", "speed_limit"]
    return t[cols].reset_index(drop=True)


def slices(trajectories: pd.DataFrame) -> pd.DataFrame:
    """Per-step hull states y = (x, y) of every trajectory present at that step."""
    cols = ["step", "dataset", "recording_id", "track_id", "x", "y"]
    return trajectories[cols].sort_values(["step", "dataset", "recording_id", "track_id"]).reset_index(drop=True)

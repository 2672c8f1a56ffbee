"""The experiment grid's cells: one projection each, independent, picklable for any executor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from natproj_core.projection import defaults
from natproj_core.projection.problem import ProjectionProblem, ProjectionResult
from natproj_core.projection.rules import RuleSet
from natproj_core.projection.solve import project


@dataclass(frozen=True)
class Cell:
    experiment: str
    method: str
    frame_skip: int
    reference: str
    problem: ProjectionProblem
    formulation: str = defaults.FORMULATION.value
    time_limit: float = defaults.TIME_LIMIT
    gap: float = defaults.GAP
    rules: RuleSet = RuleSet.NONE  # the rule set the problem's rules come from

    @property
    def key(self) -> dict:
        return {"experiment": self.experiment, "method": self.method, "frame_skip": self.frame_skip,
                "reference": self.reference, "rules": self.rules.value}


def solve_cell(cell: Cell) -> tuple[Cell, ProjectionResult]:
    return cell, project(cell.problem, cell.formulation, cell.time_limit, cell.gap)


def trajectory_table(problem: ProjectionProblem, result: ProjectionResult) -> pd.DataFrame:
    """step, x, vx, y, vy, ux, uy (null on the last step), cluster (-1 where not enforced), enforced."""
    n = problem.n_steps + 1
    x = result.states if result.states is not None else np.full((n, 4), np.nan)
    u = np.vstack([result.controls, [np.nan, np.nan]]) if result.controls is not None else np.full((n, 2), np.nan)
    enforced = np.zeros(n, dtype=bool)
    enforced[list(problem.enforced)] = True
    cluster = np.full(n, -1, dtype=np.int32)
    for t, j in result.hulls.items():
        cluster[t] = j
    return pd.DataFrame({"step": np.arange(n, dtype=np.int32), "x": x[:, 0], "vx": x[:, 1], "y": x[:, 2],
                         "vy": x[:, 3], "ux": u[:, 0], "uy": u[:, 1], "cluster": cluster, "enforced": enforced})


@dataclass(frozen=True)
class HumanPaths:
    """Human trajectories as one (tracks, steps, 2) array of positions by step (nan where a
    track has none), to measure paths against."""

    xy: np.ndarray

    @classmethod
    def of(cls, data: pd.DataFrame) -> HumanPaths:
        """`data`: trajectory rows (dataset, recording_id, track_id, step, x, y)."""
        if data.empty:
            return cls(np.full((0, 0, 2), np.nan))
        track = data.groupby(["dataset", "recording_id", "track_id"], sort=True, observed=True).ngroup().to_numpy()
        step = data["step"].to_numpy()
        xy = np.full((int(track.max()) + 1, int(step.max()) + 1, 2), np.nan)
        xy[track, step] = data[["x", "y"]].to_numpy(float)
        return cls(xy)

    def distance(self, path: np.ndarray) -> float:
        """Mean distance of positions path[t] to the nearest human trajectory (over their common steps)."""
        n = min(len(path), self.xy.shape[1])
        d = np.linalg.norm(self.xy[:, :n] - np.asarray(path, float)[None, :n], axis=2)
        counts = np.isfinite(d).sum(axis=1)
        seen = counts > 0
        return float((np.nansum(d, axis=1)[seen] / counts[seen]).min()) if seen.any() else float("inf")

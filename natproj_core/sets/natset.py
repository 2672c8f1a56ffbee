"""The naturalistic behavior set: for each step t < T, a union of convex polygons.

Built from per-step slices by a clustering strategy and convex hulls; stored as the half-space
table of docs/method.md, "Table contracts" (plus a vertices table) and read back from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np
import pandas as pd

from natproj_core.common.errors import InputError
from natproj_core.sets.clustering import NotClusterable, Strategy
from natproj_core.sets.hulls import MIN_WIDTH, GeometryError, Hull, convex_hull, polygon

TRAJ_KEYS = ["dataset", "recording_id", "track_id"]


@dataclass(frozen=True)
class NatSet:
    steps: tuple[tuple[Hull, ...], ...]  # steps[t][j]: hull j at step t, for t < horizon
    horizon_reason: str = ""

    @property
    def horizon(self) -> int:
        """T: the number of steps with valid clusters (steps 0 .. T-1)."""
        return len(self.steps)

    def locate(self, t: int, y: np.ndarray) -> tuple[int, float]:
        """(hull index containing y, 0.0), or (-1, distance to the nearest hull) at step t."""
        hulls = self.steps[t]
        viol = np.array([hull.violation(y) for hull in hulls])
        if (viol <= 1e-9).any():
            return int(np.argmin(viol)), 0.0
        d = [hull.distance(y) for hull in hulls]
        return -1, float(min(d))

    def locate_trajectory(self, ys: np.ndarray) -> pd.DataFrame:
        """Per step (up to the shorter of trajectory and horizon): containing hull and distance."""
        rows = [(t, *self.locate(t, y)) for t, y in enumerate(np.asarray(ys)[: self.horizon])]
        return pd.DataFrame(rows, columns=["step", "cluster", "distance"])

    def contains_trajectory(self, ys: np.ndarray) -> bool:
        return bool((self.locate_trajectory(ys)["cluster"] >= 0).all())

    # -- tables -----------------------------------------------------------------------------

    def halfspace_table(self) -> pd.DataFrame:
        rows = [
            (t, j, f, g[0], g[1], hh)
            for t, hulls in enumerate(self.steps)
            for j, hull in enumerate(hulls)
            for f, (g, hh) in enumerate(zip(hull.G, hull.h))
        ]
        return pd.DataFrame(rows, columns=["step", "cluster", "facet", "g_x", "g_y", "h"])

    def vertex_table(self) -> pd.DataFrame:
        rows = [
            (t, j, v, p[0], p[1])
            for t, hulls in enumerate(self.steps)
            for j, hull in enumerate(hulls)
            for v, p in enumerate(hull.vertices)
        ]
        return pd.DataFrame(rows, columns=["step", "cluster", "vertex", "x", "y"])

    @classmethod
    def from_tables(cls, halfspaces: pd.DataFrame, vertices: pd.DataFrame | None = None) -> "NatSet":
        """Read a set back; without vertices they are recomputed from the half-spaces.

        Steps run 0..T-1, or 1..T-1: step 0 is never enforced (x_0 is given), so a set may leave
        it out. A step missing in between is an error that names it."""
        steps = [int(t) for t in sorted(halfspaces["step"].unique())]
        if not steps or steps[0] not in (0, 1):
            raise InputError(f"half-space steps must start at step 0 or 1, got {steps[:1] or 'no rows'}")
        missing = sorted(set(range(steps[0], steps[-1] + 1)) - set(steps))
        if missing:
            raise InputError(f"half-space steps must run without gaps: step {missing[0]} is missing"
                             + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
        corners = dict(_groups(vertices, "vertex", ["x", "y"])) if vertices is not None else None
        by_step: list[list[Hull]] = [[] for _ in range(steps[-1] + 1)]  # step 0 may stay empty
        for (t, j), rows in _groups(halfspaces, "facet", ["g_x", "g_y", "h"]):
            G, h = np.ascontiguousarray(rows[:, :2]), rows[:, 2].copy()
            if corners is not None:
                by_step[t].append(Hull(G, h, corners[t, j]))
                continue
            try:
                by_step[t].append(polygon(G, h))
            except GeometryError as exc:
                raise InputError(f"step {t}, cluster {j}: the half-spaces {exc}") from None
        return cls(tuple(tuple(hulls) for hulls in by_step))


def _groups(table: pd.DataFrame, order: str, columns: list[str]) -> Iterator[tuple[tuple[int, int], np.ndarray]]:
    """((step, cluster), its rows of `columns` sorted by `order`) for each hull of a set's table."""
    table = table.sort_values(["step", "cluster", order], kind="stable")
    keys = table[["step", "cluster"]].to_numpy(dtype=np.int64)
    values = table[columns].to_numpy(dtype=float)
    cuts = np.concatenate([[0], np.flatnonzero((keys[1:] != keys[:-1]).any(axis=1)) + 1, [len(keys)]])
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        yield (int(keys[lo, 0]), int(keys[lo, 1])), values[lo:hi]


@dataclass(frozen=True)
class NatSetBuild:
    natset: NatSet
    steps: pd.DataFrame  # step, n_clusters, n_points, n_invalid, area
    assignments: pd.DataFrame  # step, dataset, recording_id, track_id, cluster (-1 noise)


def build_natset(slices: pd.DataFrame, strategy: Strategy, seed: int = 0, min_width: float = MIN_WIDTH) -> NatSetBuild:
    """Cluster each step's hull states and take hulls, until the first step that fails."""
    hull_steps: list[tuple[Hull, ...]] = []
    metrics, assigned = [], []
    reason = "the data ends"
    groups = dict(tuple(slices.groupby("step")))
    for t in range(int(slices["step"].max()) + 1 if len(slices) else 0):
        g = groups.get(t)
        if g is None or len(g) < strategy.min_points:
            n = 0 if g is None else len(g)
            reason = f"step {t}: {n} points, fewer than the {strategy.min_points} that {strategy.name} needs"
            break
        pts = g[["x", "y"]].to_numpy()
        try:
            labels = strategy(pts, seed)
        except NotClusterable as exc:
            reason = f"step {t}: {exc}"
            break
        clusters = np.unique(labels[labels >= 0])
        hulls = tuple(convex_hull(pts[labels == c], min_width) for c in clusters)
        # Clusters are renumbered 0..k-1 in the order of their labels.
        remap = {c: j for j, c in enumerate(clusters)} | {-1: -1}
        assigned.append(g[TRAJ_KEYS].assign(step=t, cluster=[remap[c] for c in labels]))
        metrics.append((t, len(hulls), len(pts), int((labels < 0).sum()), sum(h.area for h in hulls)))
        hull_steps.append(hulls)
    steps = pd.DataFrame(metrics, columns=["step", "n_clusters", "n_points", "n_invalid", "area"])
    cols = ["step", *TRAJ_KEYS, "cluster"]
    assignments = pd.concat(assigned, ignore_index=True)[cols] if assigned else pd.DataFrame(columns=cols)
    return NatSetBuild(NatSet(tuple(hull_steps), reason), steps, assignments)


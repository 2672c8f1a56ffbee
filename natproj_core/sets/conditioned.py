"""Naturalistic sets conditioned on the interaction context (docs/interaction.md): at each step,
the hulls of the humans who were in that context then, and the unconditioned set's hulls where
too few were.

A set per context, with a fallback per step, keeps the solvers as they are: each step is still
a union of convex polygons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from natproj_core.sets.clustering import NotClusterable, Strategy
from natproj_core.sets.hulls import MIN_WIDTH, convex_hull
from natproj_core.sets.natset import TRAJ_KEYS, NatSet


UNCONDITIONED = "all"  # the `context` of the unconditioned set's rows in the set tables


def unconditioned(table: pd.DataFrame) -> pd.DataFrame:
    """The unconditioned set's rows of a set table (all of a table written without contexts)."""
    return table[table["context"] == UNCONDITIONED] if "context" in table.columns else table


@dataclass(frozen=True)
class ConditionedSet:
    """One context's set over the unconditioned set's horizon, and the steps where it fell back."""

    context: str
    natset: NatSet
    fallback: tuple[bool, ...]  # per step: the unconditioned set's hulls (too few humans in the context)
    points: tuple[int, ...] = ()  # per step: the humans in the context
    invalid: tuple[int, ...] = ()  # per step: of them, the points the clustering left as noise

    @property
    def own_steps(self) -> int:
        return len(self.fallback) - sum(self.fallback)


def build_conditioned(slices: pd.DataFrame, contexts: pd.DataFrame, base: NatSet, strategy: Strategy,
                      seed: int = 0, min_width: float = MIN_WIDTH) -> dict[str, ConditionedSet]:
    """The set of each context in `contexts` (step, dataset, recording_id, track_id, context):
    at each step t of `base`, the strategy's hulls of the hull states (`slices`) of the humans in
    that context at t, or `base`'s hulls at t where they are fewer than the strategy needs or
    cannot be clustered."""
    keys = ["step", *TRAJ_KEYS]
    labelled = slices.merge(contexts[[*keys, "context"]], on=keys, how="inner")
    out = {}
    for context, rows in labelled.groupby("context", sort=True):
        by_step = dict(tuple(rows.groupby("step")))
        steps, fallback, points, invalid = [], [], [], []
        for t in range(base.horizon):
            here = by_step.get(t)
            hulls, noise = _hulls(here, strategy, seed, min_width)
            fallback.append(hulls is None)
            steps.append(base.steps[t] if hulls is None else hulls)
            points.append(0 if here is None else len(here))
            invalid.append(noise)
        out[str(context)] = ConditionedSet(str(context), NatSet(tuple(steps), base.horizon_reason), tuple(fallback),
                                           tuple(points), tuple(invalid))
    return out


def _hulls(points: pd.DataFrame | None, strategy: Strategy, seed: int, min_width: float):
    """The strategy's hulls of these points and the count of its noise points; None for the
    hulls where there are too few points or they cannot be clustered."""
    if points is None or len(points) < strategy.min_points:
        return None, 0
    pts = points[["x", "y"]].to_numpy()
    try:
        labels = strategy(pts, seed)
    except NotClusterable:
        return None, 0
    clusters = np.unique(labels[labels >= 0])
    return tuple(convex_hull(pts[labels == c], min_width) for c in clusters) or None, int((labels < 0).sum())


def for_context(sets: dict[str, ConditionedSet], context: str, base: NatSet) -> ConditionedSet:
    """The set of `context`; the unconditioned set, all of it a fallback, where no human was ever
    in that context."""
    return sets.get(context) or ConditionedSet(context, base, (True,) * base.horizon)

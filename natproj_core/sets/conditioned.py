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


@dataclass(frozen=True)
class ConditionedSet:
    """One context's set over the unconditioned set's horizon, and the steps where it fell back."""

    context: str
    natset: NatSet
    fallback: tuple[bool, ...]  # per step: the unconditioned set's hulls (too few humans in the context)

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
        steps, fallback = [], []
        for t in range(base.horizon):
            hulls = _hulls(by_step.get(t), strategy, seed, min_width)
            fallback.append(hulls is None)
            steps.append(base.steps[t] if hulls is None else hulls)
        out[str(context)] = ConditionedSet(str(context), NatSet(tuple(steps), base.horizon_reason), tuple(fallback))
    return out


def _hulls(points: pd.DataFrame | None, strategy: Strategy, seed: int, min_width: float):
    if points is None or len(points) < strategy.min_points:
        return None
    pts = points[["x", "y"]].to_numpy()
    try:
        labels = strategy(pts, seed)
    except NotClusterable:
        return None
    clusters = np.unique(labels[labels >= 0])
    return tuple(convex_hull(pts[labels == c], min_width) for c in clusters) or None


def for_context(sets: dict[str, ConditionedSet], context: str, base: NatSet) -> ConditionedSet:
    """The set of `context`; the unconditioned set, all of it a fallback, where no human was ever
    in that context."""
    return sets.get(context) or ConditionedSet(context, base, (True,) * base.horizon)

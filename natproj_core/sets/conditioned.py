"""Naturalistic sets conditioned on the interaction context (docs/interaction.md): at each step,
the part of the unconditioned set where humans in that context have been.

A context's *support* is where its humans were at any step: the convex hulls of the clusters
(DBSCAN) of all their positions. Its set at step t is the unconditioned set's hulls at t cut to
the support, hull by hull: what humans did at that time, only where humans in that context did
it. A context picks out places, not times: whether someone yields at step 40 or at step 90
depends on when the pedestrian came, so the humans in a context at one step are few and their
positions say little about another recording's (docs/interaction.md, "Why a support").

Where no human at t was in the support (the ego waits longer than any of them did), the step
keeps the step before it (the support itself at step 0); where a context has too few positions
for a support, every step is the unconditioned set's (`fallback`). Each step stays a union of
convex polygons, so the solvers stay as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely
from sklearn.cluster import DBSCAN

from natproj_core.sets.hulls import MIN_WIDTH, Hull, convex_hull
from natproj_core.sets.natset import TRAJ_KEYS, NatSet

SUPPORT_REACH = 1.0  # m: DBSCAN's neighbourhood; humans' positions lie well within it along a path
SUPPORT_MIN_POINTS = 5  # positions within SUPPORT_REACH for a core point, and the fewest for a support
MIN_PIECE = 1.0  # of min_width squared: a smaller cut of a hull by the support is a sliver, left out


UNCONDITIONED = "all"  # the `context` of the unconditioned set's rows in the set tables


def unconditioned(table: pd.DataFrame) -> pd.DataFrame:
    """The unconditioned set's rows of a set table (all of a table written without contexts)."""
    return table[table["context"] == UNCONDITIONED] if "context" in table.columns else table


@dataclass(frozen=True)
class ConditionedSet:
    """One context's set over the unconditioned set's horizon, and the steps where it fell back."""

    context: str
    natset: NatSet
    fallback: tuple[bool, ...]  # per step: the unconditioned set's hulls (the context has no support)
    points: tuple[int, ...] = ()  # per step: the humans in the context then
    support: tuple[Hull, ...] = ()

    @property
    def own_steps(self) -> int:
        return len(self.fallback) - sum(self.fallback)


def support(points: np.ndarray, min_width: float = MIN_WIDTH) -> tuple[Hull, ...]:
    """Where these positions (n, 2) lie: the convex hull of each DBSCAN cluster of them (none for
    fewer than SUPPORT_MIN_POINTS)."""
    if len(points) < SUPPORT_MIN_POINTS:
        return ()
    labels = DBSCAN(eps=SUPPORT_REACH, min_samples=SUPPORT_MIN_POINTS).fit_predict(points)
    return tuple(convex_hull(points[labels == c], min_width) for c in np.unique(labels[labels >= 0]))


def cut(hulls: tuple[Hull, ...], places: tuple[Hull, ...], min_width: float = MIN_WIDTH) -> tuple[Hull, ...]:
    """The hulls cut to the places: each nonempty intersection of a hull with a place (both
    convex, so it is convex), slivers left out."""
    a = np.array([shapely.Polygon(h.vertices) for h in hulls], dtype=object)
    b = np.array([shapely.Polygon(p.vertices) for p in places], dtype=object)
    both = shapely.intersection(a[:, None], b[None, :]).ravel()
    keep = shapely.area(both) >= MIN_PIECE * min_width**2
    return tuple(convex_hull(shapely.get_coordinates(g)[:-1], min_width) for g in both[keep])


def build_conditioned(slices: pd.DataFrame, contexts: pd.DataFrame, base: NatSet,
                      min_width: float = MIN_WIDTH) -> dict[str, ConditionedSet]:
    """The set of each context in `contexts` (step, dataset, recording_id, track_id, context)
    over the horizon of `base`, the unconditioned set of these hull states (`slices`)."""
    keys = ["step", *TRAJ_KEYS]
    labelled = slices.merge(contexts[[*keys, "context"]], on=keys, how="inner")
    out = {}
    for context, rows in labelled.groupby("context", sort=True):
        places = support(rows[["x", "y"]].to_numpy(float), min_width)
        counts = rows["step"].value_counts()
        points = tuple(int(counts.get(t, 0)) for t in range(base.horizon))
        if not places:
            out[str(context)] = ConditionedSet(str(context), base, (True,) * base.horizon, points)
            continue
        steps: list[tuple[Hull, ...]] = []
        for t in range(base.horizon):
            steps.append(cut(base.steps[t], places, min_width) or (steps[-1] if steps else places))
        out[str(context)] = ConditionedSet(str(context), NatSet(tuple(steps), base.horizon_reason), (False,) * base.horizon,
                                           points, places)
    return out


def for_context(sets: dict[str, ConditionedSet], context: str, base: NatSet) -> ConditionedSet:
    """The set of `context`; the unconditioned set, all of it a fallback, where no human was ever
    in that context."""
    return sets.get(context) or ConditionedSet(context, base, (True,) * base.horizon)

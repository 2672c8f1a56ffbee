"""What conditioning on the interaction context buys and costs (docs/interaction.md, "Measured"):

* leave one recording out: the share of a recording's human positions inside the sets built
  from the other recordings, their own context's set against the unconditioned set;
* past the crosswalk: while a human yields to a pedestrian, how much of the yielding set lies
  on and past the pedestrian's crossing, against the unconditioned set there.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely
from shapely.geometry import Polygon

from natproj_core.sets.clustering import Strategy
from natproj_core.sets.conditioned import UNCONDITIONED, build_conditioned, for_context
from natproj_core.sets.hulls import MIN_WIDTH, Hull
from natproj_core.sets.natset import NatSet, build_natset

INSIDE = 1e-6  # m: a point this far outside a hull's facet is inside (rounding)
RECORDING = ["dataset", "recording_id"]


def inside(natset: NatSet, points: pd.DataFrame) -> np.ndarray:
    """For each point (step, x, y), whether it lies in one of the set's hulls at its step (a
    step past the set's horizon has none)."""
    out = np.zeros(len(points), bool)
    steps = points["step"].to_numpy()
    xy = points[["x", "y"]].to_numpy(float)
    for t in np.unique(steps):
        if t >= natset.horizon:
            continue
        at = np.flatnonzero(steps == t)
        out[at] = np.min([h.violation(xy[at]) for h in natset.steps[t]], axis=0) <= INSIDE
    return out


@dataclass(frozen=True)
class Fold:
    """One recording held out: per context, its positions and how many of them each set covers."""

    recording: tuple[str, int]
    table: pd.DataFrame  # context, points, inside_own, inside_all


def leave_one_recording_out(points: pd.DataFrame, strategy: Strategy, seed: int = 0,
                            min_width: float = MIN_WIDTH) -> list[Fold]:
    """`points` (step, dataset, recording_id, track_id, x, y, context) of two or more recordings:
    each recording in turn is held out, the unconditioned set and the context's sets are built
    from the others, and the held-out positions are located in them."""
    recordings = sorted(map(tuple, points[RECORDING].drop_duplicates().to_numpy().tolist()))
    if len(recordings) < 2:
        raise ValueError(f"leave one recording out needs two recordings or more, got {recordings}")
    key = points[RECORDING].apply(tuple, axis=1)
    folds = []
    for rec in recordings:
        test, train = points[key == rec], points[key != rec]
        hull_states = train.drop(columns="context")
        base = build_natset(hull_states, strategy, seed, min_width).natset
        sets = build_conditioned(hull_states, train, base, min_width)
        rows = []
        for context, mine in test.groupby("context", sort=True):
            own = for_context(sets, str(context), base).natset
            rows.append((str(context), len(mine), int(inside(own, mine).sum()), int(inside(base, mine).sum())))
        folds.append(Fold((str(rec[0]), int(rec[1])), pd.DataFrame(rows, columns=["context", "points", "inside_own", "inside_all"])))
    return folds


def pooled(folds: Sequence[Fold]) -> pd.DataFrame:
    """The folds' counts per context and over all contexts, with each set's share and the
    conditioned share over the unconditioned one."""
    table = pd.concat([f.table for f in folds]).groupby("context").sum()
    table.loc[UNCONDITIONED] = table.sum()
    return table.assign(share_own=table["inside_own"] / table["points"], share_all=table["inside_all"] / table["points"],
                        ratio=table["inside_own"] / table["inside_all"].clip(lower=1))


@dataclass(frozen=True)
class PastCrossing:
    """At the steps with a yielding-to-a-pedestrian set of its own: that set's and the
    unconditioned set's area on and past the crossings the humans yielded at."""

    steps: int
    area_yielding: float  # m²
    area_all: float  # m²
    worst_step: float  # the highest per-step share

    @property
    def share(self) -> float:
        return self.area_yielding / self.area_all if self.area_all > 0 else 0.0


def past_region(pedestrian: np.ndarray, heading: float, setback: float, reach: float) -> Polygon:
    """The road on and past a pedestrian in a driver's way: from `setback` before the pedestrian
    (along the heading) on, within `reach` of it."""
    d = np.array([np.cos(heading), np.sin(heading)])
    n = np.array([-d[1], d[0]])
    start = pedestrian - setback * d
    half = Polygon([start + reach * n, start - reach * n, start - reach * n + 2 * reach * d, start + reach * n + 2 * reach * d])
    return half.intersection(shapely.Point(*pedestrian).buffer(reach))


def _union(hulls: Sequence[Hull]) -> Polygon:
    return shapely.unary_union([Polygon(h.vertices) for h in hulls])


def past_crossing(yielding: NatSet, fallback: Sequence[bool], base: NatSet, regions: dict[int, Sequence[Polygon]]) -> PastCrossing:
    """`regions`: per step, the places on and past the crossings where the humans in the
    yielding set stood back for a pedestrian (`past_region`). Steps where the set fell back
    to the unconditioned one are left out."""
    mine = total = 0.0
    worst, steps = 0.0, 0
    for t, places in sorted(regions.items()):
        if t >= base.horizon or fallback[t] or not places:
            continue
        where = shapely.unary_union(list(places))
        a = _union(yielding.steps[t]).intersection(where).area
        b = _union(base.steps[t]).intersection(where).area
        mine, total, steps = mine + a, total + b, steps + 1
        worst = max(worst, a / b if b > 0 else 0.0)
    return PastCrossing(steps, mine, total, worst)


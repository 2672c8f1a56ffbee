"""Clustering strategies for one step's hull states, behind one small interface.

A strategy maps points (n, 2) to labels (n,), -1 for noise ("invalid" points). It raises
`NotClusterable` when the step cannot be clustered (too few points, infeasible size
constraint, everything noise); the natset builder then ends the horizon there, with the reason.
A new strategy is a class with `name`, `min_points` and `__call__`, plus one line in `STRATEGIES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from natproj_core.common import checks
from natproj_core.common.errors import InputError

HULL_DIM = 2  # hull states are planar positions
MIN_CLUSTER = checks.Range(integer=True, low=2)  # HDBSCAN's least cluster size


def _option(value, name: str, rule: checks.Range):
    """A strategy's option checked by value; options come typed (params.yaml), not as text."""
    return rule.check(value, name, text=False)


class NotClusterable(Exception):
    """This step's points cannot be clustered by the strategy; the message says why."""


class Strategy(Protocol):
    name: str

    @property
    def min_points(self) -> int: ...

    def __call__(self, points: np.ndarray, seed: int) -> np.ndarray: ...


@dataclass(frozen=True)
class Unimodal:
    """One cluster: the older, unimodal naturalistic set."""

    name: str = "unimodal"
    min_points: int = HULL_DIM + 1  # fewer points span no polygon

    def __call__(self, points: np.ndarray, seed: int) -> np.ndarray:
        return np.zeros(len(points), dtype=np.int32)


@dataclass(frozen=True)
class KMeans:
    """k-means with a minimum cluster size (k-means-constrained), size_min = hull dimension + 1."""

    k: int
    size_min: int = HULL_DIM + 1
    n_init: int = 4
    name: str = "kmeans"

    def __post_init__(self):
        for option in ("k", "size_min", "n_init"):
            _option(getattr(self, option), option, checks.COUNT)

    @property
    def min_points(self) -> int:
        return self.k * self.size_min

    def __call__(self, points: np.ndarray, seed: int) -> np.ndarray:
        from k_means_constrained import KMeansConstrained

        if len(points) < self.min_points:
            raise NotClusterable(f"{len(points)} points, fewer than k * size_min = {self.min_points}")
        model = KMeansConstrained(n_clusters=self.k, size_min=self.size_min, n_init=self.n_init, random_state=seed)
        try:
            return model.fit_predict(points).astype(np.int32)
        except ValueError as exc:  # the min-cost-flow assignment found no feasible solution
            raise NotClusterable(f"k-means-constrained infeasible: {exc}") from exc


@dataclass(frozen=True)
class Hdbscan:
    """HDBSCAN (the hdbscan package); noise points are invalid and dropped."""

    min_cluster_size: int = HULL_DIM + 1
    cluster_selection_epsilon: float = 1.0
    min_samples: int | None = None
    # One dense group is one cluster: where all vehicles drive together (a start set, a queue),
    # the natset at that step is one polygon, not nothing.
    allow_single_cluster: bool = True
    name: str = "hdbscan"

    def __post_init__(self):
        _option(self.min_cluster_size, "min_cluster_size", MIN_CLUSTER)
        _option(self.cluster_selection_epsilon, "cluster_selection_epsilon", checks.NON_NEGATIVE)
        if self.min_samples is not None:
            _option(self.min_samples, "min_samples", checks.COUNT)
        if not isinstance(self.allow_single_cluster, bool):
            raise InputError(f"allow_single_cluster: {self.allow_single_cluster!r} is not true or false")

    @property
    def min_points(self) -> int:
        return self.min_cluster_size

    def __call__(self, points: np.ndarray, seed: int) -> np.ndarray:
        import hdbscan

        if len(points) < self.min_points:
            raise NotClusterable(f"{len(points)} points, fewer than min_cluster_size = {self.min_points}")
        labels = hdbscan.HDBSCAN(
            min_cluster_size=self.min_cluster_size,
            cluster_selection_epsilon=self.cluster_selection_epsilon,
            min_samples=self.min_samples,
            allow_single_cluster=self.allow_single_cluster,
        ).fit_predict(points).astype(np.int32)
        if (labels < 0).all():
            raise NotClusterable(f"HDBSCAN labelled all {len(points)} points noise")
        return labels


STRATEGIES: dict[str, Callable[..., Strategy]] = {"unimodal": Unimodal, "kmeans": KMeans, "hdbscan": Hdbscan}


def make_strategy(name: str, **options) -> Strategy:
    if not isinstance(name, str) or name not in STRATEGIES:
        raise InputError(f"unknown clustering strategy {name!r} (known: {', '.join(STRATEGIES)})")
    try:
        return STRATEGIES[name](**options)
    except TypeError as exc:
        raise InputError(f"clustering strategy {name!r}: {exc}") from exc

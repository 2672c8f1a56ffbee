"""A fixed corpus of hard projection instances for the bench, made from code alone: synthetic
humans whose routes part at a junction, so that their k-means sets are multimodal, with long
horizons at frame skip 1. The same code and seed give the same instances whatever the twin's
data is, so the bench compares speed on them across changes of the twin (docs/projection.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.problem import ProjectionProblem
from natproj_core.projection.references import feasible_start, offset_reference
from natproj_core.sets.clustering import KMeans
from natproj_core.sets.natset import build_natset


@dataclass(frozen=True)
class Route:
    """A path that runs straight for `split` metres, then bends by `turn` degrees over an arc
    of `radius` metres, then runs straight again."""

    split: float
    turn: float
    radius: float = 15.0

    def positions(self, s: np.ndarray) -> np.ndarray:
        """The points at arc lengths `s` (m) from the start, heading +x there."""
        ds = 0.25
        grid = np.arange(0.0, float(s.max()) + 2 * ds, ds)
        bend = np.radians(self.turn) / self.radius
        arc = abs(np.radians(self.turn)) * self.radius
        kappa = np.where((grid >= self.split) & (grid < self.split + arc), bend, 0.0)
        heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * ds)])
        xy = np.column_stack([np.cumsum(np.cos(heading)) * ds, np.cumsum(np.sin(heading)) * ds]) - [ds, 0.0]
        return np.column_stack([np.interp(s, grid, xy[:, 0]), np.interp(s, grid, xy[:, 1])])


# Where the synthetic humans go: four routes that part one after the other, like the exits of a
# junction, so that a set's clusters split where they do.
ROUTES = (Route(20.0, -90.0), Route(35.0, -30.0), Route(50.0, 45.0), Route(65.0, 100.0))
HUMANS = 64
SPEED = (5.0, 10.0)  # m/s, each human's cruising speed
SPEED_SWING = 0.25  # share of the cruising speed by which a human's speed rises and falls
SIDE = 0.4  # m, the spread of the humans' lateral offsets from their route
START_SPREAD = 1.5  # m, the humans' spread at the start
# The references: a human's path moved sideways (track id, metres to the left). Beside humans of
# the second, third and fourth routes, where the search has the most hull sequences to weigh.
REFERENCES = ((1, -4.0), (2, -4.0), (3, 3.0))
SEED = 0


@dataclass(frozen=True)
class Instance:
    clusters: int
    steps: int
    reference: str  # e.g. "human 3 +3 m"
    problem: ProjectionProblem

    @property
    def name(self) -> str:
        return f"kmeans{self.clusters}/fs1/{self.steps} steps/{self.reference}"


def synthetic_humans(n_steps: int, dt: float, seed: int = SEED) -> pd.DataFrame:
    """Every human's states [x, vx, y, vy] at steps 0..n_steps, as a slices table (dataset,
    recording_id, track_id, step, x, y, vx, vy)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps + 1) * dt
    rows = []
    for k in range(HUMANS):
        route = ROUTES[k % len(ROUTES)]
        cruise = rng.uniform(*SPEED)
        period, phase = rng.uniform(6.0, 14.0), rng.uniform(0, 2 * np.pi)
        speed = cruise * (1.0 + SPEED_SWING * np.sin(2 * np.pi * t / period + phase))
        s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)]) + rng.uniform(0, START_SPREAD)
        centre = route.positions(s)
        tangent = np.gradient(centre, axis=0)
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) / np.linalg.norm(tangent, axis=1, keepdims=True)
        side = rng.normal(0.0, SIDE) + rng.uniform(-START_SPREAD, START_SPREAD) * np.exp(-t)  # bunched at the start
        xy = centre + normal * side[:, None]
        v = np.gradient(xy, dt, axis=0)
        rows.append(pd.DataFrame({"dataset": "synthetic", "recording_id": 0, "track_id": k, "step": np.arange(n_steps + 1),
                                  "x": xy[:, 0], "y": xy[:, 1], "vx": v[:, 0], "vy": v[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def hard_instances(dt: float, gamma: float, clusters: tuple[int, ...] = (5, 7), horizons: tuple[int, ...] = (150, 300),
                   references: tuple[tuple[int, float], ...] = REFERENCES, seed: int = SEED,
                   min_width: float = 0.1) -> list[Instance]:
    """One instance per (clusters, horizon, reference): the k-means set of the synthetic humans
    at frame skip 1, and a human's path moved sideways as the reference."""
    humans = synthetic_humans(max(horizons), dt, seed)
    out = []
    for k in clusters:
        natset = build_natset(humans, KMeans(k=k), seed, min_width).natset
        for n in horizons:
            for track, offset in references:
                human = humans[humans["track_id"] == track].sort_values("step")
                ref = offset_reference(human[["x", "vx", "y", "vy"]].to_numpy()[:n + 1], offset)
                ref[0] = feasible_start(ref[0], [natset.steps[1]], dt)
                problem = ProjectionProblem(ref, natset, frame_skip=1, gamma=gamma, dynamics=DoubleIntegrator(dt=dt))
                out.append(Instance(k, n, f"human {track} {offset:+g} m", problem))
    return out

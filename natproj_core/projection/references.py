"""Reference trajectories: what a planner might hand in to be projected."""

from __future__ import annotations

import numpy as np

from natproj_core.common.errors import InputError


def polyline_reference(x0: np.ndarray, waypoints: np.ndarray, speed: float, n_steps: int, dt: float) -> np.ndarray:
    """States x^a_0..x^a_N: from the state x0 along the polyline x0 -> waypoints at constant speed.

    x^a_0 is x0 itself (position and velocity); later states move along the polyline at `speed`
    with the velocity along it, and past its end they go straight on.
    """
    x0 = np.asarray(x0, dtype=float)
    pts = np.vstack([x0[[0, 2]], np.asarray(waypoints, dtype=float)])
    seg = np.diff(pts, axis=0)
    length = np.linalg.norm(seg, axis=1)
    s_knots = np.concatenate([[0.0], np.cumsum(length)])
    s = speed * dt * np.arange(n_steps + 1)
    k = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(seg) - 1)
    direction = seg[k] / length[k, None]
    pos = pts[k] + (s - s_knots[k])[:, None] * direction
    vel = speed * direction
    ref = np.column_stack([pos[:, 0], vel[:, 0], pos[:, 1], vel[:, 1]])
    ref[0] = x0
    return ref


def offset_reference(states: np.ndarray, offset: float) -> np.ndarray:
    """A recorded trajectory (states [px, vx, py, vy]) moved `offset` m to the left of its heading:
    a planner's path that follows human motion but not where the humans drove."""
    states = np.asarray(states, dtype=float)
    v = states[:, [1, 3]]
    speed = np.linalg.norm(v, axis=1)
    # Where the car stands still the heading is the last one it had (or the next, at the start).
    moving = speed > 0.1
    if not moving.any():
        raise InputError("the trajectory never moves, so it has no heading to offset against")
    idx = np.maximum.accumulate(np.where(moving, np.arange(len(v)), -1))
    idx = np.where(idx < 0, np.argmax(moving), idx)
    heading = v[idx] / speed[idx, None]
    out = states.copy()
    out[:, 0] -= offset * heading[:, 1]
    out[:, 2] += offset * heading[:, 0]
    return out


def straight_reference(x0: np.ndarray, n_steps: int, dt: float) -> np.ndarray:
    """Constant velocity from x0: the curved-road experiment's reference."""
    t = dt * np.arange(n_steps + 1)
    return np.column_stack([x0[0] + t * x0[1], np.full_like(t, x0[1]), x0[2] + t * x0[3], np.full_like(t, x0[3])])


def feasible_start(x0: np.ndarray, step1_sets: list[tuple], dt: float) -> np.ndarray:
    """x0 with the initial velocity changed least so that p_1 = p_0 + dt v_0 lies in a hull of
    every given set at step 1 (the position at step 1 is fixed by x_0, so a start whose p_1
    falls between the clusters would make the projection infeasible for every hull sequence).

    `step1_sets`: for each naturalistic set, its tuple of hulls at step 1.
    """
    import itertools

    from shapely.geometry import Point, Polygon
    from shapely.ops import nearest_points

    x0 = np.asarray(x0, dtype=float)
    p1 = Point(x0[0] + dt * x0[1], x0[2] + dt * x0[3])
    best, best_d = None, np.inf
    for combo in itertools.product(*[[Polygon(h.vertices) for h in hulls] for hulls in step1_sets]):
        region = combo[0]
        for poly in combo[1:]:
            region = region.intersection(poly)
        if region.is_empty:
            continue
        # Aim slightly inside, not on the boundary, so the start is feasible beyond round-off.
        inner = region.buffer(-1e-4) if region.buffer(-1e-4).area > 0 else region
        d = inner.distance(p1)
        if d < best_d:
            best, best_d = inner, d
    if best is None:
        raise InputError("no point at step 1 lies in a hull of every set")
    if best_d == 0.0:
        return x0.copy()
    target = nearest_points(best, p1)[0]
    out = x0.copy()
    out[1], out[3] = (target.x - x0[0]) / dt, (target.y - x0[2]) / dt
    return out


class Planner:
    """What a closed loop asks every cycle: a reference (n_steps + 1, 4) from the current state
    (row 0) at a step of the set. `reset` starts a new drive."""

    def reset(self) -> None:
        pass

    def __call__(self, state: np.ndarray, step: int, n_steps: int) -> np.ndarray:
        raise NotImplementedError


class PolylinePlanner(Planner):
    """The grid's polyline reference, planned again from the vehicle's current state: from where
    it is, along the part of the route it has not driven yet, at the reference's speed.

    Progress along the route only moves forward, and by at most `REACH` per call: the nearest
    point of the route is looked for just ahead of the last one, so a route that passes near
    itself (a roundabout's entry and exit) is never cut short."""

    REACH = 10.0  # m of route a vehicle may cover between two calls
    BEYOND = 1000.0  # m: the route goes straight on past its last waypoint, this far

    def __init__(self, points: np.ndarray, speed: float, dt: float):
        self.points = np.asarray(points, dtype=float)  # (n + 1, 2): the start of the route, then its waypoints
        self.speed, self.dt = speed, dt
        self.knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))])
        self.progress = 0.0  # m along the route

    @classmethod
    def along(cls, start: np.ndarray, waypoints: np.ndarray, speed: float, dt: float) -> "PolylinePlanner":
        pts = np.vstack([np.asarray(start, dtype=float), np.asarray(waypoints, dtype=float)])
        last = pts[-1] - pts[-2]
        return cls(np.vstack([pts, pts[-1] + cls.BEYOND * last / np.linalg.norm(last)]), speed, dt)

    def reset(self) -> None:
        self.progress = 0.0

    def locate(self, position: np.ndarray) -> float:
        """The arc length of the route's point nearest to `position` within reach ahead."""
        a, b, s0, s1 = self.points[:-1], self.points[1:], self.knots[:-1], self.knots[1:]
        lo = np.clip(self.progress, s0, s1)  # the part of each segment within reach
        hi = np.clip(self.progress + self.REACH, s0, s1)
        length = np.maximum(s1 - s0, 1e-12)
        t = np.clip(((position - a) * (b - a)).sum(1) / length**2, (lo - s0) / length, (hi - s0) / length)
        d = np.linalg.norm(a + t[:, None] * (b - a) - position, axis=1)
        d[hi <= lo] = np.inf  # segments wholly behind or beyond reach
        k = int(np.argmin(d))
        return float(s0[k] + t[k] * length[k])

    def remaining(self, position: np.ndarray) -> np.ndarray:
        """The waypoints still ahead; moves the progress forward."""
        self.progress = max(self.progress, self.locate(position))
        return self.points[np.searchsorted(self.knots, self.progress, side="right"):]

    def __call__(self, state: np.ndarray, step: int, n_steps: int) -> np.ndarray:
        return polyline_reference(state, self.remaining(np.asarray(state)[[0, 2]]), self.speed, n_steps, self.dt)


class StraightPlanner(Planner):
    """Constant velocity from the vehicle's current state."""

    def __init__(self, dt: float):
        self.dt = dt

    def __call__(self, state: np.ndarray, step: int, n_steps: int) -> np.ndarray:
        return straight_reference(np.asarray(state, dtype=float), n_steps, self.dt)

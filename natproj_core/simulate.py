"""The digital twin: human-like traffic on a real lanelet map, written as an inD/rounD recording.

Drivers follow routes of the lane graph with their own desired speed, comfort limits, lateral
offset and a habit of hugging the outside of curves; at conflict points (stop lines, the first
junction or roundabout entry, crosswalks, merges) each one either stops for a while or rolls
through slowly. A few slow outliers, parked cars, pedestrians and cyclists complete the scene.
Everything is drawn from one seeded generator, so a (map, seed, config) triple is reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from natproj_core.errors import InputError
from natproj_core.lanelet import LaneletMap, Route
from natproj_core.levelx import Recording

DATASETS = ("inD", "rounD")
_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")


@dataclass(frozen=True)
class SimConfig:
    duration: float = 600.0  # s of recording
    frame_rate: float = 25.0  # Hz, as in inD/rounD
    arrivals_per_minute: float = 6.0  # vehicles per entry lanelet
    speed_limit: float = 50 / 3.6  # m/s
    outlier_share: float = 0.06  # drivers far slower than the rest
    heavy_share: float = 0.08  # trucks and buses
    parked: int = 4
    pedestrians_per_minute: float = 2.0
    bicycles_per_minute: float = 1.0
    # Probability of a full stop at each kind of conflict point (else a slow roll through).
    stop_probability: tuple[tuple[str, float], ...] = (
        ("stop_line", 0.5), ("junction", 0.35), ("crosswalk", 0.3), ("merge", 0.3),
    )


@dataclass(frozen=True)
class _Track:
    xy: np.ndarray  # (n, 2) position at each frame from frame0 on
    frame0: int
    length: float
    width: float
    agent_class: str
    heading: float | None = None  # rad; for tracks that never move


@dataclass(frozen=True)
class _Driver:
    v_des: float
    a_lat: float
    accel: float
    decel: float
    offset: float
    hug: float
    length: float
    width: float
    agent_class: str


def simulate(
    lmap: LaneletMap,
    recording_id: int,
    dataset: str = "inD",
    location_id: int = 0,
    config: SimConfig = SimConfig(),
    seed: int = 0,
) -> Recording:
    if dataset not in DATASETS:
        raise InputError(f"dataset must be one of {DATASETS}, got {dataset!r}")
    rng = np.random.default_rng(seed)
    dt = 1.0 / config.frame_rate
    n_frames = int(round(config.duration * config.frame_rate))
    tracks: list[_Track] = []

    entries = [e for e in lmap.entries() if lmap.routes_from(e)]
    stop_p = dict(config.stop_probability)
    for entry in entries:
        routes = lmap.routes_from(entry)
        for t0 in _arrivals(rng, config.arrivals_per_minute / 60.0, config.duration, min_gap=2.0):
            route = routes[rng.integers(len(routes))]
            driver = _draw_driver(rng, config, dataset)
            xy = _drive(route, driver, rng, stop_p, dt)
            frame0 = int(t0 * config.frame_rate)
            tracks.append(_Track(xy, frame0, driver.length, driver.width, driver.agent_class))
            if driver.agent_class == "truck" and dataset == "rounD" and rng.random() < 0.4:
                tracks.append(_trailer(xy, frame0, driver))

    all_routes = [r for e in entries for r in lmap.routes_from(e)]
    for t0 in _arrivals(rng, config.bicycles_per_minute / 60.0, config.duration, min_gap=3.0):
        route = all_routes[rng.integers(len(all_routes))]
        bike = _Driver(rng.uniform(3.5, 6.0), 1.5, 0.8, 1.5, 0.0, 0.0, 1.8, 0.6, "bicycle")
        room = float(np.median(route.half_width)) - 0.5
        bike = _Driver(**{**bike.__dict__, "offset": -max(room, 0.0)})
        tracks.append(_Track(_drive(route, bike, rng, {}, dt), int(t0 * config.frame_rate), 1.8, 0.6, "bicycle"))

    walks = lmap.pedestrian_paths()
    for t0 in _arrivals(rng, config.pedestrians_per_minute / 60.0, config.duration, min_gap=1.0) if walks else []:
        walk = walks[rng.integers(len(walks))]
        walk = walk[::-1] if rng.random() < 0.5 else walk
        tracks.append(_Track(_walk(walk, rng.uniform(1.0, 1.6), dt), int(t0 * config.frame_rate), 0.5, 0.5, "pedestrian"))

    tracks += _parked(lmap, rng, config.parked, n_frames)
    track_table, meta = _to_tables(recording_id, tracks, n_frames, dt)
    n_vru = int(meta["class"].isin(["pedestrian", "bicycle"]).sum())
    rec_meta = pd.DataFrame([{
        "recordingId": recording_id, "locationId": location_id, "frameRate": config.frame_rate,
        "speedLimit": config.speed_limit, "weekday": _WEEKDAYS[seed % 7], "startTime": 8 + seed % 10,
        "duration": config.duration, "numTracks": len(meta), "numVehicles": len(meta) - n_vru,
        "numVRUs": n_vru, "latLocation": 50.77, "lonLocation": 6.08, "xUtmOrigin": 0.0,
        "yUtmOrigin": 0.0, "orthoPxToMeter": 0.0126999352667008,
    }])
    return Recording(recording_id, track_table, meta, rec_meta)


# -- drivers and their motion ----------------------------------------------------------------


def _arrivals(rng: np.random.Generator, rate: float, duration: float, min_gap: float) -> list[float]:
    """Poisson arrivals with a minimum headway, leaving time at the end for the last to enter."""
    out, t = [], 0.0
    while rate > 0:
        t += min_gap + rng.exponential(1.0 / rate)
        if t > duration - 5.0:
            return out
        out.append(t)
    return out


def _draw_driver(rng: np.random.Generator, config: SimConfig, dataset: str) -> _Driver:
    v_des = float(np.clip(rng.normal(0.8, 0.1), 0.55, 1.05) * config.speed_limit)
    length, width, cls = rng.uniform(4.0, 5.0), rng.uniform(1.7, 2.0), "car"
    u = rng.random()
    if u < config.heavy_share:
        cls = "truck_bus" if dataset == "inD" else ("truck" if rng.random() < 0.6 else "bus")
        length, width, v_des = rng.uniform(8.0, 12.0), 2.5, 0.85 * v_des
    elif dataset == "rounD" and u < config.heavy_share + 0.08:
        cls = "van" if rng.random() < 0.7 else "motorcycle"
        length, width = (rng.uniform(5.0, 6.0), 2.1) if cls == "van" else (2.2, 0.9)
    if rng.random() < config.outlier_share:
        v_des *= 0.45
    return _Driver(
        v_des=v_des, a_lat=rng.uniform(1.5, 2.8), accel=rng.uniform(1.0, 2.2), decel=rng.uniform(1.5, 3.0),
        offset=float(rng.normal(0.0, 0.25)), hug=rng.uniform(0.2, 1.0), length=length, width=width,
        agent_class=cls,
    )


def _smooth_line(line: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing that keeps the ends in place and the spacing even (linear extension)."""
    pad = int(3 * sigma) + 1
    head = line[0] + np.outer(np.arange(-pad, 0), line[1] - line[0])
    tail = line[-1] + np.outer(np.arange(1, pad + 1), line[-1] - line[-2])
    padded = np.vstack([head, line, tail])
    return gaussian_filter1d(padded, sigma=sigma, axis=0, mode="nearest")[pad:-pad]


def _driven_path(route: Route, driver: _Driver) -> tuple[np.ndarray, np.ndarray]:
    """The line this driver follows (smoothed centre line plus lateral offset) and its curvature."""
    ds = route.s[1] - route.s[0]
    center = _smooth_line(route.center, 2.0 / ds)
    tangent = np.gradient(center, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    kappa = gaussian_filter1d(_curvature(center, ds), sigma=3.0 / ds, mode="nearest")
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])  # points left
    room = np.maximum(route.half_width - 0.5 * driver.width - 0.2, 0.0)
    # Outside of a left curve (kappa > 0) is to the right: negative offset.
    lateral = driver.offset - driver.hug * np.clip(kappa * 15.0, -1.0, 1.0) * room
    lateral = gaussian_filter1d(np.clip(lateral, -room, room), sigma=5.0 / ds, mode="nearest")
    path = center + lateral[:, None] * normal
    return path, _curvature(path, ds)


def _curvature(line: np.ndarray, ds: float) -> np.ndarray:
    tangent = np.gradient(line, axis=0)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    return gaussian_filter1d(np.gradient(heading, ds), sigma=1.0 / ds, mode="nearest")


def _drive(route: Route, driver: _Driver, rng: np.random.Generator, stop_p: dict[str, float], dt: float) -> np.ndarray:
    """Positions at every frame while the vehicle is on the map."""
    path, kappa = _driven_path(route, driver)
    s_grid, ds = route.s, route.s[1] - route.s[0]
    v_prof = np.minimum(driver.v_des, np.sqrt(driver.a_lat / np.maximum(np.abs(kappa), 1e-6)))
    for i in range(len(v_prof) - 2, -1, -1):  # brake in time for curves ahead
        v_prof[i] = min(v_prof[i], np.sqrt(v_prof[i + 1] ** 2 + 2 * driver.decel * ds))
    # Each conflict point: a full stop for a while, or (at junctions) a slow roll through.
    stops: list[tuple[float, float]] = []
    for c in route.conflicts:
        if rng.random() < stop_p.get(c.kind, 0.0):
            stops.append((c.s, rng.uniform(0.8, 5.0)))
        elif c.kind in ("junction", "merge", "stop_line"):
            before = s_grid <= c.s
            v_roll = np.sqrt(rng.uniform(3.0, 6.0) ** 2 + 2 * driver.decel * (c.s - s_grid[before]))
            v_prof[before] = np.minimum(v_prof[before], v_roll)

    s, v = 0.0, float(v_prof[0])
    out_s: list[float] = []
    while s < route.length and len(out_s) < 250_000:  # 10000 s at 25 Hz: a stuck vehicle leaves
        out_s.append(s)
        v_lim = float(np.interp(s, s_grid, v_prof))
        if stops:  # the next stop, in closed form: constant deceleration to rest at s_stop
            s_stop, wait = stops[0]
            if s_stop - s < 0.01:
                out_s.extend([s_stop] * int(wait / dt))
                s, v = s_stop, 0.0
                stops.pop(0)
                continue
            v_lim = min(v_lim, np.sqrt(2 * driver.decel * (s_stop - s)))
        v = min(v + driver.accel * dt, v_lim)
        s = min(s + v * dt, stops[0][0]) if stops else s + v * dt
    s_arr = np.asarray(out_s)
    return np.column_stack([np.interp(s_arr, s_grid, path[:, 0]), np.interp(s_arr, s_grid, path[:, 1])])


def _trailer(xy: np.ndarray, frame0: int, truck: _Driver) -> _Track:
    """A trailer is its own track in rounD: the truck's path, a truck length behind."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    lag = 0.5 * truck.length + 4.0
    s_tr = s - lag
    keep = s_tr >= 0
    trailer_xy = np.column_stack([np.interp(s_tr[keep], s, xy[:, 0]), np.interp(s_tr[keep], s, xy[:, 1])])
    first = int(np.argmax(keep))
    return _Track(trailer_xy, frame0 + first, 7.0, 2.5, "trailer")


def _walk(line: np.ndarray, speed: float, dt: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1] / speed, dt)
    return np.column_stack([np.interp(t * speed, s, line[:, 0]), np.interp(t * speed, s, line[:, 1])])


def _parked(lmap: LaneletMap, rng: np.random.Generator, n: int, n_frames: int) -> list[_Track]:
    """Cars standing beside a lane for the whole recording."""
    lanes = [ll for ll in lmap.drivable.values() if not ll.is_intersection]
    out = []
    for _ in range(n if lanes else 0):
        ll = lanes[rng.integers(len(lanes))]
        k = rng.integers(len(ll.center) - 1)
        a, b = ll.center[k], ll.center[k + 1]
        t = (b - a) / max(np.linalg.norm(b - a), 1e-9)
        p = a + rng.random() * (b - a) - (0.5 * ll.width + 1.2) * np.array([-t[1], t[0]])
        xy = np.repeat(p[None, :], n_frames, axis=0)
        out.append(_Track(xy, 0, rng.uniform(4.0, 4.8), 1.8, "car", heading=float(np.arctan2(t[1], t[0]))))
    return out


def _to_tables(recording_id: int, tracks: list[_Track], n_frames: int, dt: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    blocks, meta = [], []
    kept = [tr for tr in sorted(tracks, key=lambda tr: tr.frame0) if min(len(tr.xy), n_frames - tr.frame0) >= 2]
    for track_id, tr in enumerate(kept):
        n = min(len(tr.xy), n_frames - tr.frame0)
        xy, frame0, length, width, cls = tr.xy[:n], tr.frame0, tr.length, tr.width, tr.agent_class
        vel = np.gradient(xy, dt, axis=0)
        acc = np.gradient(vel, dt, axis=0)
        speed = np.linalg.norm(vel, axis=1)
        heading = (np.full(n, tr.heading) if tr.heading is not None
                   else _hold_heading(np.arctan2(vel[:, 1], vel[:, 0]), speed))
        tan = np.column_stack([np.cos(heading), np.sin(heading)])
        nor = np.column_stack([-tan[:, 1], tan[:, 0]])
        frames = frame0 + np.arange(n)
        blocks.append(pd.DataFrame({
            "recordingId": recording_id, "trackId": track_id, "frame": frames,
            "trackLifetime": np.arange(n), "xCenter": xy[:, 0], "yCenter": xy[:, 1],
            "heading": np.degrees(heading) % 360.0, "width": width, "length": length,
            "xVelocity": vel[:, 0], "yVelocity": vel[:, 1], "xAcceleration": acc[:, 0],
            "yAcceleration": acc[:, 1], "lonVelocity": (vel * tan).sum(1), "latVelocity": (vel * nor).sum(1),
            "lonAcceleration": (acc * tan).sum(1), "latAcceleration": (acc * nor).sum(1),
        }))
        meta.append({"recordingId": recording_id, "trackId": track_id, "initialFrame": int(frames[0]),
                     "finalFrame": int(frames[-1]), "numFrames": n, "width": width, "length": length,
                     "class": cls})
    return pd.concat(blocks, ignore_index=True), pd.DataFrame(meta)


def _hold_heading(raw: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Heading from the velocity while moving; held at the last moving value while standing."""
    moving = speed > 0.3
    if not moving.any():
        return np.zeros_like(raw)
    idx = np.where(moving, np.arange(len(raw)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(moving))
    idx[:first] = first
    return raw[idx]

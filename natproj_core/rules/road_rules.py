"""The rules a map states: speed limits (German sign 274) and stop signs (206) with their stop
lines, read through commonroad-io. Map defects are warnings, never errors: a reference to a sign
the map does not hold, a sign on a lanelet no car drives, a stop sign where no junction follows,
a no-entry sign on the lane traffic enters by."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from commonroad.scenario.traffic_sign import TrafficSignIDGermany as SignId
from shapely.geometry import LineString, Point, Polygon

from natproj_core.data.lanelet import LaneletMap, load_map, read_network

RULE_SIGNS = frozenset({SignId.MAX_SPEED, SignId.STOP, SignId.NO_ENTRY})


@dataclass(frozen=True)
class SpeedLimit:
    """The most a vehicle may drive on these lanelets."""

    lanelets: tuple[int, ...]
    value: float  # m/s
    source: str  # "sign 137" or "the recording's speedLimit"


@dataclass(frozen=True)
class StopRule:
    """Stop before this line, on this lanelet, and stand still before crossing it."""

    lanelet: int
    line: np.ndarray  # (2, 2): the stop line's two ends
    sign: int  # the stop sign's id
    at_lanelet_end: bool  # the map draws no stop line: the lanelet's end is the line
    direction: np.ndarray  # unit vector: the way the lane's traffic crosses the line

    @property
    def middle(self) -> np.ndarray:
        return self.line.mean(axis=0)

    def extended(self, slack: float) -> np.ndarray:
        """The line longer by `slack` at each end, (2, 2)."""
        a, b = self.line
        u = (b - a) / np.linalg.norm(b - a)
        return np.array([a - slack * u, b + slack * u])

    @property
    def normal(self) -> np.ndarray:
        """The line's unit normal on the side the lane's traffic crosses to."""
        t = self.line[1] - self.line[0]
        n = np.array([t[1], -t[0]]) / np.linalg.norm(t)
        return n if n @ self.direction > 0 else -n


@dataclass(frozen=True)
class RoadRules:
    map_name: str
    speed_limits: tuple[SpeedLimit, ...]
    stops: tuple[StopRule, ...]
    warnings: tuple[str, ...]

    def describe(self) -> str:
        """Each rule with its lanelets, value and position, then the warnings: what `natproj
        rules` prints."""
        lines = [f"{self.map_name}: {len(self.speed_limits)} speed limit(s), {len(self.stops)} stop rule(s)"]
        for s in self.speed_limits:
            lines.append(f"  speed limit {s.value:.2f} m/s ({s.value * 3.6:.0f} km/h) on lanelets "
                         f"{', '.join(map(str, s.lanelets))} ({s.source})")
        for r in self.stops:
            where = "at the lanelet's end (no stop line)" if r.at_lanelet_end else "at its stop line"
            lines.append(f"  stop (sign {r.sign}) on lanelet {r.lanelet} {where}, "
                         f"({r.middle[0]:.1f}, {r.middle[1]:.1f})")
        if not self.speed_limits and not self.stops:
            lines.append("  no speed limit or stop sign: the recording's speedLimit is the limit")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def read_rules(path: str | Path, lmap: LaneletMap | None = None) -> RoadRules:
    """The speed limits and stop rules of a CommonRoad map, with its defects as warnings;
    `lmap` is the map already loaded from `path`, if the caller has it."""
    path = Path(path)
    lmap = lmap or load_map(path)
    network = read_network(path)
    signs = {s.traffic_sign_id: s for s in network.traffic_signs}
    kinds = {i: {e.traffic_sign_element_id for e in s.traffic_sign_elements} for i, s in signs.items()}
    warnings: list[str] = []
    limits: dict[float, list[int]] = {}
    sources: dict[float, set[int]] = {}
    stops: list[StopRule] = []
    driven = {i for r in lmap.all_routes() for i in r.lanelets}
    for ll in sorted(network.lanelets, key=lambda ll: ll.lanelet_id):
        i = ll.lanelet_id
        for ref in sorted(ll.traffic_signs):
            if ref not in signs:
                warnings.append(f"lanelet {i} refers to traffic sign {ref}, which the map does not hold")
            elif i not in lmap.drivable and kinds[ref] & RULE_SIGNS:
                warnings.append(f"sign {ref} sits on lanelet {i}, which no car drives: ignored there")
        if i not in lmap.drivable:
            continue
        for ref in sorted(r for r in ll.traffic_signs if r in signs):
            for e in signs[ref].traffic_sign_elements:
                if e.traffic_sign_element_id == SignId.MAX_SPEED:
                    value = _speed(e.additional_values)
                    if value is None:
                        warnings.append(f"speed sign {ref} on lanelet {i} has no valid value {e.additional_values!r}: ignored")
                        continue
                    limits.setdefault(value, []).append(i)
                    sources.setdefault(value, set()).add(ref)
                elif e.traffic_sign_element_id == SignId.NO_ENTRY and i in driven:
                    warnings.append(f"no-entry sign {ref} sits on lanelet {i}, a lane that routes drive in its "
                                    "direction (it faces the other way): not read as a rule")
        stop = _stop_rule(ll, signs, kinds, lmap, warnings)
        if stop is not None:
            stops.append(stop)
    speed = tuple(SpeedLimit(tuple(sorted(set(ids))), v, "sign " + ", ".join(map(str, sorted(sources[v]))))
                  for v, ids in sorted(limits.items()))
    return RoadRules(lmap.name, speed, tuple(stops), tuple(dict.fromkeys(warnings)))


def _speed(values) -> float | None:
    try:
        v = float(values[0])
    except (IndexError, TypeError, ValueError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def _stop_rule(ll, signs, kinds, lmap: LaneletMap, warnings: list[str]) -> StopRule | None:
    """A stop rule where a stop sign rules the lanelet: the sign on it, or named by its stop line."""
    i = ll.lanelet_id
    line = ll.stop_line
    refs = set(line.traffic_sign_ref or ()) if line is not None else set()
    for ref in sorted(refs - set(signs)):
        warnings.append(f"the stop line of lanelet {i} names traffic sign {ref}, which the map does not hold")
    # The stop line's own reference decides; a line that names a sign the map lacks is no stop
    # rule, whatever signs the converter hung on its lanelet (Bendplatz: the lines of the
    # lanelets fanning out of one approach name sign 4000, and the stop sign sits on all of them).
    named = refs if line is not None and line.start is not None and refs else set(ll.traffic_signs)
    stop_signs = sorted(r for r in named if r in signs and SignId.STOP in kinds[r])
    if not stop_signs:
        if refs - set(signs) and any(SignId.STOP in kinds[r] for r in ll.traffic_signs if r in signs):
            warnings.append(f"lanelet {i} carries a stop sign, but its stop line names a sign the map does not hold: "
                            "not read as a stop rule")
        return None
    own = lmap.lanelets[i]
    if line is not None and line.start is not None:
        ends = _across(own.polygon, np.array([line.start, line.end], float))
        return StopRule(i, ends, stop_signs[0], False, _direction_at(own.center, ends.mean(axis=0)))
    if not lmap.lanelets[i].successors:
        warnings.append(f"stop sign {stop_signs[0]} sits on lanelet {i}, which leads out of the map with no "
                        "stop line: ignored there")
        return None
    return StopRule(i, np.array([own.left[-1], own.right[-1]], float), stop_signs[0], True,
                    _direction_at(own.center, own.center[-1]))


def _across(lane: Polygon, ends: np.ndarray) -> np.ndarray:
    """The stop line across its whole lane: a drawn line may stop short of the lane's bounds
    (Bendplatz's by a metre), and a vehicle driving up beside its end still stops at it. The
    line keeps its direction; its ends move out to where it meets the lane's bounds."""
    a, b = ends
    u = (b - a) / np.linalg.norm(b - a)
    reach = float(np.sqrt(lane.area)) + float(np.linalg.norm(b - a)) + 1.0
    chord = LineString([a - reach * u, b + reach * u]).intersection(lane)
    pieces = [g for g in getattr(chord, "geoms", [chord]) if isinstance(g, LineString) and not g.is_empty]
    middle = Point(ends.mean(axis=0))
    if not pieces:
        return ends
    piece = min(pieces, key=middle.distance)  # the lane's part that the drawn line lies on
    along = np.concatenate([np.asarray(piece.coords) - a, ends - a]) @ u
    return np.array([a + along.min() * u, a + along.max() * u])


def _direction_at(center: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The lane's direction at its centre line's segment nearest `point`."""
    k = int(np.argmin(np.linalg.norm(0.5 * (center[1:] + center[:-1]) - point, axis=1)))
    d = center[k + 1] - center[k]
    return d / max(float(np.linalg.norm(d)), 1e-9)

"""Run logs: every stage's content as a Rerun recording (.rrd) and a Foxglove MCAP file (.mcap).

One `RunLog` per stage run writes both side by side, each to a temporary file renamed into place
on close. Entity paths / topics: `world/map` (/map), `world/tracks/<class>` (/tracks),
`world/natset/<method>/...` (/natset/<method>), `world/projection/<reference>/...`
(/projection/<reference>), `metrics/...` (/metrics, JSON). Timelines: `frame` (step) and
`time` (seconds).
"""

from __future__ import annotations

import json
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from natproj_core.common.geometry import box_corners

PALETTE = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
    [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120],
    [152, 223, 138],
], dtype=np.uint8)
NOISE = np.array([90, 90, 90], dtype=np.uint8)
CLASS_COLORS = {"car": 0, "truck_bus": 1, "truck": 1, "bus": 1, "van": 2, "motorcycle": 4,
                "trailer": 5, "bicycle": 3, "pedestrian": 6}

_SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": {"type": "object"}, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": {"type": "object"}, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array"}, "lines": {"type": "array"}, "spheres": {"type": "array"},
            "arrows": {"type": "array"}, "cubes": {"type": "array"}, "cylinders": {"type": "array"},
            "triangles": {"type": "array"}, "texts": {"type": "array"}, "models": {"type": "array"},
        }}},
    },
}


def _color(rgb: np.ndarray, alpha: float = 1.0) -> dict:
    return {"r": float(rgb[0]) / 255, "g": float(rgb[1]) / 255, "b": float(rgb[2]) / 255, "a": alpha}


def _stamp(seconds: float) -> dict:
    sec = int(np.floor(seconds))
    return {"sec": sec, "nsec": int(round((seconds - sec) * 1e9))}


def _line(points: np.ndarray, rgb: np.ndarray, thickness: float, closed: bool = False) -> dict:
    pts = [{"x": x, "y": y, "z": 0.0} for x, y in np.asarray(points, dtype=float).reshape(-1, 2).tolist()]
    if closed and pts:
        pts.append(pts[0])
    return {"type": 0, "pose": {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
            "thickness": thickness, "scale_invariant": False, "points": pts, "color": _color(rgb),
            "colors": [], "indices": []}


def _entity(eid: str, seconds: float, lines=(), spheres=()) -> dict:
    return {"timestamp": _stamp(seconds), "frame_id": "map", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": list(spheres),
            "cylinders": [], "lines": list(lines), "triangles": [], "texts": [], "models": []}


def _spheres(points: np.ndarray, rgb: np.ndarray, size: float) -> list[dict]:
    return [{"pose": {"position": {"x": float(x), "y": float(y), "z": 0.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
             "size": {"x": size, "y": size, "z": size}, "color": _color(rgb)} for x, y in points]


@dataclass
class RunLog:
    """Both log files of one stage run; use as a context manager."""

    folder: Path
    name: str  # file stem: <stage>[-<key>]
    metadata: dict = field(default_factory=dict)
    enabled: bool = True

    def __enter__(self) -> "RunLog":
        if not self.enabled:
            return self
        import rerun as rr
        import rerun.blueprint as rrb
        from mcap.writer import Writer

        self.folder.mkdir(parents=True, exist_ok=True)
        self.rrd, self.mcap = self.folder / f"{self.name}.rrd", self.folder / f"{self.name}.mcap"
        self._tmp_rrd = self.folder / f".{self.name}.rrd.tmp"
        self._tmp_mcap = self.folder / f".{self.name}.mcap.tmp"
        # Stable per stage and key: the same run logged twice is the same recording.
        rid = uuid.uuid5(uuid.NAMESPACE_URL, f"natproj/{self.name}")
        self.rec = rr.RecordingStream("natproj", recording_id=rid, send_properties=False)
        blueprint = rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="scene"),
            rrb.TimeSeriesView(origin="metrics", name="metrics"),
            column_shares=[3, 2],
        ), collapse_panels=True)
        self.rec.save(self._tmp_rrd, default_blueprint=blueprint)
        self._fh = open(self._tmp_mcap, "wb")
        self.writer = Writer(self._fh)
        self.writer.start(profile="", library="natproj")
        self._scene_schema = self.writer.register_schema(
            "foxglove.SceneUpdate", "jsonschema", json.dumps(_SCENE_UPDATE_SCHEMA).encode())
        self._metrics_schema = self.writer.register_schema(
            "natproj.Metrics", "jsonschema",
            json.dumps({"type": "object", "properties": {"step": {"type": "integer"}},
                        "additionalProperties": {"type": ["number", "string", "null"]}}).encode())
        self._channels: dict[str, int] = {}
        self.writer.add_metadata("natproj", {k: str(v) for k, v in {"stage_run": self.name, **self.metadata}.items()})
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.enabled:
            return
        self.rec.flush()
        self.rec.disconnect()
        self.writer.finish()
        self._fh.close()
        if exc_type is None:
            os.replace(self._tmp_rrd, self.rrd)
            os.replace(self._tmp_mcap, self.mcap)
        else:
            for tmp in (self._tmp_rrd, self._tmp_mcap):
                tmp.unlink(missing_ok=True)

    # -- primitives ------------------------------------------------------------------------

    def _channel(self, topic: str, schema: int) -> int:
        if topic not in self._channels:
            self._channels[topic] = self.writer.register_channel(topic, "json", schema)
        return self._channels[topic]

    def _scene(self, topic: str, seconds: float, entities: list[dict]) -> None:
        ns = int(round(seconds * 1e9))
        data = json.dumps({"deletions": [], "entities": entities}).encode()
        self.writer.add_message(self._channel(topic, self._scene_schema), log_time=ns, data=data, publish_time=ns)

    def _at(self, step: int, seconds: float) -> None:
        self.rec.set_time("frame", sequence=int(step))
        self.rec.set_time("time", duration=float(seconds))

    # -- one log_<kind> per data kind ------------------------------------------------------

    def log_map(self, lanes: list[np.ndarray]) -> None:
        if not self.enabled:
            return
        import rerun as rr

        self.rec.log("world/map", rr.LineStrips2D(lanes, colors=[[160, 160, 160]], radii=0.08), static=True)
        self._scene("/map", 0.0, [_entity(f"lane-{i}", 0.0, lines=[_line(p, np.array([160, 160, 160]), 0.15)])
                                  for i, p in enumerate(lanes)])

    def log_tracks(self, tracks, path: str = "world/tracks", topic: str = "/tracks", every: int | None = None) -> None:
        """Paths per class (static); with `every`, also each road user's position at every
        `every`-th frame, by class, on the frame and time timelines."""
        if not self.enabled:
            return
        import rerun as rr

        for cls, g in tracks.groupby("agent_class"):
            rgb = PALETTE[CLASS_COLORS.get(cls, 7) % len(PALETTE)]
            strips = [t[["x", "y"]].to_numpy() for _, t in g.groupby(["recording_id", "track_id"])]
            self.rec.log(f"{path}/{cls}", rr.LineStrips2D(strips, colors=[rgb], radii=0.05), static=True)
            self._scene(topic, 0.0, [_entity(f"{cls}-{i}", 0.0, lines=[_line(s, rgb, 0.1)]) for i, s in enumerate(strips)])
            if every:
                now = g[g["frame"] % every == 0].sort_values("frame")
                self.log_positions(f"{path}/{cls}/now", f"{topic}/{cls}", now["frame"].to_numpy(), now["time"].to_numpy(),
                                   now[["x", "y"]].to_numpy(), rgb)

    def log_boxes(self, tracks, every: int, path: str = "world/boxes", topic: str = "/boxes") -> None:
        """Every road user's oriented box (centre x, y, heading, length, width) at every `every`-th
        frame, by class: queues, yielding and people on crossings, frame by frame."""
        if not self.enabled:
            return
        import rerun as rr

        now = tracks[tracks["frame"] % every == 0].sort_values("frame", kind="stable")
        frames, times, agent = now["frame"].to_numpy(), now["time"].to_numpy(), now["agent_class"].to_numpy()
        corners = box_corners(now["x"].to_numpy(), now["y"].to_numpy(), np.radians(now["heading"].to_numpy()),
                              now["length"].to_numpy(), now["width"].to_numpy())
        rings = np.concatenate([corners, corners[:, :1]], axis=1)
        classes = sorted(set(agent))
        colors = {cls: PALETTE[CLASS_COLORS.get(cls, 7) % len(PALETTE)] for cls in classes}
        starts = np.flatnonzero(np.r_[True, np.diff(frames) != 0])
        ends = np.r_[starts[1:], len(frames)]
        index = [rr.TimeColumn("frame", sequence=frames[starts]), rr.TimeColumn("time", duration=times[starts])]
        for cls in classes:  # every class at every frame (none is a frame's empty list), so boxes of road users gone are cleared
            mine = agent == cls
            counts = np.add.reduceat(mine.astype(np.int64), starts)
            n = int(mine.sum())
            columns = rr.LineStrips2D.columns(strips=list(rings[mine]), colors=[colors[cls]] * n, radii=[0.08] * n)
            rr.send_columns(f"{path}/{cls}", indexes=index, columns=columns.partition(counts), recording=self.rec)
        for a, b in zip(starts, ends):
            seconds = float(times[a])
            entities = []
            for cls in classes:
                mine = rings[a:b][agent[a:b] == cls]
                entities += [_entity(f"{cls}-{k}", seconds, lines=[_line(r, colors[cls], 0.15)]) for k, r in enumerate(mine)]
            self._scene(topic, seconds, entities)

    def log_events(self, name: str, frames: np.ndarray, seconds: np.ndarray, points: np.ndarray, labels: list[str]) -> None:
        """Point events (a full stop and its cause, say), each shown at its frame with its label."""
        if not self.enabled:
            return
        import rerun as rr

        rgb = np.array([214, 39, 40], dtype=np.uint8)
        for frame, t, p, label in zip(frames, seconds, points, labels):
            self._at(int(frame), float(t))
            self.rec.log(f"world/{name}", rr.Points2D([p], colors=[rgb], radii=0.6, labels=[label]))
            self._scene(f"/{name}", float(t), [_entity(f"{name}-{frame}", float(t), spheres=_spheres(np.asarray([p]), rgb, 1.2))])

    def log_regions(self, regions: dict[str, np.ndarray]) -> None:
        if not self.enabled:
            return
        import rerun as rr

        for name, ring in regions.items():
            self.rec.log(f"world/regions/{name}", rr.LineStrips2D([ring], colors=[[0, 160, 0]], radii=0.15), static=True)
        self._scene("/regions", 0.0, [_entity(n, 0.0, lines=[_line(r, np.array([0, 160, 0]), 0.3)]) for n, r in regions.items()])

    def log_rules(self, stop_lines: dict[str, np.ndarray], zones: dict[str, np.ndarray]) -> None:
        """The rules of the road on the map: stop lines (red) and speed-limit zones (orange outlines)."""
        if not self.enabled:
            return
        import rerun as rr

        red, orange = np.array([214, 39, 40]), np.array([255, 127, 14])
        for name, line in stop_lines.items():
            self.rec.log(f"world/rules/stop/{name}", rr.LineStrips2D([line], colors=[red], radii=0.3,
                                                                      labels=[f"stop line, {name}"]), static=True)
        for name, ring in zones.items():
            self.rec.log(f"world/rules/speed/{name}", rr.LineStrips2D([ring], colors=[orange], radii=0.1), static=True)
        self._scene("/rules", 0.0, [_entity(n, 0.0, lines=[_line(p, red, 0.6)]) for n, p in stop_lines.items()]
                    + [_entity(n, 0.0, lines=[_line(r, orange, 0.2, closed=True)]) for n, r in zones.items()])

    def log_natset_step(self, method: str, step: int, seconds: float, points: np.ndarray, labels: np.ndarray,
                        polygons: list[np.ndarray]) -> None:
        if not self.enabled:
            return
        import rerun as rr

        self._at(step, seconds)
        colors = np.where(labels[:, None] >= 0, PALETTE[np.maximum(labels, 0) % len(PALETTE)], NOISE)
        base = f"world/natset/{method}"
        valid = labels >= 0
        self.rec.log(f"{base}/points", rr.Points2D(points[valid], colors=colors[valid], radii=0.35))
        self.rec.log(f"{base}/noise", rr.Points2D(points[~valid], colors=[NOISE], radii=0.3))
        rings = [np.vstack([p, p[:1]]) for p in polygons]
        self.rec.log(f"{base}/hulls", rr.LineStrips2D(rings, colors=PALETTE[np.arange(len(rings)) % len(PALETTE)], radii=0.1))
        entities = [_entity(f"{method}/hull-{j}", seconds, lines=[_line(p, PALETTE[j % len(PALETTE)], 0.2, closed=True)])
                    for j, p in enumerate(polygons)]
        entities.append(_entity(f"{method}/points", seconds, spheres=_spheres(points, NOISE, 0.6)))
        self._scene(f"/natset/{method}", seconds, entities)

    def log_positions(self, path: str, topic: str, frames: np.ndarray, seconds: np.ndarray, points: np.ndarray,
                      rgb, size: float = 0.5) -> None:
        """Points that move: at each distinct frame, the points of that frame (rows sorted by frame)."""
        if not self.enabled:
            return
        import rerun as rr

        frames = np.asarray(frames)
        cut = np.flatnonzero(np.diff(frames)) + 1
        starts = np.concatenate([[0], cut]) if len(frames) else np.zeros(0, dtype=int)
        rgb = np.asarray(rgb)
        for start, chunk in zip(starts, np.split(np.asarray(points, dtype=float), cut) if len(frames) else []):
            self._at(frames[start], seconds[start])
            self.rec.log(path, rr.Points2D(chunk, colors=[rgb], radii=size / 2))
            self._scene(topic, float(seconds[start]), [_entity(path, float(seconds[start]), spheres=_spheres(chunk, rgb, size))])

    def log_line(self, path: str, topic: str, step: int, seconds: float, points: np.ndarray, rgb) -> None:
        """A line that changes over time (one planning call's reference or projection)."""
        if not self.enabled:
            return
        import rerun as rr

        self._at(step, seconds)
        self.rec.log(path, rr.LineStrips2D([points], colors=[rgb], radii=0.1))
        self._scene(topic, seconds, [_entity(path, seconds, lines=[_line(points, np.asarray(rgb), 0.2)])])

    def log_hulls(self, path: str, topic: str, step: int | None, seconds: float, polygons: list[np.ndarray], rgb) -> None:
        """Polygons in one colour, outlines only: at a step, or static (`step` None)."""
        if not self.enabled:
            return
        import rerun as rr

        if step is not None:
            self._at(step, seconds)
        rings = [np.vstack([p, p[:1]]) for p in polygons]
        self.rec.log(path, rr.LineStrips2D(rings, colors=[rgb], radii=0.1), static=step is None)
        self._scene(topic, seconds, [_entity(path, seconds, lines=[_line(p, np.asarray(rgb), 0.2, closed=True) for p in polygons])])

    def log_path(self, name: str, path: np.ndarray, rgb, topic: str) -> None:
        """A whole trajectory as a static line, e.g. a reference or a projection."""
        if not self.enabled:
            return
        import rerun as rr

        self.rec.log(name, rr.LineStrips2D([path], colors=[rgb], radii=0.12), static=True)
        self._scene(topic, 0.0, [_entity(name, 0.0, lines=[_line(path, np.asarray(rgb), 0.25)])])

    def log_series(self, path: str, steps: np.ndarray, seconds: np.ndarray, values: np.ndarray, topic: str | None = None) -> None:
        """A per-step scalar series (k_t, area, distance, ...) in one columnar send."""
        if not self.enabled:
            return
        import rerun as rr

        values = np.asarray(values, dtype=float)
        rr.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=np.asarray(steps, dtype=np.int64)),
                                       rr.TimeColumn("time", duration=np.asarray(seconds, dtype=float))],
                        columns=rr.Scalars.columns(scalars=values), recording=self.rec)
        if topic:
            channel = self._channel(topic, self._metrics_schema)
            name = path.rsplit("/", 1)[-1]
            for s, t, v in zip(steps, seconds, values):
                ns = int(round(float(t) * 1e9))
                msg = {"step": int(s), "series": path, name: (float(v) if np.isfinite(v) else None)}
                self.writer.add_message(channel, log_time=ns, data=json.dumps(msg).encode(), publish_time=ns)

    def log_figures(self, path: str, figures: dict) -> None:
        """Named figures (a solve's status, gap, time, ...) as a text document and MCAP metadata."""
        if not self.enabled:
            return
        import rerun as rr

        self.rec.log(path, rr.TextDocument(json.dumps(figures, indent=1, default=str), media_type="text/plain"), static=True)
        self.writer.add_metadata(path, {k: str(v) for k, v in figures.items()})

"""The table contracts: one pyarrow schema per table, units in field metadata.

`python -m schemas` rewrites the JSON exports beside this file; a test checks they agree.
"""

from __future__ import annotations

import pyarrow as pa

VERSION = "1"


def _f(name: str, typ: pa.DataType, unit: str = "", doc: str = "", nullable: bool = False) -> pa.Field:
    meta = {"unit": unit, "doc": doc}
    return pa.field(name, typ, nullable=nullable, metadata={k: v for k, v in meta.items() if v})


def _schema(name: str, doc: str, *fields: pa.Field) -> pa.Schema:
    return pa.schema(list(fields), metadata={"name": name, "version": VERSION, "doc": doc})


_KEYS_RECORDING = (
    _f("dataset", pa.string(), doc="inD or rounD"),
    _f("recording_id", pa.int32()),
)

TRACKS = _schema(
    "tracks",
    "Every tracked road user of every ingested recording, one row per frame (25 Hz).",
    *_KEYS_RECORDING,
    _f("location_id", pa.int32()),
    _f("track_id", pa.int32()),
    _f("frame", pa.int32()),
    _f("time", pa.float64(), "s", "frame / frame rate"),
    _f("agent_class", pa.string(), doc="the dataset's class label"),
    _f("x", pa.float64(), "m", "xCenter, local metric frame"),
    _f("y", pa.float64(), "m", "yCenter, local metric frame"),
    _f("heading", pa.float64(), "deg"),
    _f("vx", pa.float64(), "m/s"),
    _f("vy", pa.float64(), "m/s"),
    _f("ax", pa.float64(), "m/s^2"),
    _f("ay", pa.float64(), "m/s^2"),
    _f("width", pa.float64(), "m"),
    _f("length", pa.float64(), "m"),
)

TRAJECTORIES = _schema(
    "trajectories",
    "Trajectories kept by an experiment's task filter, re-timed to step 0 and downsampled.",
    _f("experiment", pa.string()),
    *_KEYS_RECORDING,
    _f("track_id", pa.int32()),
    _f("agent_class", pa.string()),
    _f("step", pa.int32(), doc="0 at the trajectory's first kept frame"),
    _f("time", pa.float64(), "s", "step * dt"),
    _f("x", pa.float64(), "m"),
    _f("vx", pa.float64(), "m/s"),
    _f("y", pa.float64(), "m"),
    _f("vy", pa.float64(), "m/s"),
)

SLICES = _schema(
    "slices",
    "Hull states y = (x, y) of every kept trajectory still present at each step.",
    _f("experiment", pa.string()),
    _f("step", pa.int32()),
    *_KEYS_RECORDING,
    _f("track_id", pa.int32()),
    _f("x", pa.float64(), "m"),
    _f("y", pa.float64(), "m"),
)

HALFSPACES = _schema(
    "halfspaces",
    "The naturalistic set: y is in hull (step, cluster) iff g_x*y_x + g_y*y_y <= h for all its facets.",
    _f("experiment", pa.string()),
    _f("method", pa.string()),
    _f("step", pa.int32()),
    _f("cluster", pa.int32()),
    _f("facet", pa.int32()),
    _f("g_x", pa.float64(), "1", "outward unit normal, x"),
    _f("g_y", pa.float64(), "1", "outward unit normal, y"),
    _f("h", pa.float64(), "m", "offset"),
)

VERTICES = _schema(
    "vertices",
    "Hull vertices in counter-clockwise order, the same polygons as the half-space table.",
    _f("experiment", pa.string()),
    _f("method", pa.string()),
    _f("step", pa.int32()),
    _f("cluster", pa.int32()),
    _f("vertex", pa.int32()),
    _f("x", pa.float64(), "m"),
    _f("y", pa.float64(), "m"),
)

NATSET_STEPS = _schema(
    "natset_steps",
    "Per-step figures of a naturalistic set (the paper's k_t, points, invalid points, area).",
    _f("experiment", pa.string()),
    _f("method", pa.string()),
    _f("step", pa.int32()),
    _f("n_clusters", pa.int32(), doc="k_t"),
    _f("n_points", pa.int32()),
    _f("n_invalid", pa.int32(), doc="noise points dropped by the clustering"),
    _f("area", pa.float64(), "m^2", "sum of the hull areas"),
)

ASSIGNMENTS = _schema(
    "assignments",
    "Which trajectory falls in which cluster at each step (-1: noise).",
    _f("experiment", pa.string()),
    _f("method", pa.string()),
    _f("step", pa.int32()),
    *_KEYS_RECORDING,
    _f("track_id", pa.int32()),
    _f("cluster", pa.int32()),
)

ALL: dict[str, pa.Schema] = {
    s.metadata[b"name"].decode(): s
    for s in (TRACKS, TRAJECTORIES, SLICES, HALFSPACES, VERTICES, NATSET_STEPS, ASSIGNMENTS)
}


def to_json(schema: pa.Schema) -> dict:
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
    return {
        **meta,
        "fields": [
            {
                "name": f.name,
                "type": str(f.type),
                "nullable": f.nullable,
                **{k.decode(): v.decode() for k, v in (f.metadata or {}).items()},
            }
            for f in schema
        ],
    }

"""The table contracts: one pyarrow schema per table, units in field metadata.

`python -m schemas` rewrites the JSON exports beside this file; a test checks they agree.
"""

from __future__ import annotations

import pyarrow as pa

from natproj_core.projection.status import Status

VERSION = "1"


def _f(name: str, typ: pa.DataType, unit: str = "", doc: str = "", nullable: bool = False, default: str = "") -> pa.Field:
    """A column; one with a `default` may be missing from a table written before it was added."""
    meta = {"unit": unit, "doc": doc, "default": default}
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
    _f("speed_limit", pa.float64(), "m/s", "recordingMeta's speedLimit: the limit wherever no sign sets another"),
)

_STATE = (
    _f("x", pa.float64(), "m"),
    _f("vx", pa.float64(), "m/s"),
    _f("y", pa.float64(), "m"),
    _f("vy", pa.float64(), "m/s"),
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
    *_STATE,
    _f("speed_limit", pa.float64(), "m/s", "the recording's speed limit (tracks)"),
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
    _f("context", pa.string(), doc="the interaction context the set is conditioned on; all: unconditioned (docs/interaction.md)",
       default="all"),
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
    _f("context", pa.string(), doc="the interaction context the set is conditioned on; all: unconditioned (docs/interaction.md)",
       default="all"),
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
    _f("context", pa.string(), doc="the interaction context the set is conditioned on; all: unconditioned (docs/interaction.md)",
       default="all"),
    _f("step", pa.int32()),
    _f("n_clusters", pa.int32(), doc="k_t"),
    _f("n_points", pa.int32()),
    _f("n_invalid", pa.int32(), doc="noise points dropped by the clustering"),
    _f("area", pa.float64(), "m^2", "sum of the hull areas"),
    _f("fallback", pa.bool_(), doc="a conditioned set's step with too few humans in its context: the unconditioned hulls",
       default="false"),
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

REFERENCE = _schema(
    "reference",
    "A trajectory to project: states x^a_0..x^a_Ta, steps 0..Ta consecutive.",
    _f("step", pa.int32()),
    *_STATE,
)

STEP_CONTEXTS = _schema(
    "step_contexts",
    "The interaction context of each step of a projection (`natproj project --contexts`); a step left out is unconditioned.",
    _f("step", pa.int32()),
    _f("context", pa.string(), doc="free, following, yielding_vehicle or yielding_pedestrian (docs/interaction.md)"),
)

HALFSPACE_SET = _schema(
    "halfspace_set",
    "One naturalistic set as half-spaces (the halfspaces table without its key columns).",
    *list(HALFSPACES)[3:],
)

_CELL = (
    _f("experiment", pa.string()),
    _f("method", pa.string()),
    _f("frame_skip", pa.int32(), doc="dphi: the set is enforced at steps dphi, 2 dphi, ..."),
    _f("reference", pa.string()),
    _f("rules", pa.string(), doc="the rules of the road the projection keeps: none or road (docs/rules.md)"),
)

PROJECTION = _schema(
    "projection",
    "A projected trajectory: states, controls (null on the last step), chosen hull (-1 if not enforced).",
    _f("step", pa.int32()),
    *_STATE,
    _f("ux", pa.float64(), "m/s^2", "control Fx / M", nullable=True),
    _f("uy", pa.float64(), "m/s^2", "control Fy / M", nullable=True),
    _f("cluster", pa.int32()),
    _f("enforced", pa.bool_()),
)

PROJECTIONS = _schema(
    "projections",
    "Every cell's projected trajectory beside its reference, with the per-step distance between them.",
    *_CELL,
    *list(PROJECTION),
    _f("ref_x", pa.float64(), "m"),
    _f("ref_y", pa.float64(), "m"),
    _f("distance", pa.float64(), "m", "|p_t - p^a_t|"),
)

SOLVES = _schema(
    "solves",
    "Solver figures of every cell of the grid.",
    *_CELL,
    _f("formulation", pa.string()),
    _f("status", pa.string(), doc=", ".join(s.value for s in Status if s is not Status.NODE_LIMIT)),
    _f("objective", pa.float64(), "1", "the projection cost, recomputed from the trajectory", nullable=True),
    _f("lower_bound", pa.float64(), "1", "proven lower bound on the cost", nullable=True),
    _f("gap", pa.float64(), "1", "relative: (objective - lower_bound) / objective", nullable=True),
    _f("solve_seconds", pa.float64(), "s"),
    _f("nodes", pa.int64()),
    _f("horizon", pa.int32(), doc="steps of the set"),
    _f("enforced_steps", pa.int32()),
    _f("reference_to_data", pa.float64(), "m", "mean distance of the reference to the nearest human trajectory", nullable=True),
    _f("projection_to_data", pa.float64(), "m", "the same for the projection", nullable=True),
    _f("message", pa.string()),
    # SCIP's own figures (formulation scip; null for the others): natproj_core.projection.scip_host
    _f("scip_status", pa.string(), doc="SCIP's getStatus()", nullable=True),
    _f("scip_dual_bound", pa.float64(), "1", "SCIP's dual bound (the certificate also holds what the plugins pruned within the gap)", nullable=True),
    _f("scip_gap", pa.float64(), "1", "SCIP's own gap", nullable=True),
    _f("qp_nodes", pa.int64(), doc="nodes whose QP the relaxator solved", nullable=True),
    _f("relaxator_seconds", pa.float64(), "s", "time in the relaxator plugin (node QPs, free bounds)", nullable=True),
    _f("branching_seconds", pa.float64(), "s", "time in the branching rule plugin", nullable=True),
    _f("propagator_seconds", pa.float64(), "s", "time in the reduced-cost fixing plugin", nullable=True),
    _f("heuristic_seconds", pa.float64(), "s", "time in the heuristic plugin's own calls", nullable=True),
    _f("solutions_accepted", pa.int64(), doc="incumbents SCIP accepted after checking them", nullable=True),
    _f("solutions_refused", pa.int64(), doc="incumbents SCIP's check refused", nullable=True),
    _f("model_seconds", pa.float64(), "s", "building SCIP's model, its search and its plugins, before the solve", nullable=True),
    _f("scip_own_seconds", pa.float64(), "s", "SCIP's solve less the time in the plugins: SCIP's own", nullable=True),
)

RULE_CHECKS = _schema(
    "rule_checks",
    "The rule monitor's verdict on every human trajectory, reference and projection of the grid, rule by rule.",
    _f("experiment", pa.string()),
    _f("subject", pa.string(), doc="human, reference or projection"),
    _f("name", pa.string(), doc="a human: dataset/recording/track; otherwise method/fs<frame skip>/reference/rules"),
    _f("rule", pa.string(), doc="the rule, in words"),
    _f("kind", pa.string(), doc="speed_limit or stop"),
    _f("passed", pa.bool_()),
    _f("margin", pa.float64(), "m/s or s", "m/s below the limit, or s standing beyond the dwell; negative: broken by that much"),
    _f("step", pa.int32(), doc="the step that decides it: the top speed in the zone, or the last before the stop line"),
    _f("x", pa.float64(), "m", "the position at that step"),
    _f("y", pa.float64(), "m"),
)

STOPS = _schema(
    "stops",
    "Every full stop of a vehicle under way in a digital-twin recording, with its cause (the twin's ground truth; real data has none).",
    *_KEYS_RECORDING,
    _f("track_id", pa.int32()),
    _f("frame", pa.int32(), doc="the first frame standing"),
    _f("cause", pa.string(), doc="leader, pedestrian, priority_vehicle, stop_sign, cautious or none (docs/twin.md)"),
    _f("other_id", pa.int32(), doc="track id of the road user that caused the stop; -1 for none"),
)

CONTEXTS = _schema(
    "contexts",
    "Each experiment trajectory's interaction context at each step, from the recording alone (docs/interaction.md).",
    _f("experiment", pa.string()),
    *_KEYS_RECORDING,
    _f("track_id", pa.int32()),
    _f("step", pa.int32()),
    _f("frame", pa.int32(), doc="the recording's frame of that step"),
    _f("context", pa.string(), doc="free, following, yielding_vehicle or yielding_pedestrian"),
    _f("other_id", pa.int32(), doc="track id of the road user that constrains the vehicle; -1 for none"),
    _f("distance", pa.float64(), "m", "gap to the leader, or the way from the vehicle's front to the conflict or the pedestrian", nullable=True),
    _f("time_to_arrive", pa.float64(), "s", "the leader's time headway, or the other's time to the conflict or the path", nullable=True),
    _f("held_out", pa.bool_(), doc="a trajectory of a recording the experiment holds out of its sets (data/held_out)",
       default="false"),
)

# The columns of SOLVES that come from a result's `stats`.
SOLVE_STATS = ("scip_status", "scip_dual_bound", "scip_gap", "qp_nodes", "relaxator_seconds", "branching_seconds",
               "propagator_seconds", "heuristic_seconds", "solutions_accepted", "solutions_refused", "model_seconds",
               "scip_own_seconds")

ALL: dict[str, pa.Schema] = {
    s.metadata[b"name"].decode(): s
    for s in (TRACKS, TRAJECTORIES, SLICES, HALFSPACES, VERTICES, NATSET_STEPS, ASSIGNMENTS,
              REFERENCE, STEP_CONTEXTS, HALFSPACE_SET, PROJECTION, PROJECTIONS, SOLVES, RULE_CHECKS, STOPS, CONTEXTS)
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

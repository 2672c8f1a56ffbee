"""Table contracts shared by every stage (see tables.py)."""

from schemas.tables import (
    ALL,
    ASSIGNMENTS,
    CONTEXTS,
    HALFSPACE_SET,
    HALFSPACES,
    NATSET_STEPS,
    PROJECTION,
    PROJECTIONS,
    REFERENCE,
    RULE_CHECKS,
    SLICES,
    SOLVE_STATS,
    SOLVES,
    STEP_CONTEXTS,
    STOPS,
    TRACKS,
    TRAJECTORIES,
    VERSION,
    VERTICES,
    to_json,
)

__all__ = [
    "ALL", "ASSIGNMENTS", "CONTEXTS", "HALFSPACE_SET", "HALFSPACES", "PROJECTION", "PROJECTIONS", "REFERENCE", "RULE_CHECKS", "SOLVE_STATS", "SOLVES", "STEP_CONTEXTS", "STOPS", "NATSET_STEPS", "SLICES", "TRACKS", "TRAJECTORIES",
    "VERSION", "VERTICES", "to_json",
]

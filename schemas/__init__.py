"""Table contracts shared by every stage (see tables.py)."""

from schemas.tables import (
    ALL,
    ASSIGNMENTS,
    HALFSPACE_SET,
    PROJECTION,
    PROJECTIONS,
    REFERENCE,
    SOLVE_STATS,
    SOLVES,
    HALFSPACES,
    NATSET_STEPS,
    SLICES,
    TRACKS,
    TRAJECTORIES,
    VERSION,
    VERTICES,
    to_json,
)

__all__ = [
    "ALL", "ASSIGNMENTS", "HALFSPACE_SET", "HALFSPACES", "PROJECTION", "PROJECTIONS", "REFERENCE", "SOLVE_STATS", "SOLVES", "NATSET_STEPS", "SLICES", "TRACKS", "TRAJECTORIES",
    "VERSION", "VERTICES", "to_json",
]

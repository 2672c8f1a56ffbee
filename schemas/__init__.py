"""Table contracts shared by every stage (see tables.py)."""

from schemas.tables import (
    ALL,
    ASSIGNMENTS,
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
    "ALL", "ASSIGNMENTS", "HALFSPACES", "NATSET_STEPS", "SLICES", "TRACKS", "TRAJECTORIES",
    "VERSION", "VERTICES", "to_json",
]

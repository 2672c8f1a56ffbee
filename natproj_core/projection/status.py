"""How a projection ended: one enum for every formulation, the command line's JSON line, the
solves table and the reports. Its values are the strings in the files, so old outputs still read."""

from __future__ import annotations

from enum import StrEnum


class Status(StrEnum):
    OPTIMAL = "optimal"  # a trajectory, certified within the requested gap
    TIME_LIMIT = "time_limit"  # stopped at the time limit; a trajectory if one was found
    # stopped at a caller's node budget (the stop rule's window search, docs/rules.md), a
    # trajectory if one was found; never a projection's own status
    NODE_LIMIT = "node_limit"
    INFEASIBLE = "infeasible"  # proved: no trajectory satisfies the set
    ERROR = "error"  # the solver failed, or its result failed the certificate check

    @property
    def has_trajectory(self) -> bool:
        """Whether a result of this status may carry a trajectory (a time or node limit may come without one)."""
        return self in (Status.OPTIMAL, Status.TIME_LIMIT, Status.NODE_LIMIT)

"""The formulations a projection can be solved with (no heavy imports: the CLI reads this)."""

from __future__ import annotations

from enum import Enum

from natproj_core.common.errors import InputError


class Formulation(str, Enum):
    SCIP = "scip"  # SCIP's branch-and-bound hosting the engine's plugins (natproj_core.projection.scip_host)
    ENGINE = "engine"  # the engine's own best-first search (natproj_core.projection.engine)
    PAPER = "paper"  # the paper's CVXPY + SCIP model, big-M 1000 (natproj_core.projection.baseline)



def formulation(name: str | Formulation) -> Formulation:
    """The formulation of that name; a ValueError naming the known ones otherwise."""
    try:
        return Formulation(name)
    except ValueError:
        raise InputError(f"unknown formulation {name!r} (known: {', '.join(f.value for f in Formulation)})") from None

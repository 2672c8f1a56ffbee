"""One place for each default of a projection. Library signatures and the command line take
them from here; params.yaml's `project` section overrides them for the pipeline."""

from __future__ import annotations

from natproj_core.projection.formulation import Formulation

FORMULATION = Formulation.SCIP
GAP = 1e-4  # relative optimality gap (absolute below a cost of 1, see problem.GAP_FLOOR)
TIME_LIMIT = 60.0  # s per solve
GAMMA = 0.1  # control effort weight
DT = 0.08  # s: 25 Hz recordings downsampled by 2
MASS = 1.0  # kg; with M = 1 the control is an acceleration
BENCH_BASELINE_TIME_LIMIT = 60.0  # s per solve of the paper's formulation in the bench
BENCH_REPEATS = 3  # runs of engine and scip per bench cell; the fastest of each is reported

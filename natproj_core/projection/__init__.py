"""Projection into a natset: the problem, the banded QP, the engine, SCIP hosting it, the paper's
baseline, references and planners, the online Projector, the closed loop, grid cells and the bench."""

"""Sets conditioned on the interaction context: the context's own hulls where enough humans were
in it, the unconditioned set's elsewhere, and projections into them optimal against brute force."""

from __future__ import annotations

import numpy as np
import pandas as pd

from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.problem import ProjectionProblem
from natproj_core.projection.solve import project
from natproj_core.sets.clustering import Unimodal
from natproj_core.sets.conditioned import build_conditioned, for_context
from natproj_core.sets.natset import NatSet, build_natset
from tests.oracle import brute_force

STEPS = 8


def _humans(seed: int = 0, per_step: float = 1.0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Three lanes of four humans each, moving along x; those of the lane at y = 0 yield to a
    pedestrian from step 0 to 4, the rest drive free."""
    rng = np.random.default_rng(seed)
    rows, ctx = [], []
    for lane, y in enumerate((0.0, 6.0, 12.0)):
        for i in range(4):
            tid = 4 * lane + i
            for t in range(STEPS):
                rows.append(("inD", 1, tid, t, per_step * t + rng.normal(0, 0.3), y + rng.normal(0, 0.3)))
                ctx.append(("inD", 1, tid, t, "yielding_pedestrian" if lane == 0 and t <= 4 else "free"))
    keys = ["dataset", "recording_id", "track_id", "step"]
    return pd.DataFrame(rows, columns=[*keys, "x", "y"]), pd.DataFrame(ctx, columns=[*keys, "context"])


def test_a_context_has_its_own_hulls_where_its_humans_were_and_falls_back_elsewhere():
    slices, contexts = _humans()
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, contexts, base, Unimodal())
    yielding = sets["yielding_pedestrian"]
    assert yielding.natset.horizon == base.horizon == STEPS
    assert yielding.fallback == (False,) * 5 + (True,) * 3
    for t in range(5):
        own = sum(h.area for h in yielding.natset.steps[t])
        assert own < 0.2 * sum(h.area for h in base.steps[t]), t  # one lane, not the three
        lane = slices[(slices["step"] == t) & (slices["track_id"] < 4)][["x", "y"]].to_numpy()
        assert all(yielding.natset.locate(t, p)[0] >= 0 for p in lane)
    assert all(yielding.natset.steps[t] is base.steps[t] for t in range(5, STEPS))
    assert sets["free"].fallback == (False,) * STEPS


def test_a_context_nobody_was_in_is_the_unconditioned_set():
    slices, contexts = _humans()
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, contexts, base, Unimodal())
    following = for_context(sets, "following", base)
    assert following.natset is base and following.own_steps == 0
    assert for_context(sets, "yielding_pedestrian", base) is sets["yielding_pedestrian"]


def test_projections_into_a_conditioned_set_are_optimal_against_brute_force():
    """The free lanes' hull and, while its humans yield, the yielding lane's, as one union per
    step: the engine and SCIP find the enumerated optimum."""
    slices, contexts = _humans(seed=3, per_step=0.1)  # 1 m/s at dt = 0.1 s
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, contexts, base, Unimodal())
    free, yielding = sets["free"].natset, sets["yielding_pedestrian"].natset
    fused = NatSet(tuple(free.steps[t] + (yielding.steps[t] if t <= 4 else ()) for t in range(STEPS)))
    x0 = np.array([0.0, 1.0, 8.0, 0.0])
    t = np.arange(STEPS)
    ref = np.column_stack([0.1 * t, np.ones(STEPS), np.linspace(8.0, 2.0, STEPS), np.zeros(STEPS)])
    ref[0] = x0
    problem = ProjectionProblem(ref, fused, frame_skip=1, gamma=0.1, dynamics=DoubleIntegrator(dt=0.1))
    best, _ = brute_force(problem)
    assert np.isfinite(best)
    for formulation in ("engine", "scip"):
        r = project(problem, formulation, gap=1e-9, isolate=False)
        assert r.status == "optimal" and abs(r.objective - best) <= 1e-5 * best, formulation


def test_set_tables_written_before_contexts_still_read_as_the_unconditioned_set(tmp_path):
    import schemas
    from natproj_core.data.tableio import read_table
    from natproj_core.projection.online import Projector
    from natproj_core.sets.conditioned import UNCONDITIONED, unconditioned

    slices, contexts = _humans()
    base = build_natset(slices, Unimodal()).natset
    old = base.halfspace_table().assign(experiment="e", method="unimodal")  # no context column
    old.to_parquet(tmp_path / "old.parquet")
    back = read_table(tmp_path / "old.parquet", schemas.HALFSPACES)
    assert (back["context"] == UNCONDITIONED).all() and len(unconditioned(back)) == len(old)
    sets = build_conditioned(slices, contexts, base, Unimodal())
    both = pd.concat([back, sets["yielding_pedestrian"].natset.halfspace_table().assign(
        experiment="e", method="unimodal", context="yielding_pedestrian")], ignore_index=True)
    assert len(Projector.from_table(both).natset.steps[1]) == len(base.steps[1])
    own = Projector.from_table(both, context="yielding_pedestrian").natset
    assert sum(h.area for h in own.steps[1]) < sum(h.area for h in base.steps[1])

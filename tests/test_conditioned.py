"""Sets conditioned on the interaction context: the unconditioned set cut to where the context's
humans were, the unconditioned set itself for a context without them, and projections into
them optimal against brute force."""

from __future__ import annotations

import numpy as np
import pandas as pd

from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.problem import ProjectionProblem
from natproj_core.projection.solve import project
from natproj_core.sets.clustering import Unimodal
from natproj_core.sets.conditioned import SUPPORT_MIN_POINTS, build_conditioned, for_context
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


def _inside(hull, supports) -> bool:
    return bool((np.min([p.violation(hull.vertices) for p in supports], axis=0) <= 1e-6).all())


def test_a_context_is_the_unconditioned_set_cut_to_where_its_humans_were():
    slices, contexts = _humans(per_step=0.5)
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, contexts, base)
    yielding, free = sets["yielding_pedestrian"], sets["free"]
    assert yielding.natset.horizon == free.natset.horizon == base.horizon == STEPS
    assert yielding.fallback == free.fallback == (False,) * STEPS and yielding.support
    assert yielding.points == (4,) * 5 + (0,) * 3
    for t in range(STEPS):
        assert all(_inside(h, yielding.support) for h in yielding.natset.steps[t]), t
    for t in range(5):
        own = sum(h.area for h in yielding.natset.steps[t])
        assert own < 0.2 * sum(h.area for h in base.steps[t]), t  # one lane, not the three
        here = slices[slices["step"] == t]
        lane = here[here["track_id"] < 4][["x", "y"]].to_numpy()
        assert all(yielding.natset.locate(t, p)[0] >= 0 for p in lane)
        others = here[here["track_id"] >= 4][["x", "y"]].to_numpy()
        assert all(free.natset.locate(t, p)[0] >= 0 for p in others)
        assert all(free.natset.locate(t, p)[0] < 0 for p in lane), "the yielding lane was never driven free there"


def test_a_context_without_a_support_is_the_unconditioned_set():
    slices, contexts = _humans()
    few = contexts.copy()
    few.loc[(few["track_id"] == 0) & (few["step"] < SUPPORT_MIN_POINTS - 1), "context"] = "following"
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, few, base)
    assert sets["following"].fallback == (True,) * STEPS and sets["following"].natset is base
    assert for_context(sets, "yielding_vehicle", base).natset is base
    assert for_context(sets, "yielding_vehicle", base).own_steps == 0
    assert for_context(sets, "yielding_pedestrian", base) is sets["yielding_pedestrian"]


def test_projections_into_a_conditioned_set_are_optimal_against_brute_force():
    """The free lanes and, while its humans yield, the yielding lane, as one union per step: the
    engine and SCIP find the enumerated optimum."""
    slices, contexts = _humans(seed=3, per_step=0.1)  # 1 m/s at dt = 0.1 s
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, contexts, base)
    free, yielding = sets["free"].natset, sets["yielding_pedestrian"].natset
    fused = NatSet(tuple(free.steps[t] + (yielding.steps[t] if t <= 4 else ()) for t in range(STEPS)))
    x0 = np.array([0.0, 1.0, 6.0, 0.0])  # on the free lane at y = 6, heading for the yielding one at 0
    t = np.arange(STEPS)
    ref = np.column_stack([0.1 * t, np.ones(STEPS), np.linspace(6.0, 1.0, STEPS), np.zeros(STEPS)])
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
    sets = build_conditioned(slices, contexts, base)
    both = pd.concat([back, sets["yielding_pedestrian"].natset.halfspace_table().assign(
        experiment="e", method="unimodal", context="yielding_pedestrian")], ignore_index=True)
    assert len(Projector.from_table(both).natset.steps[1]) == len(base.steps[1])
    own = Projector.from_table(both, context="yielding_pedestrian").natset
    assert sum(h.area for h in own.steps[1]) < sum(h.area for h in base.steps[1])

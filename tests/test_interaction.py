"""The online projection given the other road users: it yields when someone is there to yield to,
and drives as the free humans did when nobody is, on a road and humans written here."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from natproj_core.common.errors import InputError
from natproj_core.data.context import Context
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.interaction import ContextSelector, RoadUser
from natproj_core.projection.online import Projector
from natproj_core.sets.clustering import Unimodal
from natproj_core.sets.conditioned import UNCONDITIONED, build_conditioned
from natproj_core.sets.natset import build_natset

DT = 0.08
STEPS = 70
SPEED = 8.0
CROSSING = 24.0  # m along the road (x) where pedestrians cross it
WAIT = 15.0  # m: where the humans who yielded to them stood (their centre)
KEYS = ["dataset", "recording_id", "track_id", "step"]


def _humans() -> tuple[pd.DataFrame, pd.DataFrame]:
    """Twelve humans along y = 0 from x = 0: six drove on at 8 m/s, six braked to stand at WAIT
    for a pedestrian on the crossing."""
    rng = np.random.default_rng(0)
    t = np.arange(STEPS) * DT
    rows, ctx = [], []
    for i in range(12):
        free = i < 6
        x = SPEED * t if free else WAIT * (1 - np.exp(-SPEED * t / WAIT))
        for k in range(STEPS):
            rows.append(("inD", 1, i, k, x[k] + rng.normal(0, 0.2), rng.normal(0, 0.3)))
            ctx.append(("inD", 1, i, k, "free" if free else "yielding_pedestrian"))
    return pd.DataFrame(rows, columns=[*KEYS, "x", "y"]), pd.DataFrame(ctx, columns=[*KEYS, "context"])


@pytest.fixture(scope="module")
def projector() -> Projector:
    slices, contexts = _humans()
    base = build_natset(slices, Unimodal()).natset
    sets = build_conditioned(slices, contexts, base)
    table = pd.concat([base.halfspace_table().assign(context=UNCONDITIONED)]
                      + [cs.natset.halfspace_table().assign(context=c) for c, cs in sets.items()], ignore_index=True)
    return Projector.with_contexts(table, DoubleIntegrator(dt=DT))


def _reference(n: int = STEPS) -> np.ndarray:
    t = np.arange(n) * DT
    return np.column_stack([SPEED * t, np.full(n, SPEED), np.zeros(n), np.zeros(n)])


PEDESTRIAN = RoadUser(7, "pedestrian", np.array([CROSSING, 0.0, 0.0, 0.0]))


def test_a_pedestrian_on_the_crossing_is_yielded_to_until_the_plan_ends():
    contexts = ContextSelector(DT).contexts(_reference(), [PEDESTRIAN])
    assert contexts[0] is Context.FREE  # 24 m ahead: further than a driver looks for pedestrians
    first = contexts.index(Context.YIELDING_PEDESTRIAN)
    assert set(contexts[first:]) == {Context.YIELDING_PEDESTRIAN}, "the yield holds after the reference passes them"


def test_a_pedestrian_who_walks_off_the_road_is_yielded_to_no_longer():
    walking = RoadUser(7, "pedestrian", np.array([CROSSING, 0.0, -1.0, 1.4]))
    contexts = ContextSelector(DT).contexts(_reference(), [walking])
    assert Context.YIELDING_PEDESTRIAN in contexts and contexts[-1] is Context.FREE


def test_the_projection_stops_before_a_pedestrian_and_drives_through_without_one(projector):
    ref = _reference()
    stopping = projector.project(ref, t0=0, others=[PEDESTRIAN])
    projector.reset()
    free = projector.project(ref, t0=0, others=[])
    projector.reset()
    blind = projector.project(ref, t0=0)
    assert stopping.status == free.status == blind.status == "optimal"
    assert stopping.states[:, 0].max() < CROSSING - 5.0, "it stands back from the crossing"
    assert free.states[-1, 0] > CROSSING + 10.0, "nobody there: through"
    assert set(free.stats["contexts"]) == {"free"} and "contexts" not in blind.stats
    assert "yielding_pedestrian" in stopping.stats["contexts"]


def test_a_call_given_others_needs_the_contexts_sets():
    slices, _ = _humans()
    plain = Projector(build_natset(slices, Unimodal()).natset, DoubleIntegrator(dt=DT))
    with pytest.raises(InputError, match="contexts' sets"):
        plain.project(_reference(), others=[PEDESTRIAN])


def test_a_table_without_contexts_cannot_give_them():
    slices, _ = _humans()
    table = build_natset(slices, Unimodal()).natset.halfspace_table()
    with pytest.raises(InputError, match="no context's set"):
        Projector.with_contexts(table)


def test_a_road_user_with_a_bad_state_is_refused():
    with pytest.raises(InputError, match="road user 3: state must be 4 finite numbers"):
        RoadUser(3, "car", np.array([1.0, np.nan, 0.0, 0.0]))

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


def test_a_hull_clipped_by_a_half_plane_keeps_its_side():
    from natproj_core.sets.hulls import from_vertices

    square = from_vertices(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]]))
    ahead = np.array([1.0, 0.0])
    half = square.clipped(ahead, 1.0)
    assert half.area == pytest.approx(2.0) and half.vertices[:, 0].max() == pytest.approx(1.0)
    assert square.clipped(ahead, 5.0) is square and square.clipped(ahead, -1.0) is None
    slanted = square.clipped(np.array([1.0, 1.0]) / np.sqrt(2), 2.0 / np.sqrt(2))  # x + y <= 2
    assert slanted.area == pytest.approx(2.0) and (slanted.vertices.sum(axis=1) <= 2 + 1e-9).all()


def _ahead_of_ego(x: float, vx: float, agent_class: str = "car", vy: float = 0.0, y: float = 0.0) -> RoadUser:
    return RoadUser(9, agent_class, np.array([x, vx, y, vy]))


def test_a_slow_leader_ahead_is_followed_at_the_standstill_gap():
    from natproj_core.projection.interaction import STANDSTILL_GAP

    leader = _ahead_of_ego(14.0, 1.0)
    situations = ContextSelector(DT).situations(_reference(40), [leader])
    assert {s.context for s in situations} == {Context.FOLLOWING}
    for k, s in enumerate(situations):
        rear = 14.0 + k * DT * 1.0 - 0.5 * 4.5
        assert s.limit.offset == pytest.approx(rear - STANDSTILL_GAP - 0.5 * 4.5)


def test_the_projection_keeps_behind_a_slow_leader(projector):
    leader = _ahead_of_ego(12.0, 1.0)
    r = projector.project(_reference(), t0=0, others=[leader])
    projector.reset()
    assert r.status == "optimal"
    t = np.arange(len(r.states)) * DT
    gap = (12.0 + t * 1.0 - 2.25) - (r.states[:, 0] + 2.25)
    assert gap[2:].min() >= 2.0 - 1e-6, "bumper to bumper, the standstill gap or more"


def test_a_car_with_priority_crossing_ahead_is_waited_for():
    """A car from the right crossing the ego's road at x = 20 within the critical gap: the ego's
    rows before it passes are yielding and their line keeps the ego's front before its way."""
    crossing = RoadUser(5, "car", np.array([20.0, 0.0, -25.0, 6.0]))  # reaches y = 0 in about 4 s
    situations = ContextSelector(DT).situations(_reference(40), [crossing])
    assert situations[0].context is Context.YIELDING_VEHICLE and situations[0].limit is not None
    line = situations[0].limit
    front = line.offset + 2.25
    # Its way is looked at every 0.2 s (1.2 m apart here): the clearance's edge is met within that.
    assert 20.0 - 2.0 - 0.1 <= front <= 20.0 - 2.0 + 0.6, "the front stops at the clearance round its way"


def test_the_braking_rows_allow_what_braking_takes_off_before_the_line():
    """The rows' least allowed speed towards a line d ahead is sqrt(2 a d) where they touch the
    curve, and never less (they are its tangents): never more than a little above it either."""
    from natproj_core.projection.interaction import BRAKING, BRAKING_TANGENTS, Limit

    line = Limit(np.array([0.6, 0.8]), 10.0, 12.0)
    pos, vel, rhs = line.braking_rows(BRAKING, np.inf)
    assert pos[0] @ (10.0 * line.normal) == pytest.approx(rhs[0]) and not vel[0].any(), "behind the line itself"
    pos, vel, rhs = pos[1:], vel[1:], rhs[1:]
    for d in np.linspace(0.0, 40.0, 401):
        p = (10.0 - d) * line.normal
        allowed = float(((rhs - pos @ p) / (vel @ line.normal)).min())  # n . v at most, along the normal
        curve = np.sqrt(2 * BRAKING * d)
        assert allowed >= curve - 1e-9 and allowed <= curve + 0.5 * BRAKING_TANGENTS[0] + 0.25 * curve
    touch = BRAKING_TANGENTS[2] ** 2 / (2 * BRAKING)
    p = (10.0 - touch) * line.normal
    assert float(((rhs - pos @ p) / (vel @ line.normal)).min()) == pytest.approx(BRAKING_TANGENTS[2])
    moving = Limit(line.normal, 10.0, 12.0, clears=False, speed=3.0)  # a leader's rear moving away
    assert moving.braking_rows(BRAKING, np.inf)[2][1:] == pytest.approx(rhs + 3.0)


def test_a_line_passed_by_the_next_step_holds_the_ego_there_not_behind_it():
    """The current state fixes the next step's position: a line the ego passes by then moves to
    it (standing there), so that no plan has to drive backwards to keep it."""
    from natproj_core.projection.interaction import HOLD_SLACK, Limit

    line = Limit(np.array([1.0, 0.0]), 10.0, 14.0)
    now, next_step = np.array([9.9, 0.0]), np.array([10.4, 0.0])
    held = line.from_here(np.vstack([now, next_step]), 2.25)
    assert held.offset == pytest.approx(10.4 + HOLD_SLACK)
    assert line.from_here(now, 2.25) is line
    assert line.from_here(np.vstack([now, [11.8, 0.0]]), 2.25) is None, "its front is at the edge: it clears it"


def test_the_projection_brakes_for_a_pedestrian_in_time(projector):
    """Coming at 8 m/s to a pedestrian on the crossing, every state of the plan keeps its speed
    towards the line within what braking at BRAKING takes off before it."""
    from natproj_core.projection.interaction import BRAKING, BRAKING_TANGENTS

    r = projector.project(_reference(), t0=0, others=[PEDESTRIAN])
    projector.reset()
    assert r.status == "optimal"
    situations = projector.interaction.selector.situations(_reference(), [PEDESTRIAN])
    lines = [(k, s.limit) for k, s in enumerate(situations) if k >= 1 and s.limit is not None]
    assert lines, "the pedestrian gives the plan a line"
    for k, line in lines:
        d = line.offset - float(line.normal @ r.states[k, [0, 2]])
        toward = float(line.normal @ r.states[k, [1, 3]])
        assert d >= -1e-6 and toward <= np.sqrt(2 * BRAKING * max(d, 0.0)) + 0.5 * BRAKING_TANGENTS[0] + 1e-6


def _parting_paths():
    """Two recorded paths that share an entry and part after it: straight on, and a right turn."""
    x = np.arange(0.0, 60.0, 0.5)
    straight = np.column_stack([x, np.zeros_like(x)])
    turn = np.vstack([np.column_stack([np.arange(0.0, 20.0, 0.5), np.full(40, 0.5)]),
                      np.column_stack([np.full(40, 20.0), 0.5 - np.arange(0.5, 20.5, 0.5)])])
    return straight, turn


def test_a_drive_keeps_to_its_route_where_the_recorded_paths_part():
    from natproj_core.projection.interaction import ContextSelector

    straight, turn = _parting_paths()
    selector = ContextSelector(0.08, paths=[straight, turn])
    way = selector.beyond(np.array([10.0, -0.3]), 0.0)  # nearest the straight path: its route
    assert np.abs(way[:, 1]).max() < 1e-9
    way = selector.beyond(np.array([10.0, 0.4]), 0.0)  # now nearer the turn, still by the route
    assert np.abs(way[:, 1]).max() < 1e-9, "the way goes on along the route, not the nearest path"
    selector.reset()
    assert selector.beyond(np.array([10.0, 0.4]), 0.0)[:, 1].min() < -5.0, "a new drive takes the nearest"


def test_no_way_on_along_a_path_further_than_a_lane_away():
    from natproj_core.projection.interaction import ContextSelector

    straight, _ = _parting_paths()
    selector = ContextSelector(0.08, paths=[straight + [0.0, 10.0]])
    assert selector.beyond(np.array([10.0, 0.0]), 0.0) is None
    assert selector.route is None


def test_the_plan_gains_speed_towards_a_line_at_pull_away_at_most():
    """A line far ahead allows any speed by the braking curve; the last row of each state still
    holds the speed towards it to now's plus PULL_AWAY per second."""
    from natproj_core.data.context import Context
    from natproj_core.projection.interaction import BRAKING_TANGENTS, PULL_AWAY, Limit, Situation, braking_rows

    line = Limit(np.array([1.0, 0.0]), 500.0, 502.0)
    x0 = np.array([0.0, 4.0, 0.0, 1.0])
    rows = braking_rows([Situation(Context.YIELDING_VEHICLE, line)] * 5, x0, 0.1)
    per_state = len(BRAKING_TANGENTS) + 2
    assert len(rows) == 4 * per_state and set(rows.step) == {1, 2, 3, 4}, "states 1..4, none for state 0"
    last = rows.rhs[per_state - 1::per_state]
    assert last == pytest.approx(4.0 + PULL_AWAY * 0.1 * np.arange(1, 5))


def _boxes(centres: list[float]):
    """One 4 m square hull per step, centred at (x, 0) for each x of `centres`."""
    from natproj_core.sets.hulls import from_vertices
    from natproj_core.sets.natset import NatSet

    square = np.array([[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]])
    return NatSet(tuple((from_vertices(square + [x, 0.0]),) for x in centres))


def test_a_context_set_out_of_reach_gives_way_to_the_unconditioned_one():
    """The free humans were 30 m on by then: the ego coming at 5 m/s is held to the
    unconditioned set (where it can be), not made to leap to them."""
    from natproj_core.data.context import Context
    from natproj_core.projection.interaction import ContextSelector, InteractionSets, Situation

    dt, x0 = 0.08, np.array([0.0, 5.0, 0.0, 0.0])
    base = _boxes([5.0 * dt * t for t in range(10)])
    free = _boxes([30.0 + 5.0 * dt * t for t in range(10)])
    sets = InteractionSets({"free": free}, ContextSelector(dt))
    window = sets.window(base, 0, [Situation(Context.FREE)] * 10, x0, 0.0, ahead=2)
    assert all(window.steps[t] is base.steps[t] for t in range(10))
    near = _boxes([2.0 + 5.0 * dt * t for t in range(10)])
    sets = InteractionSets({"free": near}, ContextSelector(dt))
    window = sets.window(base, 0, [Situation(Context.FREE)] * 10, x0, 0.0, ahead=2)
    assert all(window.steps[t] is near.steps[t] for t in range(10)), "a set in reach is the context's own"


def test_a_step_out_of_reach_holds_the_ego_to_its_reach_alone():
    from natproj_core.data.context import Context
    from natproj_core.projection.interaction import (
        REACH_ACCEL,
        REACH_MARGIN,
        ContextSelector,
        InteractionSets,
        Situation,
    )

    dt, x0 = 0.08, np.array([0.0, 5.0, 0.0, 0.0])
    base = _boxes([5.0 * dt * t if t < 5 else 50.0 for t in range(10)])  # the humans leap on at step 5
    window = InteractionSets({}, ContextSelector(dt)).window(base, 0, [Situation(Context.FREE)] * 10, x0, 0.0, ahead=2)
    assert all(window.steps[t] is base.steps[t] for t in range(5))
    for t in range(5, 10):
        (hull,) = window.steps[t]
        coasting = np.array([5.0 * dt * t, 0.0])
        assert hull.distance(coasting) == 0.0
        radius = REACH_MARGIN + 0.5 * REACH_ACCEL * (t * dt) ** 2
        assert np.linalg.norm(hull.vertices - coasting, axis=1).max() == pytest.approx(radius / np.cos(np.pi / 8))


def test_an_ego_that_waited_starts_where_the_humans_were_earlier():
    """The humans, 4 m wide, passed x = 10 about step 5 and went on; an ego standing there at
    step 20 starts its window at step 4, whose step 6 (the first enforced) still holds it."""
    from natproj_core.projection.interaction import ContextSelector, InteractionSets

    base = _boxes([2.0 * t for t in range(40)])
    sets = InteractionSets({}, ContextSelector(0.08))
    assert sets.start(base, 20, np.array([10.0, 0.0, 0.0, 0.0]), 2) == 4
    assert sets.start(base, 20, np.array([40.0, 25.0, 0.0, 0.0]), 2) == 20, "an ego keeping up with the humans starts at t0"


def test_a_creeping_ego_keeps_the_heading_it_had_under_way():
    """A plan braked along a line's normal creeps on sideways; the labels still look ahead the
    way the vehicle points."""
    from natproj_core.projection.interaction import headings

    states = np.array([[0.0, 5.0, 0.0, 0.0], [0.4, 2.0, 0.0, 0.0], [0.6, 0.3, 0.0, 0.5]])
    assert headings(states) == pytest.approx([0.0, 0.0, 0.0])
    creeping = states[2:].repeat(3, axis=0)
    assert headings(creeping, hint=0.2) == pytest.approx([0.2, 0.2, 0.2]), "none under way: the hint"

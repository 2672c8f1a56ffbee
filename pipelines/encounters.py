"""The closed loop among other road users (docs/interaction.md, "The closed loop among others"):
the driven vehicle takes the place of a human of a recording the experiment holds out of its
sets, among that recording's other road users replayed, projected by the context-aware
Projector. Beside the first of them, the same start with nobody there, and the projector blind
to others (the unconditioned set): the free trip it should not be slower than."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.dataset as ds
from scipy.spatial.distance import cdist

import schemas
from natproj_core.common.errors import InputError
from natproj_core.common.runlog import RunLog
from natproj_core.data.context import Context
from natproj_core.data.lanelet import load_map
from natproj_core.data.tableio import atomic_path, read_table
from natproj_core.projection.closed_loop import LoopConfig, LoopRun, summary
from natproj_core.projection.closed_loop import drive as drive_loop
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.encounters import MapPriority, Replay, conflicts, crossing_check
from natproj_core.projection.online import Projector
from natproj_core.projection.references import Planner
from natproj_core.sets.natset import NatSet
from pipelines import layout
from pipelines.logs import lane_lines
from pipelines.params.base import Params
from pipelines.params.closed_loop import ClosedLoopSpec

YIELDS = (Context.YIELDING_PEDESTRIAN.value, Context.YIELDING_VEHICLE.value)
KEYS = ["dataset", "recording_id", "track_id"]
CONTEXT_CODES = {c.value: k for k, c in enumerate(Context)}  # the context series of the run log
OTHERS_RGB = {"pedestrian": (255, 127, 14), "bicycle": (148, 103, 189)}
VEHICLES_RGB = (120, 120, 120)
FREE_DRIVES = ("alone", "blind")  # the free trip's: the projector given nobody, and blind to others
FREE_RGB = dict(zip(FREE_DRIVES, ((40, 200, 60), (230, 40, 40))))


@dataclass(frozen=True)
class Encounter:
    """A held-out human the driven vehicle replaces: where and when it started, and its state."""

    dataset: str
    recording_id: int
    track_id: int
    start_frame: int
    x0: np.ndarray
    yield_steps: int  # the human's steps in a yielding context

    @property
    def name(self) -> str:
        return f"{self.dataset}{self.recording_id:02d}-{self.track_id}"


def choose(held: pd.DataFrame, labels: pd.DataFrame, count: int) -> list[Encounter]:
    """`count` held-out humans, by turns the one that yielded longest to a pedestrian and to a
    vehicle (of those not chosen yet; a context nobody yielded in gives its turn up)."""
    mine = labels[labels["held_out"]]
    if mine.empty:
        raise InputError("no held-out humans to replace: list recordings under experiments.<name>.held_out")
    queues = []  # per yielding context, its humans longest first
    for c in YIELDS:
        steps = mine.assign(y=mine["context"] == c).groupby(KEYS)["y"].sum().sort_values(ascending=False, kind="stable")
        queues.append([k for k, n in steps.items() if n > 0])
    picked: list[tuple] = []
    while len(picked) < count and any(queues):
        for queue in queues:
            while queue and queue[0] in picked:
                queue.pop(0)
            if queue and len(picked) < count:
                picked.append(queue.pop(0))
    first = mine[mine["step"] == 0].set_index(KEYS)["frame"]
    start = held[held["step"] == 0].set_index(KEYS)
    steps = mine.assign(y=mine["context"].isin(YIELDS)).groupby(KEYS)["y"].sum()
    return [Encounter(k[0], int(k[1]), int(k[2]), int(first.loc[k]), start.loc[k][["x", "vx", "y", "vy"]].to_numpy(float),
                      int(steps.loc[k])) for k in picked]


def trip_seconds(run: LoopRun, distance: float, dt: float) -> float:
    """How long the drive took to cover `distance` along its path, or would at its last speed
    past its end (inf if it stood at the end)."""
    path = run.path[:, [0, 2]]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    reached = np.flatnonzero(s >= distance)
    if len(reached):
        return float(reached[0] * dt)
    speed = float(np.hypot(*run.path[-1, [1, 3]]))
    return float((len(s) - 1) * dt + (distance - s[-1]) / speed) if speed > 0 else float("inf")


def _covered(run: LoopRun) -> float:
    return float(np.linalg.norm(np.diff(run.path[:, [0, 2]], axis=0), axis=1).sum())


PEDESTRIAN_NEAR = 10.0  # m from the driven path: the pedestrians an encounter's picture shows


@dataclass(frozen=True)
class Panel:
    """An encounter's picture: the driven path, the recorded one of the human it replaced, the
    pedestrians that came near it and the vehicles whose ways crossed or merged into it."""

    name: str
    title: str
    driven: np.ndarray
    human: np.ndarray
    pedestrians: tuple[np.ndarray, ...]
    vehicles: tuple[np.ndarray, ...]

    @classmethod
    def of(cls, e: Encounter, driven: np.ndarray, human: np.ndarray, replay: Replay, figures: dict) -> Panel:
        peds = []
        for pid in replay.ids(frozenset({"pedestrian"})):
            way = replay.track(pid)
            way = way[np.isfinite(way[:, 0])]
            if len(way) and cdist(way, driven).min() <= PEDESTRIAN_NEAR:
                peds.append(way)
        vehicles = tuple(w[np.isfinite(w[:, 0])] for w in (replay.track(c["other"]) for c in figures["conflicts"]))
        pet = figures["least_pet_with_priority_s"]
        title = (f"{e.name}: {figures['crossing_entries_while_occupied']} entries while occupied, "
                 f"{figures['passed_ahead_of_pedestrians_walking_in']} passed ahead\n"
                 f"least PET with priority {'-' if pet is None else f'{pet:.2f} s'}")
        return cls(e.name, title, driven, human, tuple(peds), vehicles)


@dataclass(frozen=True)
class Driven:
    """An encounter driven: its figures for the report, and its picture."""

    figures: dict
    panel: Panel


def draw(path: Path, rows: list[tuple[str, list[Panel]]]) -> None:
    """One row of pictures per experiment (`rows`: its map file and its encounters' panels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:  # the stage's output all the same, saying why it is empty
        fig, ax = plt.subplots(figsize=(5, 1.2))
        ax.axis("off")
        ax.text(0.5, 0.5, "no encounters: closed_loop.also in params.yaml lists none", ha="center", va="center")
    else:
        width = max(len(panels) for _, panels in rows)
        fig, axes = plt.subplots(len(rows), width, figsize=(4.2 * width, 4.2 * len(rows)), squeeze=False)
        for r, (map_path, panels) in enumerate(rows):
            for c, ax in enumerate(axes[r]):
                if c < len(panels):
                    _draw_panel(ax, panels[c], lane_lines(map_path))
                else:
                    ax.axis("off")
        fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _draw_panel(ax, panel: Panel, lanes: list[np.ndarray]) -> None:
    green = tuple(c / 255 for c in FREE_RGB["alone"])
    for lane in lanes:
        ax.plot(lane[:, 0], lane[:, 1], color="0.82", lw=0.6, zorder=0)
    for way in panel.vehicles:
        ax.plot(way[:, 0], way[:, 1], color="0.35", lw=1.2, label="vehicle met")
    for way in panel.pedestrians:
        ax.plot(way[:, 0], way[:, 1], color="tab:orange", lw=1.6, label="pedestrian")
    ax.plot(panel.driven[:, 0], panel.driven[:, 1], color=green, lw=2.6, label="driven")
    if len(panel.human):  # over the driven path, thin: where the two part is where the drive did otherwise
        ax.plot(panel.human[:, 0], panel.human[:, 1], "k--", lw=0.9, label="human replaced")
    ax.plot(*panel.driven[0], "o", color=green)
    shown = np.vstack([panel.driven, panel.human]) if len(panel.human) else panel.driven
    lo, hi = shown.min(axis=0) - 12.0, shown.max(axis=0) + 12.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(panel.title, fontsize=8)
    ax.tick_params(labelsize=7)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax.legend(unique.values(), unique.keys(), fontsize=7, loc="best")


@dataclass(frozen=True)
class EncounterLoop:
    """An encounters loop with its inputs read: the humans it replaces, their recordings' road
    users, the sets. Each drive (an encounter, or the free trip) is a job of its own, so the
    drives can share the machine's cores; `report` puts them together."""

    params: Params
    spec: ClosedLoopSpec
    chosen: tuple[Encounter, ...]
    natset: NatSet
    halfspaces: pd.DataFrame
    tracks: pd.DataFrame  # the chosen humans' recordings
    paths: tuple[np.ndarray, ...]  # the experiment's own humans' paths, to follow
    planner_of: Callable[[np.ndarray], Planner]  # the loop's reference from a start state
    loop: LoopConfig

    @classmethod
    def read(cls, params: Params, spec: ClosedLoopSpec, natset: NatSet, halfspaces: pd.DataFrame, own: pd.DataFrame,
             planner_of: Callable[[np.ndarray], Planner], loop: LoopConfig) -> EncounterLoop:
        """The loop's inputs; `halfspaces`: its set's rows, every context's; `own`: the trajectories table."""
        exp = params.experiments[spec.experiment]
        held = read_table(layout.HELD_OUT, schemas.TRAJECTORIES)
        labels = read_table(layout.CONTEXTS, schemas.CONTEXTS)
        held, labels = held[held["experiment"] == exp.name], labels[labels["experiment"] == exp.name]
        chosen = choose(held, labels, spec.encounters)
        where = ds.field("dataset") == exp.dataset
        tracks = read_table(layout.TRACKS, schemas.TRACKS,
                            filters=where & ds.field("recording_id").isin(sorted({e.recording_id for e in chosen})))
        paths = tuple(g.sort_values("step")[["x", "y"]].to_numpy()
                      for _, g in own[own["experiment"] == exp.name].groupby(KEYS))
        return cls(params, spec, tuple(chosen), natset, halfspaces, tracks, paths, planner_of, loop)

    def names(self) -> list[str]:
        """The drives, by the number `drive` takes: each encounter's, then the free trip's two."""
        return [e.name for e in self.chosen] + [f"free_trip_{name}" for name in FREE_DRIVES]

    def drive(self, k: int, log: RunLog) -> Driven | LoopRun:
        """Drive k into `log`: encounter k in place of its human; past them, the free trip's
        drives (their runs)."""
        if k >= len(self.chosen):
            return self._free(FREE_DRIVES[k - len(self.chosen)], log)
        e, cfg, params = self.chosen[k], self.params.project, self.params
        replay = Replay.of(self.tracks[self.tracks["recording_id"] == e.recording_id], e.track_id, e.start_frame,
                           params.select.rate, self.loop.steps, cfg.dt)
        among = drive_loop(self._aware(), self.planner_of(e.x0), e.x0, self.loop, others=replay.users)
        _log(log, e, replay, among, cfg.dt)
        priority = MapPriority(load_map(params.experiments[self.spec.experiment].map))
        figures = _figures(e, replay, among, priority, params)
        human = self.tracks[(self.tracks["recording_id"] == e.recording_id) & (self.tracks["track_id"] == e.track_id)]
        human = human[(human["frame"] >= e.start_frame) & (human["frame"] <= e.start_frame + params.select.rate * self.loop.steps)]
        return Driven(figures, Panel.of(e, among.path[:, [0, 2]], human.sort_values("frame")[["x", "y"]].to_numpy(),
                                        replay, figures))

    def report(self, drives: list) -> dict:
        """The drives' results (in the order of `drive`) as the loop's report."""
        runs = {e.name: r.figures for e, r in zip(self.chosen, drives)}
        alone, blind = drives[len(self.chosen):]
        return {"encounters": runs, "summary": _summary(runs, self.loop),
                "free_trip": _free_trip(self.chosen[0], alone, blind, self.params.project.dt)}

    def _aware(self) -> Projector:
        cfg = self.params.project
        return Projector.with_contexts(self.halfspaces, DoubleIntegrator(cfg.dt, cfg.mass), self.params.context,
                                       list(self.paths), **self._options())

    def _options(self) -> dict:
        cfg = self.params.project
        return dict(frame_skip=self.spec.frame_skip, gamma=cfg.gamma, gap=cfg.gap)

    def _free(self, name: str, log: RunLog) -> LoopRun:
        """A drive of the free trip from the first encounter's start with nobody there: the
        projector given the others (none, so every step free), or blind to them."""
        e, cfg = self.chosen[0], self.params.project
        dyn = DoubleIntegrator(cfg.dt, cfg.mass)
        if name == "alone":
            run = drive_loop(self._aware(), self.planner_of(e.x0), e.x0, self.loop, others=lambda step: [])
        else:
            run = drive_loop(Projector(self.natset, dyn, **self._options()), self.planner_of(e.x0), e.x0, self.loop)
        steps = np.arange(len(run.path))
        log.log_positions(f"world/free_trip/{name}/vehicle", f"/free_trip/{name}/vehicle", steps, steps * cfg.dt,
                          run.path[:, [0, 2]], FREE_RGB[name], size=1.5)
        log.log_path(f"world/free_trip/{name}/driven", run.path[:, [0, 2]], FREE_RGB[name], f"/free_trip/{name}/driven")
        return run


def _free_trip(e: Encounter, alone: LoopRun, blind: LoopRun, dt: float) -> dict:
    """The free trip: the drive given nobody against the blind one, over the distance the blind one covers."""
    distance = _covered(blind)
    alone_s, blind_s = trip_seconds(alone, distance, dt), trip_seconds(blind, distance, dt)
    return {"start": e.name, "distance_m": round(distance, 1), "blind_s": round(blind_s, 2), "alone_s": round(alone_s, 2),
            "ratio": round(alone_s / blind_s, 4) if blind_s > 0 else None,
            "latency_alone_ms": summary(alone)["latency_ms"], "latency_blind_ms": summary(blind)["latency_ms"],
            "peak_acceleration_alone_mps2": _peak_acceleration(alone, dt),
            "peak_acceleration_blind_mps2": _peak_acceleration(blind, dt)}


def _figures(e: Encounter, replay: Replay, among: LoopRun, priority: MapPriority, params: Params) -> dict:
    path = among.path[:, [0, 2]]
    crossing = crossing_check(path, replay, params.context)
    found = conflicts(path, replay, priority, params.context)
    with_priority = [c for c in found if c.priority]
    contexts = [c.result.stats["contexts"][0] for c in among.cycles]
    return {
        "human": {"dataset": e.dataset, "recording_id": e.recording_id, "track_id": e.track_id,
                  "start_frame": e.start_frame, "yield_steps": e.yield_steps},
        "calls_by_context": {c: contexts.count(c) for c in sorted(set(contexts))},
        "pedestrians_on_path": crossing.pedestrians,
        "crossing_entries_while_occupied": crossing.entries,
        "passed_ahead_of_pedestrians_walking_in": crossing.passed_ahead,
        "least_gap_to_a_pedestrian_on_path_m": None if not np.isfinite(crossing.least_gap) else round(crossing.least_gap, 2),
        "conflicts": [{"other": c.other, "pet_s": round(c.pet, 2), "other_first": c.other_first, "priority": c.priority}
                      for c in found],
        "least_pet_with_priority_s": min((c.pet for c in with_priority), default=None),
        "latency_ms": summary(among)["latency_ms"],
        "calls_over_deadline_10ms": summary(among)["calls_over_deadline_10ms"],
        "distance_m": round(_covered(among), 1),
        # The projection bounds no acceleration: a plan held to a set it cannot reach leaps (docs/interaction.md).
        "peak_speed_mps": round(float(np.hypot(among.path[:, 1], among.path[:, 3]).max()), 2),
        "peak_acceleration_mps2": _peak_acceleration(among, params.project.dt),
    }


def _peak_acceleration(run: LoopRun, dt: float) -> float:
    """The largest change of the driven velocity over a step, per second (m/s^2; the disturbance in it)."""
    return round(float(np.linalg.norm(np.diff(run.path[:, [1, 3]], axis=0), axis=1).max() / dt), 2)


def _summary(runs: dict, loop: LoopConfig) -> dict:
    pets = [r["least_pet_with_priority_s"] for r in runs.values() if r["least_pet_with_priority_s"] is not None]
    return {"drives": len(runs), "crossing_entries_while_occupied": sum(r["crossing_entries_while_occupied"] for r in runs.values()),
            "pedestrians_on_path": sum(r["pedestrians_on_path"] for r in runs.values()),
            "passed_ahead_of_pedestrians_walking_in": sum(r["passed_ahead_of_pedestrians_walking_in"] for r in runs.values()),
            "least_pet_with_priority_s": min(pets, default=None),
            "conflicts_with_priority": sum(sum(c["priority"] for c in r["conflicts"]) for r in runs.values()),
            "latency_p99_ms_max": max(r["latency_ms"]["p99"] for r in runs.values()) if runs else None,
            "peak_speed_mps": max((r["peak_speed_mps"] for r in runs.values()), default=None),
            "peak_acceleration_mps2": max((r["peak_acceleration_mps2"] for r in runs.values()), default=None),
            "deadline_ms": 1e3 * loop.deadline}


def _log(log: RunLog, e: Encounter, replay: Replay, run: LoopRun, dt: float) -> None:
    """The replayed road users step by step, the driven path and the context of each call."""
    name = e.name
    rows = pd.concat([r.assign(step=k) for k, r in enumerate(replay.by_step)], ignore_index=True)
    for cls, g in rows.groupby("agent_class"):
        log.log_positions(f"world/{name}/others/{cls}", f"/{name}/others/{cls}", g["step"].to_numpy(), g["step"].to_numpy() * dt,
                          g[["x", "y"]].to_numpy(), OTHERS_RGB.get(str(cls), VEHICLES_RGB), size=1.0)
    path = run.path
    steps = np.arange(len(path))
    log.log_positions(f"world/{name}/vehicle", f"/{name}/vehicle", steps, steps * dt, path[:, [0, 2]], (40, 200, 60), size=1.5)
    log.log_path(f"world/{name}/driven", path[:, [0, 2]], (40, 200, 60), f"/{name}/driven")
    at = np.array([c.step for c in run.cycles])
    log.log_series(f"metrics/{name}/context", at, at * dt, [CONTEXT_CODES[c.result.stats["contexts"][0]] for c in run.cycles],
                   f"/{name}/metrics")
    log.log_series(f"metrics/{name}/latency_ms", at, at * dt, [c.result.solve_seconds * 1e3 for c in run.cycles], f"/{name}/metrics")



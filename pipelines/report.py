"""Stage `report`: the paper's figures and tables, DVC plots and the headline metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

import schemas  # noqa: E402
from natproj_core.data.lanelet import load_map  # noqa: E402
from natproj_core.data.tableio import atomic_path, atomic_write_text, read_table  # noqa: E402
from natproj_core.projection.status import Status  # noqa: E402
from pipelines import layout  # noqa: E402
from pipelines.params import experiments, natset, select  # noqa: E402
from pipelines.params.base import Document, Params  # noqa: E402
from natproj_core.projection.rules import RuleSet  # noqa: E402
from natproj_core.rules.road_rules import read_rules  # noqa: E402
from natproj_core.sets.conditioned import unconditioned  # noqa: E402

# Frames of the set pictures, as fractions of the methods' median horizon: the shortest (HDBSCAN's
# sets end where its every point is noise) would show the roundabout's humans before they part
# at the exits; a panel past its method's horizon shows the humans alone.
FRAME_FRACTIONS = (0.25, 0.5, 0.75)
OVERVIEW = "overview.png"  # the small picture of docs/overview.png (README)


def _save(fig, name: str, dpi: int = 110) -> None:
    path = layout.FIGURES / name
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
    plt.close(fig)


@dataclass(frozen=True)
class Backdrop:
    """What every set picture of an experiment shows under its polygons: the map's lane borders
    (drivable darker) and the paths of the experiment's humans, each read once."""

    drivable: list[np.ndarray]
    other: list[np.ndarray]
    tracks: list[np.ndarray]

    @classmethod
    def of(cls, map_path: str, data: pd.DataFrame) -> "Backdrop":
        lmap = load_map(map_path)
        borders = {True: [], False: []}
        for ll in lmap.lanelets.values():
            borders[ll.drivable] += [ll.left, ll.right]
        tracks = [g[["x", "y"]].to_numpy() for _, g in data.groupby(["recording_id", "track_id"])]
        return cls(borders[True], borders[False], tracks)

    def draw(self, ax) -> None:
        # One collection per kind of line: the same picture as a line each, drawn in a fraction of the time.
        ax.add_collection(LineCollection(self.drivable, colors="0.55", linewidths=0.5, zorder=1))
        ax.add_collection(LineCollection(self.other, colors="0.85", linewidths=0.5, zorder=1))
        ax.add_collection(LineCollection(self.tracks, colors="0.3", linewidths=0.3, alpha=0.4, zorder=2))


def along_track(traj: pd.DataFrame, params: Params) -> None:
    """Distance travelled against time: stops show as plateaus, and how many kinds there are."""
    exps = list(params.experiments)
    fig, axes = plt.subplots(1, len(exps), figsize=(5 * len(exps), 3.6), squeeze=False)
    for ax, exp in zip(axes[0], exps):
        for _, g in traj[traj["experiment"] == exp].groupby(["recording_id", "track_id"]):
            s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(g["x"]), np.diff(g["y"])))])
            ax.plot(g["time"], s, lw=0.7, alpha=0.7)
        ax.set(title=exp, xlabel="time [s]", ylabel="along-track distance [m]")
    _save(fig, "along_track.png")


@dataclass(frozen=True)
class SetScene:
    """One experiment's set pictures: its humans, set vertices and projections, and the backdrop."""

    backdrop: Backdrop
    data: pd.DataFrame  # the experiment's trajectories
    vertices: pd.DataFrame  # the experiment's set vertices
    proj: pd.DataFrame  # the experiment's projections

    @classmethod
    def of(cls, exp, vertices: pd.DataFrame, traj: pd.DataFrame, proj: pd.DataFrame) -> "SetScene":
        data = traj[traj["experiment"] == exp.name]
        return cls(Backdrop.of(exp.map, data), data, vertices[vertices["experiment"] == exp.name],
                   proj[proj["experiment"] == exp.name])

    def hulls(self, method: str, t: int) -> pd.DataFrame:
        v = self.vertices
        return v[(v["method"] == method) & (v["step"] == t)]

    def draw(self, ax, method: str, t: int) -> None:
        """The set of `method` at step `t` over the humans there, with the references (cyan) and
        projections (red) of the finest frame skip, zoomed to where the humans are."""
        now = self.data[self.data["step"] == t]
        lo, hi = now[["x", "y"]].min().to_numpy() - 15, now[["x", "y"]].max().to_numpy() + 15
        self.backdrop.draw(ax)
        ax.scatter(now["x"], now["y"], s=4, color="k", zorder=4)
        for j, poly in self.hulls(method, t).groupby("cluster"):
            xy = poly.sort_values("vertex")[["x", "y"]].to_numpy()
            ax.fill(xy[:, 0], xy[:, 1], alpha=0.35, color=f"C{j % 10}", zorder=3)
        cells = self.proj[self.proj["method"] == method]
        for _, c in cells[cells["frame_skip"] == cells["frame_skip"].min()].groupby("reference"):
            ax.plot(c["ref_x"], c["ref_y"], color="c", lw=1.2, zorder=5)
            ax.plot(c["x"], c["y"], color="r", lw=1.2, zorder=6)
            at = c[c["step"] == t]
            ax.scatter(at["x"], at["y"], color="r", s=14, zorder=7)
        ends = self.vertices.loc[self.vertices["method"] == method, "step"].max()
        past = f" (its set ends at {ends})" if t > ends else ""
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), aspect="equal", title=f"{method}, frame {t}{past}")


def _frames(steps: pd.DataFrame, experiment: str) -> list[int]:
    horizon = int(steps[steps["experiment"] == experiment].groupby("method")["step"].max().median()) + 1
    return sorted({int(f * horizon) for f in FRAME_FRACTIONS})


def natset_pictures(params: Params, scenes: dict[str, SetScene], steps: pd.DataFrame) -> None:
    for exp in params.experiments.values():
        methods, frames, scene = list(exp.methods), _frames(steps, exp.name), scenes[exp.name]
        fig, axes = plt.subplots(len(frames), len(methods), figsize=(4.2 * len(methods), 4.2 * len(frames)),
                                 squeeze=False)
        for row, t in zip(axes, frames):
            for ax, method in zip(row, methods):
                scene.draw(ax, method, t)
        fig.suptitle(f"{exp.name}: naturalistic set, references (cyan), projections (red)")
        _save(fig, f"natset_{exp.name}.png")


def overview(params: Params, scenes: dict[str, SetScene], steps: pd.DataFrame) -> None:
    """One small picture of the whole idea (the README's): the experiment with the most methods,
    at the frame of its pictures and in the method whose set there has the most hulls (the
    latest such frame, where the humans have spread the most)."""
    exp = max(params.experiments.values(), key=lambda e: len(e.methods))
    scene = scenes[exp.name]
    _, t, method = max((scene.hulls(m, t)["cluster"].nunique(), t, m) for t in _frames(steps, exp.name)
                       for m in exp.methods)
    fig, ax = plt.subplots(figsize=(4.4, 4.4))
    scene.draw(ax, method, t)
    ax.set_title(f"{exp.name}, {method}, frame {t}: set, references (cyan), projections (red)", fontsize=7)
    ax.tick_params(labelsize=6)
    _save(fig, OVERVIEW, dpi=80)


def natset_metrics(steps: pd.DataFrame) -> None:
    exps = sorted(steps["experiment"].unique())
    fig, axes = plt.subplots(3, len(exps), figsize=(5 * len(exps), 8), squeeze=False, sharex="col")
    for col, exp in enumerate(exps):
        for method, g in steps[steps["experiment"] == exp].groupby("method"):
            axes[0, col].plot(g["step"], g["n_clusters"], label=method)
            axes[1, col].plot(g["step"], g["n_points"], label=f"{method} total")
            axes[1, col].plot(g["step"], g["n_invalid"], ls="--", label=f"{method} invalid")
            axes[2, col].semilogy(g["step"], g["area"].clip(lower=1e-3), label=method)
        axes[0, col].set(title=exp, ylabel="clusters k_t")
        axes[1, col].set(ylabel="points")
        axes[2, col].set(ylabel="total hull area [m^2]", xlabel="step")
        axes[0, col].legend(fontsize=7)
        axes[1, col].legend(fontsize=6)
    _save(fig, "natset_metrics.png")


def stop_speeds(params: Params, proj: pd.DataFrame) -> None:
    """Speed over the distance to each stop line its experiment's projections drive up to: the
    reference, and each projection without rules and with them (`stop_speed.png`)."""
    panels = []
    for exp in params.experiments.values():
        for rule in read_rules(exp.map).stops:
            g = proj[proj["experiment"] == exp.name]
            if len(g) and ((g[["x", "y"]].to_numpy() - rule.line[0]) @ rule.normal > 0).any():
                panels.append((exp.name, rule, rule.normal, g))
    if not panels:
        return
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 3.6), squeeze=False)
    for ax, (name, rule, n, g) in zip(axes[0], panels):
        a = rule.line[0]
        for (method, ref, rules), c in g.groupby(["method", "reference", "rules"]):
            c = c.sort_values("step")
            along = (c[["x", "y"]].to_numpy() - a) @ n
            ax.plot(along, np.hypot(c["vx"], c["vy"]), lw=0.9, ls="-" if rules == RuleSet.ROAD else "--",
                    label=f"{method}/{ref}, rules {rules}")
        ref = g[(g["method"] == g["method"].iloc[0]) & (g["rules"] == RuleSet.NONE)].sort_values("step")
        ref_along = (ref[["ref_x", "ref_y"]].to_numpy() - a) @ n
        ref_speed = np.hypot(np.gradient(ref["ref_x"].to_numpy()), np.gradient(ref["ref_y"].to_numpy())) / params.select.dt
        ax.plot(ref_along, ref_speed, color="c", lw=0.8, label="reference")
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set(title=f"{name}: stop (sign {rule.sign}) on lanelet {rule.lanelet}", xlabel="distance past the stop line [m]",
               ylabel="speed [m/s]", xlim=(-40, 20))
        ax.legend(fontsize=6)
    _save(fig, "stop_speed.png")


def distances(proj: pd.DataFrame) -> pd.DataFrame:
    base = proj[proj["frame_skip"] == proj.groupby("experiment")["frame_skip"].transform("min")]
    exps = sorted(base["experiment"].unique())
    fig, axes = plt.subplots(1, len(exps), figsize=(5 * len(exps), 3.6), squeeze=False)
    for ax, exp in zip(axes[0], exps):
        for (method, ref), g in base[base["experiment"] == exp].groupby(["method", "reference"]):
            ax.plot(g["step"], g["distance"], label=f"{method}/{ref}", lw=0.9)
        ax.set(title=exp, xlabel="step", ylabel="|projection - reference| [m]")
        ax.legend(fontsize=6)
    _save(fig, "distance.png")
    return base[["experiment", "method", "reference", "step", "distance"]]


def frame_skip_quality(proj: pd.DataFrame) -> pd.DataFrame:
    """Mean distance of each frame-skip projection to the finest one (frame skip 1 in the grid)."""
    keys = ["experiment", "method", "reference"]
    finest = proj[proj["frame_skip"] == proj.groupby(keys)["frame_skip"].transform("min")]
    one = {k: g.sort_values("step") for k, g in finest.groupby(keys)}
    rows = []
    for (exp, method, ref, fs), g in proj.groupby(keys + ["frame_skip"]):
        base = one.get((exp, method, ref))
        if base is None:
            continue
        g = g.sort_values("step")
        d = np.hypot(g["x"].to_numpy() - base["x"].to_numpy(), g["y"].to_numpy() - base["y"].to_numpy())
        rows.append((exp, method, ref, fs, float(np.nanmean(d))))
    q = pd.DataFrame(rows, columns=keys + ["frame_skip", "distance_to_finest"])
    rb = q[q.groupby(keys)["frame_skip"].transform("nunique") > 1]
    if len(rb):
        fig, ax = plt.subplots(figsize=(5, 3.6))
        for (exp, method), g in rb.groupby(["experiment", "method"]):
            m = g.groupby("frame_skip")["distance_to_finest"].mean()
            ax.plot(m.index, m.values, marker="o", label=f"{exp}/{method}")
        ax.set(xscale="log", xlabel="frame skip", ylabel="mean distance to the finest frame skip [m]")
        ax.set_xticks(sorted(rb["frame_skip"].unique()), labels=[str(v) for v in sorted(rb["frame_skip"].unique())])
        ax.legend(fontsize=7)
        _save(fig, "frame_skip_quality.png")
    return q


def runtime_table(solves: pd.DataFrame) -> str:
    lines = ["| experiment | method | frame skip | reference | rules | status | time [s] | gap | nodes | objective |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in solves.sort_values(["experiment", "method", "frame_skip", "reference", "rules"]).itertuples():
        gap = "-" if pd.isna(r.gap) else f"{r.gap:.1e}"
        obj = "-" if pd.isna(r.objective) else f"{r.objective:.2f}"
        lines.append(f"| {r.experiment} | {r.method} | {r.frame_skip} | {r.reference} | {r.rules} | {r.status} | "
                     f"{r.solve_seconds:.3f} | {gap} | {r.nodes} | {obj} |")
    return "\n".join(lines) + "\n"


def rules_table(checks: pd.DataFrame) -> str:
    """Per experiment and rule: how many of the humans, the references, the projections without
    rules and those with them broke it, of those that came under it."""
    def subject(c: pd.DataFrame) -> pd.Series:
        ruled = c["name"].str.rsplit("/", n=1).str[-1]
        return c["subject"].where(c["subject"] != "projection", "projection, rules " + ruled)

    checks = checks.assign(who=subject(checks))
    columns = ["human", "reference"] + [f"projection, rules {r.value}" for r in RuleSet]
    lines = ["| experiment | rule | " + " | ".join(f"{c}: broken / under it" for c in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for (exp, rule), g in checks.groupby(["experiment", "rule"]):
        counts = g.groupby("who")["passed"].agg(broken=lambda p: int((~p).sum()), under="size")
        cells = [f"{counts.loc[c, 'broken']} / {counts.loc[c, 'under']}" if c in counts.index else "-" for c in columns]
        lines.append(f"| {exp} | {rule} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def load(path: Path) -> Params:
    doc = Document.read(path)
    config, exps = natset.read(doc, experiments.read(doc))
    return Params(doc.path, select=select.read(doc), experiments=exps, natset=config)


def run(params: Params) -> None:
    layout.FIGURES.mkdir(parents=True, exist_ok=True)
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    steps = unconditioned(read_table(layout.NATSET / "natset_steps", schemas.NATSET_STEPS))
    vertices = unconditioned(read_table(layout.NATSET / "vertices", schemas.VERTICES))
    proj = read_table(layout.PROJECTIONS, schemas.PROJECTIONS)
    solves = read_table(layout.SOLVES, schemas.SOLVES)
    checks = read_table(layout.RULE_CHECKS, schemas.RULE_CHECKS)
    atomic_write_text(layout.REPORTS / "rules.md", "# Rules of the road\n\nThe rule monitor (docs/rules.md) on the grid.\n\n"
                      + rules_table(checks))
    atomic_write_text(layout.REPORTS / "runtime.md", "# Projection runtimes\n\n" + runtime_table(solves))
    stop_speeds(params, proj)
    # The pictures and metrics are the paper's: the cells without rules.
    proj, solves = proj[proj["rules"] == RuleSet.NONE], solves[solves["rules"] == RuleSet.NONE]

    along_track(traj, params)
    # Each experiment's map and tables are read and filtered once, for its pictures and the overview.
    scenes = {name: SetScene.of(exp, vertices, traj, proj) for name, exp in params.experiments.items()}
    natset_pictures(params, scenes, steps)
    overview(params, scenes, steps)
    natset_metrics(steps)
    dist = distances(proj)
    quality = frame_skip_quality(proj)

    plots = layout.REPORTS / "plots"
    plots.mkdir(exist_ok=True)
    atomic_write_text(plots / "natset_steps.csv", steps.assign(series=steps["experiment"] + "/" + steps["method"]).to_csv(index=False))
    atomic_write_text(plots / "distance.csv", dist.assign(series=dist["experiment"] + "/" + dist["method"] + "/" + dist["reference"]).to_csv(index=False))
    atomic_write_text(plots / "frame_skip_quality.json", quality.to_json(orient="records", indent=1))

    metrics: dict = {}
    for (exp, method), g in steps.groupby(["experiment", "method"]):
        m = metrics.setdefault(exp, {}).setdefault(method, {})
        m["horizon"] = int(len(g))
        m["cumulative_area"] = round(float(g["area"].sum()), 2)
    for (exp, method), g in solves.groupby(["experiment", "method"]):
        m = metrics[exp][method]
        m["mean_distance_to_reference"] = round(float(dist[(dist["experiment"] == exp) & (dist["method"] == method)]["distance"].mean()), 3)
        m["mean_solve_seconds"] = round(float(g["solve_seconds"].mean()), 4)
        m["max_gap"] = float(g["gap"].max()) if g["gap"].notna().any() else None
        m["optimal_cells"] = int((g["status"] == Status.OPTIMAL).sum())
        m["projection_to_data"] = round(float(g["projection_to_data"].mean()), 3)
        m["reference_to_data"] = round(float(g["reference_to_data"].mean()), 3)
    atomic_write_text(layout.REPORTS / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    print(f"report: figures, runtime.md, rules.md, plots/ and metrics.json in {layout.REPORTS}")

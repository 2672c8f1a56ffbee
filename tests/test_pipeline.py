"""The stages on the default data, run in a scratch copy of the project."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
import yaml

import schemas
from natproj_core.data.context import Context
from natproj_core.data.levelx import VEHICLE_CLASSES
from natproj_core.projection.closed_loop import LoopConfig, cycle_starts
from natproj_core.sets.conditioned import UNCONDITIONED, unconditioned
from natproj_core.data.tableio import read_table
from pipelines import layout
from tests.conftest import copy_env
from tests.conftest import dvc as _dvc


def test_roundabout_selection(project):
    traj = read_table(project / layout.TRAJECTORIES, schemas.TRAJECTORIES)
    rb = traj[traj["experiment"] == "roundabout"]
    ids = rb.groupby(["recording_id", "track_id"])
    assert 30 <= ids.ngroups <= 80  # 4 a minute for 13 minutes, fewer when SUMO's entry is queued back
    assert set(rb["agent_class"]) <= VEHICLE_CLASSES and "trailer" not in set(rb["agent_class"])
    first = ids.head(1)
    assert np.hypot(first["x"] - 99.3, first["y"] + 0.3).max() <= 4.0, "all from the north arm"
    last = ids.tail(1)
    # Exits of the Kackertstrasse roundabout, by the side of the centre (115, -71) they leave on.
    angle = np.degrees(np.arctan2(last["y"] + 71.0, last["x"] - 115.0))
    exits = {int(((a + 45) % 360) // 90) for a in angle}
    assert len(exits) >= 3


def test_the_humans_rule_violations_are_a_metric(project):
    rates = json.loads((project / "reports" / "rules.json").read_text())
    assert set(rates) == {"rounD-00", "inD-01", "inD-22", "inD-07", "inD-23", "rounD-01"}
    north = next(r for name, r in rates["rounD-00"].items() if "106" in name)  # the north arm's 50 km/h
    assert north["vehicles"] > 0 and 0.0 <= north["rate"] <= 1.0
    stop = rates["inD-07"]["stop (sign 28) on lanelet 5"]  # Bendplatz: some roll through, most stand
    assert stop["kind"] == "stop" and stop["vehicles"] >= 5 and 0.0 < stop["rate"] < 0.7, stop
    assert "rules.json" in _dvc(project, "metrics", "show")


def test_every_trajectory_step_has_its_interaction_context(project):
    traj = read_table(project / layout.TRAJECTORIES, schemas.TRAJECTORIES)
    ctx = read_table(project / layout.CONTEXTS, schemas.CONTEXTS)
    keys = ["experiment", "dataset", "recording_id", "track_id", "step"]
    assert len(ctx[~ctx["held_out"]]) == len(traj) and not ctx[keys].duplicated().any()
    assert set(ctx["context"]) <= {c.value for c in Context} and (ctx["context"] == Context.FREE.value).any()
    constrained = ctx[ctx["context"] != Context.FREE.value]
    assert len(constrained) and (constrained["other_id"] >= 0).all()
    report = json.loads((project / layout.CONTEXT_REPORT).read_text())
    assert set(report) == set(traj["experiment"]) | {"stops"}
    assert all(abs(sum(r["shares"].values()) - 1) < 1e-9 for k, r in report.items() if k != "stops")
    assert report["stops"]["all"]["stops"] >= 10 and report["stops"]["all"]["share"] >= 0.8, report["stops"]


def test_the_set_tables_hold_a_set_per_context_beside_the_unconditioned_one(project):
    hs = read_table(project / layout.NATSET / "halfspaces", schemas.HALFSPACES)
    steps = read_table(project / layout.NATSET / "natset_steps", schemas.NATSET_STEPS)
    summary = json.loads((project / layout.NATSET_SUMMARY).read_text())
    rb = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "unimodal")]
    base = rb[rb["context"] == UNCONDITIONED]
    assert not base["fallback"].any()
    for context, own in summary["roundabout/unimodal"]["contexts"].items():
        mine = rb[rb["context"] == context]
        assert len(mine) == len(base), context  # the unconditioned set's horizon, fallbacks included
        assert own["own_steps"] == int((~mine["fallback"]).sum())
    yielding = rb[(rb["context"] == Context.YIELDING_PEDESTRIAN.value) & ~rb["fallback"]]
    assert len(yielding) >= 10, "people cross the north arm's zebra crossing"
    shared = base.set_index("step").loc[yielding["step"], "area"].to_numpy()
    assert (yielding["area"].to_numpy() < shared).mean() >= 0.9, "the yielding humans' hulls lie inside everyone's"
    assert set(hs["context"]) >= {UNCONDITIONED, Context.FREE.value}


def test_every_experiment_has_data_and_no_parked(project):
    traj = read_table(project / layout.TRAJECTORIES, schemas.TRAJECTORIES)
    for name, g in traj.groupby("experiment"):
        span = g.groupby("track_id").agg(dx=("x", np.ptp), dy=("y", np.ptp))
        assert (np.hypot(span.dx, span.dy) > 10).all(), name
        assert g.groupby("track_id").ngroups >= 15, name  # enough humans for a set at every step of the grid
    sl = read_table(project / layout.SLICES, schemas.SLICES)
    assert len(sl) == len(traj)


def _steps(project):
    """The unconditioned sets' per-step figures."""
    return unconditioned(read_table(project / layout.NATSET / "natset_steps", schemas.NATSET_STEPS))


def _area(steps, experiment, method):
    return steps[(steps["experiment"] == experiment) & (steps["method"] == method)].set_index("step")["area"]


def test_multimodal_sets_are_much_tighter(project):
    steps = _steps(project)
    uni, k7 = _area(steps, "roundabout", "unimodal"), _area(steps, "roundabout", "kmeans7")
    common = min(len(uni), len(k7))
    middle = slice(common // 4, 3 * common // 4)
    ratio = uni.iloc[middle].sum() / k7.iloc[middle].sum()
    assert ratio >= 10.0, f"unimodal / 7-means area over the middle of the horizon: {ratio:.1f}"
    uni, k3 = _area(steps, "intersection", "unimodal"), _area(steps, "intersection", "kmeans3")
    common = min(len(uni), len(k3))
    assert k3.iloc[:common].sum() < uni.iloc[:common].sum()


def test_cluster_counts_and_invalid_points(project):
    steps = _steps(project)
    hd = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "hdbscan")]
    assert hd["n_clusters"].nunique() > 1, "HDBSCAN's k_t varies"
    assert hd["n_invalid"].sum() > 0
    km = steps[(steps["method"] == "kmeans7")]
    assert (km["n_clusters"] == 7).all()


def test_halfspaces_read_back_as_the_set(project):
    from natproj_core.sets.natset import NatSet

    hs = unconditioned(read_table(project / layout.NATSET / "halfspaces", schemas.HALFSPACES))
    one = hs[(hs["experiment"] == "roundabout") & (hs["method"] == "kmeans7")]
    ns = NatSet.from_tables(one)
    steps = _steps(project)
    k7 = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "kmeans7")]
    assert ns.horizon == len(k7)
    assert np.allclose([sum(h.area for h in hulls) for hulls in ns.steps], k7["area"], rtol=1e-6)


def test_natset_tables_do_not_depend_on_the_number_of_workers(project, tmp_path, monkeypatch):
    """The natset stage on one worker gives the tables the session's run built on every core."""
    import os

    import pandas as pd

    from pipelines.cli import main

    work = tmp_path / "one-worker"
    shutil.copytree(project / layout.SLICES, work / layout.SLICES)
    shutil.copytree(project / layout.CONTEXTS, work / layout.CONTEXTS)
    shutil.copytree(project / "maps", work / "maps")
    params = yaml.safe_load((project / "params.yaml").read_text())
    kept = ("curved_road", "intersection")  # the roundabout's clusterings are the slow ones
    for section in (params["experiments"], params["natset"]["methods"], params["project"]["grid"]):
        for name in set(section) - set(kept):
            del section[name]
    params["closed_loop"].update(experiment="intersection", method="kmeans3", references=["straight"], also=[])
    params["logs"]["enabled"] = False
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(work)
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert main(["stage", "natset"]) == 0
    for name in ("halfspaces", "vertices", "natset_steps", "assignments"):
        one, every = (read_table(root / layout.NATSET / name, schemas.ALL[name]) for root in (work, project))
        every = every[every["experiment"].isin(kept)].reset_index(drop=True)
        assert len(one) > 0
        pd.testing.assert_frame_equal(one.reset_index(drop=True), every, check_exact=True)


def test_projections_and_report(project):
    solves = read_table(project / layout.SOLVES, schemas.SOLVES)
    assert (solves["status"] == "optimal").all() and (solves["gap"] <= 1e-4).all()
    rb = solves[solves["experiment"] == "roundabout"]
    assert len(rb) == 4 * 2 * 3 * 2, "every cell without rules and with the road's"
    rb = rb[rb["rules"] == "none"]
    multimodal = rb[rb["method"] != "unimodal"]
    assert (multimodal["projection_to_data"] < multimodal["reference_to_data"]).all(), "moved toward the humans"
    for name in ("along_track", "natset_roundabout", "natset_metrics", "distance", "frame_skip_quality"):
        assert (project / layout.FIGURES / f"{name}.png").stat().st_size > 10_000
    metrics = json.loads((project / "reports" / "metrics.json").read_text())
    assert metrics["roundabout"]["kmeans7"]["optimal_cells"] == 6
    assert "| roundabout | kmeans7 | 8 | left | road | optimal |" in (project / "reports" / "runtime.md").read_text()


def test_held_out_humans_are_covered_by_their_contexts_sets(project):
    """Each recording left out in turn: its humans are inside their context's set nearly as often
    as inside the unconditioned set, and the yielding set lies before the crossings."""
    coverage = json.loads((project / layout.COVERAGE_REPORT).read_text())
    for experiment in ("intersection", "roundabout"):
        loro = coverage[experiment]["unimodal"]["leave_one_recording_out"]
        assert len(loro["recordings"]) == 2
        pooled = loro["contexts"]["all"]
        assert pooled["points"] > 1000 and pooled["ratio"] >= 0.9, (experiment, pooled)
    past = coverage["roundabout"]["kmeans7"]["past_crosswalk"]
    assert past["steps"] > 0 and 0 <= past["share"] <= 0.1, past
    labels = read_table(project / layout.CONTEXTS, schemas.CONTEXTS)
    held = read_table(project / layout.HELD_OUT, schemas.TRAJECTORIES)
    assert labels["held_out"].sum() == len(held) > 0
    assert set(held["recording_id"]) == {1, 23}


def test_the_closed_loop_meets_held_out_road_users(project):
    """In place of held-out humans who yielded, among their recordings' road users: every call
    has a context, the drive never enters a crossing a pedestrian is on, and with nobody there
    it is as fast as the projector blind to others."""
    loop = json.loads((project / "reports" / "closed_loop" / "closed_loop.json").read_text())
    met = {a["experiment"]: a for a in loop["also"] if "encounters" in a}
    assert set(met) == {"intersection", "roundabout"}
    for experiment, a in met.items():
        assert a["summary"]["drives"] == {"intersection": 3, "roundabout": 2}[experiment]
        assert a["summary"]["crossing_entries_while_occupied"] == 0
        for e in a["encounters"].values():
            assert sum(e["calls_by_context"].values()) == len(cycle_starts(LoopConfig(steps=a["steps"]), 0.08))
            # The calls' contexts follow their plans, which follow the machine's load: the human's are fixed.
            assert e["human"]["yield_steps"] > 0, "the human it replaces yielded to someone"
        assert a["free_trip"]["alone_s"] <= 1.1 * a["free_trip"]["blind_s"], a["free_trip"]
        for peak in ("peak_speed_mps", "peak_acceleration_mps2"):  # what the drives' leaps reach (docs/interaction.md)
            assert a["summary"][peak] == max(e[peak] for e in a["encounters"].values()) > 0
    assert (project / "reports" / "closed_loop" / "encounters.png").read_bytes()[:4] == b"\x89PNG"


def test_projections_with_rules_keep_them(project):
    checks = read_table(project / layout.RULE_CHECKS, schemas.RULE_CHECKS)
    solves = read_table(project / layout.SOLVES, schemas.SOLVES)
    ruled = checks[(checks["subject"] == "projection") & checks["name"].str.endswith("/road")]
    assert len(ruled) >= (solves["rules"] == "road").sum(), "every ruled projection is checked against a rule"
    assert ruled["passed"].all() and (ruled["margin"] >= 0).all()
    humans = checks[checks["subject"] == "human"]
    assert set(humans["experiment"]) == set(solves["experiment"]) and (~humans["passed"]).any(), "the twin's speeders"
    table = (project / "reports" / "rules.md").read_text()
    assert "| roundabout | speed limit 13.89 m/s on lanelets 11, 90, 104, 106" in table


def test_repro_after_a_run_does_nothing(project):
    log = _dvc(project, "repro")
    assert "Running stage" not in log and "up to date" in log


def test_status_after_a_run_is_clean(project):
    assert "Data and pipelines are up to date." in _dvc(project, "status")


@pytest.fixture
def scratch(project, tmp_path):
    """A copy of the finished pipeline to change things in (the session's `project` stays as it is)."""
    work = tmp_path / "scratch"
    shutil.copytree(project, work, symlinks=True)
    return work


def test_a_frame_skip_change_touches_only_the_stages_reading_the_project_section(scratch):
    params = yaml.safe_load((scratch / "params.yaml").read_text())
    params["project"]["grid"]["roundabout"]["frame_skips"] = [8]
    (scratch / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = _dvc(scratch, "status")
    changed = set(re.findall(r"^(\w+):\s*$", status, flags=re.M))
    # The loop reads the project section too; `report` follows once project's outputs change
    # (a real re-run after a change: the kill-mid-write test below).
    assert changed == {"project", "closed_loop"}, status
    assert re.search(r"params.yaml:\s+modified:\s+project\n", status), status


@pytest.mark.parametrize("module,stages", [
    ("pipelines/project.py", {"project", "closed_loop"}),
    ("natproj_core/projection/solve.py", {"project", "closed_loop"}),
    ("natproj_core/projection/online.py", {"closed_loop"}),
    ("natproj_core/projection/engine.py", {"project", "closed_loop"}),
    ("natproj_core/sets/clustering.py", {"natset", "coverage", "project", "report", "closed_loop"}),
    ("natproj_core/twin/sumo_net.py", {"simulate"}),
    ("schemas/tables.py", {"simulate", "ingest", "select", "context", "slice", "natset", "coverage", "project", "report",
                           "closed_loop"}),
    ("natproj_core/data/context.py", {"context", "coverage", "closed_loop"}),
])
def test_a_code_change_shows_in_status(scratch, module, stages):
    """A comment added to a module marks the stages that run it, and only those: the twin's code
    never marks a stage after simulate, the clustering never one before natset."""
    with open(scratch / module, "a") as fh:
        fh.write("# an edit\n")
    status = _dvc(scratch, "status")
    changed = set(re.findall(r"^(\w+):\s*$", status, flags=re.M))
    assert changed == stages, status


def _tables(work):
    """Every Parquet file of the outputs (not the hidden ones a write in progress makes)."""
    data = work / "data"
    return {p: p.stat().st_mtime_ns for p in data.rglob("*.parquet")
            if not any(part.startswith(".") for part in p.relative_to(data).parts)}


def _leftovers(folder):
    return sorted(p.name for p in folder.rglob(".*") if ".tmp-" in p.name or ".old-" in p.name)


def _dvc_env(work, *args, env):
    import subprocess

    return subprocess.run(["dvc", *args], cwd=work, env=copy_env(work, **env), capture_output=True, text=True, timeout=900)


def _natset_consistent(work):
    hs = read_table(work / layout.NATSET / "halfspaces", schemas.HALFSPACES)
    vs = read_table(work / layout.NATSET / "vertices", schemas.VERTICES)
    keys = ["experiment", "method", "step", "cluster"]
    facets, vertices = hs.groupby(keys).size(), vs.groupby(keys).size()
    return facets.index.equals(vertices.index) and (facets == vertices).all()


def test_a_stage_killed_mid_write_leaves_consistent_outputs_and_the_next_run_no_leftovers(scratch):
    params = yaml.safe_load((scratch / "params.yaml").read_text())
    # natset and project must run again; with one convex hull per step each is over in seconds.
    params["natset"]["methods"] = {e: {"unimodal": {"strategy": "unimodal"}} for e in params["natset"]["methods"]}
    params["closed_loop"].update(method="unimodal", also=[])  # a method the set still has
    params["project"]["gap"] = 2e-4
    (scratch / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for stage, point in (("natset", "wrote-halfspaces"), ("project", "wrote-projections")):
        before = _tables(scratch)
        killed = _dvc_env(scratch, "repro", stage, env={"NATPROJ_REFRESH_KILL_AT": point})
        assert killed.returncode != 0, killed.stdout
        # SIGKILL at its point, not an error. DVC runs the command through $SHELL: bash execs it and DVC
        # sees -9; sh (dash, or no $SHELL) forks it and reports 128 + 9.
        assert re.search(r"exited with (-9|137)\b", killed.stderr), killed.stderr
        # Nothing was swapped in: every previous output is untouched, hence consistent.
        assert _tables(scratch) == before
        assert _natset_consistent(scratch)
        assert _leftovers(scratch / "data"), "the kill interrupted a write (the test reached its point)"
        _dvc(scratch, "repro", stage)
        assert _leftovers(scratch / "data") == []
        assert _natset_consistent(scratch)
    solves = read_table(scratch / layout.SOLVES, schemas.SOLVES)
    projections = read_table(scratch / layout.PROJECTIONS, schemas.PROJECTIONS)
    cells = ["experiment", "method", "frame_skip", "reference"]
    assert set(map(tuple, solves[cells].to_numpy())) == set(map(tuple, projections[cells].drop_duplicates().to_numpy()))


@pytest.mark.parametrize("change,stage,message", [
    (lambda p: p["experiments"]["intersection"].update(start_set={"circle": {"center": [5000.0, 0.0], "radius": 1.0}}),
     "select", "experiments.intersection.recordings: no vehicle of inD recordings [22] starts in the start set"),
    (lambda p: p["experiments"]["intersection"].update(recordings=[99]),
     "select", "experiments.intersection.recordings: no inD recording [99] in the tracks"),
    (lambda p: p["experiments"]["intersection"].update(held_out=[98]),
     "select", "experiments.intersection.held_out: no inD recording [98] in the tracks"),
    (lambda p: p["natset"]["methods"]["intersection"].update(kmeans3={"strategy": "kmeans", "k": 500}),
     "natset", "natset.methods.intersection.kmeans3: the set ends at step"),
])
def test_a_stage_whose_input_is_empty_says_which_experiment_and_why(scratch, change, stage, message):
    import subprocess

    params = yaml.safe_load((scratch / "params.yaml").read_text())
    change(params)
    (scratch / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    before = _tables(scratch)
    out = subprocess.run(["natproj", "stage", stage], cwd=scratch, env=copy_env(scratch), capture_output=True, text=True, timeout=600)
    assert out.returncode == 1, out.stdout + out.stderr
    assert message in out.stderr and "Traceback" not in out.stderr
    assert _tables(scratch) == before, "nothing written"


def test_frame_skips_1_and_2_on_a_real_size_set(project, monkeypatch):
    """The session's grid runs frame skips 4 and 8 (1 and 2 are the bench's); here, once, frame
    skips 1 and 2 of the roundabout's 7-means set and its `down` reference, solved by SCIP as
    the project stage solves them, and frame skip 2 by the engine too."""
    from dataclasses import replace

    from natproj_core.projection.solve import project as solve
    from natproj_core.projection.status import Status
    from pipelines.project import experiment_cells, load

    monkeypatch.chdir(project)
    params = load(project / "params.yaml")
    exp = replace(params.experiments["roundabout"], frame_skips=(1, 2),
                  references={"down": params.experiments["roundabout"].references["down"]})
    hs = unconditioned(read_table(layout.NATSET / "halfspaces", schemas.HALFSPACES))
    traj = read_table(layout.TRAJECTORIES, schemas.TRAJECTORIES)
    cells = [c for c in experiment_cells(exp, params, hs[hs["experiment"] == "roundabout"],
                                         traj[traj["experiment"] == "roundabout"]) if c.method == "kmeans7"]
    results = {c.frame_skip: solve(c.problem, "scip", 60.0, 1e-4) for c in cells}
    for c in cells:
        r = results[c.frame_skip]
        assert r.status is Status.OPTIMAL and r.gap <= 1e-4, (c.frame_skip, r.summary())
        assert len(c.problem.enforced) >= 140 // c.frame_skip
        for t, j in r.hulls.items():
            assert c.problem.hulls(t)[j].violation(r.states[t, [0, 2]]) <= 1e-6
    assert results[1].objective >= results[2].objective * (1 - 1e-4), "more enforced steps cost at least as much"
    engine = solve(next(c for c in cells if c.frame_skip == 2).problem, "engine", 60.0, 1e-4)
    assert engine.objective == pytest.approx(results[2].objective, rel=2e-4)

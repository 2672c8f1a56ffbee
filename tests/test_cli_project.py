"""`natproj project`: one trajectory into one set file, and clear errors for bad files."""

from __future__ import annotations

import json
from contextlib import nullcontext

import numpy as np
import pandas as pd
import pytest

from natproj_core.sets.hulls import from_vertices
from natproj_core.sets.natset import NatSet
from pipelines.cli import main
from tests.conftest import ROOT
from tests.test_projection import random_problem


@pytest.fixture
def files(tmp_path):
    p = random_problem(3, n_steps=6, tail=2)
    hs = p.natset.halfspace_table().assign(experiment="toy", method="boxes")
    ref = pd.DataFrame(p.reference, columns=["x", "vx", "y", "vy"]).assign(step=np.arange(len(p.reference)))
    hs.to_parquet(tmp_path / "h.parquet")
    ref.to_parquet(tmp_path / "r.parquet")
    return tmp_path, p


def _run(tmp_path, *extra, out=None):
    return main(["project", "--halfspaces", str(tmp_path / "h.parquet"), "--reference", str(tmp_path / "r.parquet"),
                 "--out", str(out or tmp_path / "out.parquet"), "--dt", "0.1", *extra])


def test_projects_and_prints_one_json_line(files, capsys):
    tmp_path, p = files
    assert _run(tmp_path, "--frame-skip", "2") == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"status", "objective", "lower_bound", "gap", "solve_seconds", "nodes"} <= set(summary)
    assert summary["status"] == "optimal"
    out = pd.read_parquet(tmp_path / "out.parquet")
    assert list(out.columns) == ["step", "x", "vx", "y", "vy", "ux", "uy", "cluster", "enforced"]
    assert out["step"].tolist() == list(range(9))
    assert out["ux"].isna().tolist() == [False] * 8 + [True]
    assert out.loc[out["enforced"], "step"].tolist() == [2, 4, 6]
    assert (out.loc[~out["enforced"], "cluster"] == -1).all() and (out.loc[out["enforced"], "cluster"] >= 0).all()


def test_reference_with_a_gap(files, capsys):
    tmp_path, _ = files
    ref = pd.read_parquet(tmp_path / "r.parquet")
    ref[ref["step"] != 3].to_parquet(tmp_path / "r.parquet")
    assert _run(tmp_path) == 1
    err = capsys.readouterr().err
    assert "r.parquet" in err and "'step'" in err
    assert not (tmp_path / "out.parquet").exists()


def test_several_sets_in_one_file(files, capsys):
    tmp_path, _ = files
    hs = pd.read_parquet(tmp_path / "h.parquet")
    pd.concat([hs, hs.assign(method="other")]).to_parquet(tmp_path / "h.parquet")
    assert _run(tmp_path) == 1
    assert "column 'method' holds several sets" in capsys.readouterr().err


def test_several_contexts_in_one_file(files, capsys):
    """A set tables' rows of more than one interaction context are several sets, not one."""
    tmp_path, _ = files
    hs = pd.read_parquet(tmp_path / "h.parquet")
    pd.concat([hs.assign(context="all"), hs.assign(context="free")]).to_parquet(tmp_path / "h.parquet")
    assert _run(tmp_path) == 1
    assert "column 'context' holds several sets (all, free)" in capsys.readouterr().err
    hs.assign(context="free").to_parquet(tmp_path / "h.parquet")  # one context's set alone projects
    assert _run(tmp_path) == 0


def _with_a_context(tmp_path, p):
    """The file's set as the unconditioned one, and beside it a 'yielding_pedestrian' set whose
    hulls are the left halves of its own (x at most the hull's middle)."""
    from natproj_core.sets.hulls import Hull

    def left(h: Hull) -> Hull:
        mid = float(h.vertices[:, 0].mean())
        return h.clipped(np.array([1.0, 0.0]), mid)

    half = NatSet(tuple(tuple(left(h) for h in hulls) for hulls in p.natset.steps))
    pd.concat([p.natset.halfspace_table().assign(context="all"),
               half.halfspace_table().assign(context="yielding_pedestrian")]).to_parquet(tmp_path / "h.parquet")
    return half


def test_each_step_projects_into_its_contexts_set(files, capsys):
    tmp_path, p = files
    half = _with_a_context(tmp_path, p)
    steps = np.arange(1, p.natset.horizon)
    pd.DataFrame({"step": steps, "context": "yielding_pedestrian"}).to_parquet(tmp_path / "c.parquet")
    assert _run(tmp_path, "--contexts", str(tmp_path / "c.parquet")) == 0
    out = pd.read_parquet(tmp_path / "out.parquet").sort_values("step")
    for t in steps[steps <= out["step"].max()]:
        y = out.loc[out["step"] == t, ["x", "y"]].to_numpy()[0]
        assert half.locate(int(t), y)[0] >= 0, t


@pytest.mark.parametrize("rows,message", [
    ({"step": [1, 1], "context": ["free", "free"]}, "row 1: step 1 is listed twice"),
    ({"step": [1], "context": ["yielding_bus"]}, "row 0: context 'yielding_bus' has no set in the half-space file"),
    ({"step": [99], "context": ["yielding_pedestrian"]}, "row 0: step 99 is outside the set's steps"),
])
def test_a_bad_contexts_table_is_named(files, capsys, rows, message):
    tmp_path, p = files
    _with_a_context(tmp_path, p)
    pd.DataFrame(rows).astype({"step": "int32"}).to_parquet(tmp_path / "c.parquet")
    assert _run(tmp_path, "--contexts", str(tmp_path / "c.parquet")) == 1
    err = capsys.readouterr().err
    assert "c.parquet" in err and message in err and not (tmp_path / "out.parquet").exists()


def test_contexts_need_the_contexts_sets(files, capsys):
    tmp_path, p = files
    pd.DataFrame({"step": [1], "context": ["free"]}).to_parquet(tmp_path / "c.parquet")
    assert _run(tmp_path, "--contexts", str(tmp_path / "c.parquet")) == 1
    assert "--contexts needs the contexts' sets beside the unconditioned one" in capsys.readouterr().err


def test_missing_column(files, capsys):
    tmp_path, _ = files
    pd.read_parquet(tmp_path / "h.parquet").drop(columns="g_y").to_parquet(tmp_path / "h.parquet")
    assert _run(tmp_path) == 1
    assert "h.parquet: missing column(s) g_y" in capsys.readouterr().err


def test_infeasible_exits_non_zero_with_the_reason(files, capsys):
    tmp_path, _ = files
    ref = pd.read_parquet(tmp_path / "r.parquet")
    ref.loc[ref["step"] == 0, "vy"] = 40.0
    ref.to_parquet(tmp_path / "r.parquet")
    assert _run(tmp_path) == 3
    summary = json.loads(capsys.readouterr().out.strip())
    assert summary["status"] == "infeasible" and "step 1" in summary["message"]
    assert not (tmp_path / "out.parquet").exists()


def test_a_set_without_step_0_solves(files, capsys):
    """Step 0 is never enforced (x_0 is given), so a set that starts at step 1 is complete."""
    tmp_path, p = files
    hs = pd.read_parquet(tmp_path / "h.parquet")
    hs[hs["step"] != 0].to_parquet(tmp_path / "h.parquet")
    assert _run(tmp_path) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["status"] == "optimal" and summary["formulation"] == "scip"
    whole = _run(tmp_path, "--formulation", "engine", out=tmp_path / "engine.parquet")
    assert whole == 0
    engine = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert abs(engine["objective"] - summary["objective"]) <= 1e-4 * summary["objective"]


def test_a_set_with_a_missing_step_names_it(files, capsys):
    tmp_path, _ = files
    hs = pd.read_parquet(tmp_path / "h.parquet")
    hs[hs["step"] != 4].to_parquet(tmp_path / "h.parquet")
    assert _run(tmp_path) == 1
    err = capsys.readouterr().err
    assert "h.parquet" in err and "step 4 is missing" in err
    assert not (tmp_path / "out.parquet").exists()


def test_an_internal_error_keeps_its_traceback_and_its_own_exit_status(files, capsys, monkeypatch):
    """A bug (here a ValueError deep in the solver) is not bad input: traceback, exit status 70."""
    import natproj_core.projection.solve

    def broken(*args, **kwargs):
        raise ValueError("an injected bug")

    monkeypatch.setattr(natproj_core.projection.solve, "project", broken)
    tmp_path, _ = files
    status = _run(tmp_path)
    err = capsys.readouterr().err
    assert status == 70
    assert "Traceback (most recent call last)" in err and "ValueError: an injected bug" in err
    assert "internal error" in err


@pytest.mark.parametrize("option,value", [
    ("--dt", "0"), ("--dt", "-0.08"), ("--dt", "inf"), ("--dt", "nan"), ("--gap", "nan"), ("--gap", "2"),
    ("--gap", "-1"), ("--gamma", "-1"), ("--gamma", "nan"), ("--mass", "0"), ("--mass", "-1"),
    ("--time-limit", "nan"), ("--time-limit", "0"), ("--frame-skip", "0"), ("--frame-skip", "1.5"), ("--dt", "fast"),
])
def test_an_option_out_of_its_range_is_refused_by_name(files, capsys, option, value):
    tmp_path, _ = files
    with pytest.raises(SystemExit) as exc:
        _run(tmp_path, option, value)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}: '{value}' is not" in err
    assert not (tmp_path / "out.parquet").exists()


def test_a_frame_skip_past_the_set_enforces_nothing_and_says_so(files, capsys):
    tmp_path, _ = files
    assert _run(tmp_path, "--frame-skip", "1000") == 1
    assert "frame skip 1000 enforces no step" in capsys.readouterr().err


@pytest.mark.parametrize("what", ["folder", "other_parquet", "input"])
def test_out_never_destroys_what_is_there(files, capsys, what):
    tmp_path, _ = files
    if what == "folder":
        out = tmp_path / "mine"
        out.mkdir()
        (out / "notes.txt").write_text("keep me")
    elif what == "other_parquet":
        out = tmp_path / "other.parquet"
        pd.DataFrame({"a": [1, 2]}).to_parquet(out)
    else:
        out = tmp_path / "r.parquet"
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    status = _run(tmp_path, out=out)
    assert status == 1
    err = capsys.readouterr().err
    assert ("would overwrite this input" if what == "input" else "--force") in err
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    if what != "input":  # --force replaces what is not an input
        assert _run(tmp_path, "--force", out=out) == 0 and pd.read_parquet(out)["step"].iloc[-1] == 8


def test_no_trajectory_leaves_no_stale_file(files, capsys):
    """A previous OUT never sits beside the JSON line of a run that found nothing."""
    tmp_path, _ = files
    assert _run(tmp_path) == 0  # a first, good projection
    assert (tmp_path / "out.parquet").exists()
    capsys.readouterr()
    ref = pd.read_parquet(tmp_path / "r.parquet")
    ref.loc[ref["step"] == 0, "vy"] = 40.0  # now infeasible
    ref.to_parquet(tmp_path / "r.parquet")
    assert _run(tmp_path) == 3
    assert json.loads(capsys.readouterr().out.strip())["status"] == "infeasible"
    assert not (tmp_path / "out.parquet").exists()


def test_ingest_out_is_never_the_raw_folder(recording_dir, capsys):
    before = sorted(p.name for p in recording_dir.iterdir())
    for out in (recording_dir, recording_dir / "tracks", recording_dir.parent):
        assert main(["ingest", "--raw", str(recording_dir), "--out", str(out)]) == 1
        assert "would overwrite this input" in capsys.readouterr().err
    assert sorted(p.name for p in recording_dir.iterdir()) == before


def _one_hull(tmp_path, rows):
    """The set of `files`, with the first hull of step 2 replaced by these (g_x, g_y, h) rows."""
    hs = pd.read_parquet(tmp_path / "h.parquet")
    first = hs[hs["step"] == 2]["cluster"].min()
    keep = hs[~((hs["step"] == 2) & (hs["cluster"] == first))]
    new = pd.DataFrame([{"step": 2, "cluster": first, "facet": i, "g_x": gx, "g_y": gy, "h": h,
                         "experiment": "toy", "method": "boxes"} for i, (gx, gy, h) in enumerate(rows)])
    pd.concat([keep, new], ignore_index=True).to_parquet(tmp_path / "h.parquet")
    return int(first)


SQUARE = [(1, 0, 1.0), (0, 1, 1.0), (-1, 0, 1.0), (0, -1, 1.0)]


@pytest.mark.parametrize("rows,problem", [
    ([(1, 0, 1.0), (0, 0, 1.0), (-1, 0, 1.0), (0, -1, 1.0)], "zero normal"),
    ([(1, 0, 1.0), (-1, 0, 1.0), (0, -1, 1.0)], "unbounded"),
    ([(1, 0, -1.0), (0, 1, 1.0), (-1, 0, -1.0), (0, -1, 1.0)], "empty"),
    ([(1, 0, np.inf), (0, 1, 1.0), (-1, 0, 1.0), (0, -1, 1.0)], "non-finite"),
    ([(1, 0, 1.0), (0, 1, 1.0)], "at least 3"),
])
def test_a_hull_that_is_no_polygon_is_named(files, capsys, rows, problem):
    tmp_path, _ = files
    cluster = _one_hull(tmp_path, rows)
    assert _run(tmp_path) == 1
    err = capsys.readouterr().err
    assert "h.parquet" in err and f"step 2, cluster {cluster}" in err and problem in err
    assert not (tmp_path / "out.parquet").exists()


@pytest.mark.parametrize("rows", [
    SQUARE + [(1, 0, 1.0)],  # a repeated facet
    SQUARE + [(1, 1, 5.0)],  # a redundant one
    [(2, 0, 2.0), (0, 3, 3.0), (-1, 0, 1.0), (0, -1, 1.0)],  # normals not of unit length
])
def test_redundant_or_unnormalised_facets_are_the_same_polygon(files, capsys, rows):
    tmp_path, _ = files
    _one_hull(tmp_path, SQUARE)
    assert _run(tmp_path) == 0
    square = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["objective"]
    _one_hull(tmp_path, rows)
    assert _run(tmp_path) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["objective"] == pytest.approx(square, rel=1e-6)


def test_simulate_refuses_an_out_that_is_its_map_or_a_file_not_its_own(tmp_path, capsys):
    from pipelines.cli import main

    map_path = ROOT / "maps" / "DEU_AachenFrankenburg-1.xml"
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    for out, message in ((notes, "is not a previous folder of recordings"), (map_path, "would overwrite this input")):
        assert main(["simulate", "--map", str(map_path), "--out", str(out), "--recording-id", "1", "--duration", "5"]) == 1
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert notes.read_text() == "mine"


def test_a_result_the_certificate_check_refuses_exits_3_and_leaves_no_out(files, capsys, monkeypatch):
    """A solver that says optimal while its bound certifies less: status error, wherever that
    was decided, so exit 3 and no trajectory (the previous run's output is gone too)."""
    from natproj_core.projection import solve
    from natproj_core.projection.formulation import Formulation

    tmp_path, _ = files
    assert _run(tmp_path, "--formulation", "engine") == 0 and (tmp_path / "out.parquet").exists()
    real = solve.SOLVERS[Formulation.ENGINE]

    def overclaiming(problem, **options):
        result = real(problem, **options)
        result.lower_bound, result.gap = result.objective - 0.5 * max(abs(result.objective), 1.0), 0.5
        return result

    monkeypatch.setitem(solve.SOLVERS, Formulation.ENGINE, overclaiming)
    capsys.readouterr()
    assert _run(tmp_path, "--formulation", "engine") == 3
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["status"] == "error" and summary["objective"] is None and "certifies a gap" in summary["message"]
    assert not (tmp_path / "out.parquet").exists()


@pytest.fixture
def on_a_road(tmp_path):
    """The speed test's set and reference (tests.test_rules_projection), moved onto the lanes of
    a shipped map: a place where the whole path lies on drivable lanelets."""
    from shapely.geometry import box
    from shapely.ops import unary_union

    from natproj_core.data.lanelet import load_map
    from tests.test_rules_projection import speed_problem

    path = ROOT / "maps" / "DEU_AachenAseag-1.xml"
    lmap = load_map(path)
    road = unary_union([lmap.lanelets[i].polygon for i in lmap.drivable])
    at = next(c for i in sorted(lmap.drivable) for c in lmap.lanelets[i].center
              if road.contains(box(c[0] - 1.5, c[1] - 2.5, c[0] + 6.0, c[1] + 2.5)))
    p = speed_problem(3, limit=None)
    moved = NatSet(tuple(tuple(from_vertices(h.vertices + at) for h in hulls) for hulls in p.natset.steps))
    ref = p.reference.copy()
    ref[:, 0] += at[0]
    ref[:, 2] += at[1]
    moved.halfspace_table().to_parquet(tmp_path / "h.parquet")
    pd.DataFrame(ref, columns=["x", "vx", "y", "vy"]).assign(step=np.arange(len(ref))).to_parquet(tmp_path / "r.parquet")
    return tmp_path, path


def test_rules_road_keeps_the_maps_limit(on_a_road, capsys):
    tmp_path, map_path = on_a_road
    assert _run(tmp_path) == 0
    free = pd.read_parquet(tmp_path / "out.parquet")
    assert np.hypot(free["vx"], free["vy"]).max() > 5.6
    capsys.readouterr()
    assert _run(tmp_path, "--rules", "road", "--map", str(map_path), "--speed-limit", "5.5") == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["status"] == "optimal" and summary["solution_checked"]
    ruled = pd.read_parquet(tmp_path / "out.parquet")
    assert np.hypot(ruled["vx"], ruled["vy"]).max() <= 5.5


def test_rules_road_with_a_start_too_fast_exits_3_naming_the_rule_and_step(on_a_road, capsys):
    tmp_path, map_path = on_a_road
    assert _run(tmp_path, "--rules", "road", "--map", str(map_path), "--speed-limit", "4.0") == 3
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["status"] == "infeasible"
    assert "speed limit 4.00 m/s is broken at step 0" in summary["message"]
    assert not (tmp_path / "out.parquet").exists()


@pytest.mark.parametrize("extra, message", [
    (("--rules", "road"), "--rules road needs the set's map (--map M.xml)"),
    (("--rules", "road", "--map", str(ROOT / "maps" / "DEU_AachenAseag-1.xml")),
     "the map sets no speed limit nor stop sign and --speed-limit is not given"),
    (("--rules", "traffic"), "invalid choice: 'traffic'"),
])
def test_rules_road_without_what_it_needs_is_refused(on_a_road, capsys, extra, message):
    tmp_path, _ = on_a_road
    with pytest.raises(SystemExit) if "traffic" in extra else nullcontext():  # argparse exits on a bad choice
        assert _run(tmp_path, *extra) == 1
    assert message in capsys.readouterr().err

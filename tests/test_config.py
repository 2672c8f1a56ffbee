"""params.yaml is checked whole when it is read: keys, types, ranges and cross-references."""

from __future__ import annotations

import copy

import pytest
import yaml

from pipelines.params.base import ParamsError
from pipelines.params.full import load_params
from tests.conftest import ROOT

BASE = yaml.safe_load((ROOT / "params.yaml").read_text())


def _load(tmp_path, monkeypatch, change):
    params = copy.deepcopy(BASE)
    change(params)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(ROOT)  # the maps it names are the repository's
    return load_params(path)


def test_the_shipped_params_load(tmp_path, monkeypatch):
    p = _load(tmp_path, monkeypatch, lambda p: None)
    assert set(p.experiments) == {"curved_road", "intersection", "roundabout", "stop_sign"}
    assert p.project.formulation == "scip" and p.select.rate == 2
    assert p.closed_loop.method == "kmeans7" and p.closed_loop.loop.steps == p.project.steps
    stop, _, crosswalk, entry = p.closed_loop.also
    assert crosswalk.encounters and entry.encounters and entry.name == "roundabout-kmeans7-encounters"
    assert stop.experiment == "stop_sign" and stop.rules == "road" and stop.loop.steps == p.experiments["stop_sign"].steps
    assert stop.loop.rate == p.closed_loop.loop.rate and stop.name == "stop_sign-unimodal-road"


def test_a_closed_loop_section_is_optional(tmp_path, monkeypatch):
    assert _load(tmp_path, monkeypatch, _drop("closed_loop")).closed_loop is None


def _set(path: str, value):
    def change(p):
        *parents, last = path.split(".")
        node = p
        for key in parents:
            node = node[key]
        node[last] = value
    return change


def _drop(path: str):
    def change(p):
        *parents, last = path.split(".")
        node = p
        for key in parents:
            node = node[key]
        del node[last]
    return change


@pytest.mark.parametrize("change,message", [
    (_set("min_travl", 3), "unknown key(s) min_travl"),
    (_set("select.min_travl", 3), "select: unknown key(s) min_travl"),
    (_set("natset.seeds", 3), "natset: unknown key(s) seeds"),
    (_set("ingest.raw", "x"), "ingest: unknown key(s) raw"),
    (_set("logs.enable", False), "logs: unknown key(s) enable"),
    (_set("project.gapp", 1e-3), "project: unknown key(s) gapp"),
    (_set("experiments.roundabout.start", {}), "experiments.roundabout: unknown key(s) start"),
    (_set("closed_loop.rates", 10), "closed_loop: unknown key(s) rates"),
    (_set("closed_loop.rate", 0), "closed_loop.rate: 0 is not a finite number > 0"),
    (_set("closed_loop.horizon", 2.5), "closed_loop.horizon: 2.5 is not an integer >= 1"),
    (_set("closed_loop.method", "kmeans9"), "closed_loop.method: 'kmeans9' is not a method of roundabout"),
    (_set("closed_loop.experiment", "highway"), "closed_loop.experiment: 'highway' is not an experiment"),
    (_set("closed_loop.references", ["up"]), "closed_loop.references: 'up' is not a reference of roundabout"),
    (_set("closed_loop.compare_cold", "yes"), "closed_loop.compare_cold: 'yes' is not true or false"),
    (_set("closed_loop.rules", "strict"), "closed_loop.rules: 'strict' is not one of none, road"),
    (_set("closed_loop.also", {"experiment": "stop_sign"}), "closed_loop.also: {'experiment': 'stop_sign'} is not a list"),
    (_set("closed_loop.also", [{"experiment": "stop_sign", "seeds": 2}]), "closed_loop.also[0]: unknown key(s) seeds"),
    (_set("closed_loop.also", [{"experiment": "roundabout"}]), "closed_loop.also[0]: drives roundabout-kmeans7 again"),
    (_set("closed_loop.also", [{"experiment": "stop_sign", "method": "kmeans7"}]),
     "closed_loop.also[0].method: 'kmeans7' is not a method of stop_sign"),
    (_set("select.rate", 2.7), "select.rate: 2.7 is not an integer >= 1"),
    (_set("select.rate", "two"), "select.rate: 'two' is not an integer >= 1"),
    (_set("select.rate", "2"), "select.rate: '2' is not an integer >= 1"),  # a YAML string, not a number
    (_set("project.time_limit", "20"), "project.time_limit: '20' is not a finite number > 0"),
    (_set("select.min_travel", -1), "select.min_travel: -1 is not a finite number >= 0"),
    (_set("natset.min_width", 0), "natset.min_width: 0 is not a finite number > 0"),
    (_set("project.gap", 2), "project.gap: 2 is not a finite number in [0, 1)"),
    (_set("project.time_limit", "fast"), "project.time_limit: 'fast' is not a finite number > 0"),
    (_set("project.steps", 0), "project.steps: 0 is not an integer >= 1"),
    (_set("project.formulation", "gurobi"), "project.formulation: 'gurobi' is not one of scip, engine, paper"),
    (_set("project.dt", 0.1), "project.dt is 0.1 s, but select.rate 2 at 25 Hz makes steps of 0.08 s"),
    (_set("project.grid.roundabot", {"frame_skips": [1]}), "project.grid: unknown key(s) roundabot"),
    (_set("project.grid.roundabout.frame_skips", []), "project.grid.roundabout.frame_skips: a non-empty list"),
    (_set("project.grid.roundabout.frame_skips", [0]), "project.grid.roundabout.frame_skips: 0 is not an integer >= 1"),
    (_set("project.grid.roundabout.references.left.kind", "spline"), "references.left: kind 'spline' is not one of"),
    (_set("natset.methods.roundabot", {"u": {"strategy": "unimodal"}}), "natset.methods: unknown key(s) roundabot"),
    (_set("natset.methods.roundabout.kmeans7.strategy", "kmedoids"), "unknown clustering strategy 'kmedoids'"),
    (_set("natset.methods.roundabout.kmeans7.kk", 7), "natset.methods.roundabout.kmeans7"),
    (_set("experiments.roundabout.dataset", "round"), "experiments.roundabout.dataset: 'round' is not one of"),
    (_set("experiments.roundabout.recordings", []), "experiments.roundabout.recordings: a non-empty list"),
    (_set("experiments.roundabout.map", "maps/nowhere.xml"), "experiments.roundabout.map: 'maps/nowhere.xml' is not a file"),
    (_set("experiments.roundabout.start_set", None), "experiments.roundabout.start_set: a start set is required"),
    (_set("experiments.roundabout.held_out", [0]), "experiments.roundabout.held_out: recording 0 is also in recordings"),
    (_set("experiments.roundabout.held_out", 1), "experiments.roundabout.held_out: a list of recording ids"),
    (_set("natset.coverage_methods", ["kmeans9"]), "natset.coverage_methods: no experiment has a method 'kmeans9'"),
    (_set("closed_loop.also", [{"experiment": "curved_road", "method": "unimodal", "encounters": 2}]),
     "closed_loop.also[0].encounters: experiment curved_road holds no recording out"),
    (_set("closed_loop.also", [{"experiment": "roundabout", "encounters": -1}]), "closed_loop.also[0].encounters: -1"),
    (_set("experiments.roundabout.start_set", {"square": 1}), "experiments.roundabout.start_set: a region is"),
    (_set("simulate.recordings", [{"dataset": "inD", "recording_id": 1, "location_id": 4, "map": "maps/DEU_AachenAseag-1.xml",
                                   "duration": -5}]), "simulate.recordings[0].duration: -5 is not a finite number > 0"),
    (_set("logs.enabled", "yes"), "logs.enabled: 'yes' is not true or false"),
    (_drop("select"), "missing key 'select'"),
    # Values of the right key but the wrong kind: each names its key path and the value.
    (_set("logs.maps.inD", [1, 2]), "logs.maps.inD: expected a mapping, got [1, 2]"),
    (_set("logs.maps.inD", {1: "maps/nowhere.xml"}), "logs.maps.inD.1: 'maps/nowhere.xml' is not a file"),
    (_set("closed_loop.method", ["a"]), "closed_loop.method: ['a'] is not a string"),
    (_set("closed_loop.experiment", ["x"]), "closed_loop.experiment: ['x'] is not a string"),
    (_set("closed_loop.references", "left"), "closed_loop.references: 'left' is not a list"),
    (_set("ingest.raw_dir", 5), "ingest.raw_dir: 5 is not a string"),
    (_set("ingest.raw_dir", None), "ingest.raw_dir: None is not a string"),
    (_set("natset.methods.roundabout.kmeans7.k", "7"), "natset.methods.roundabout.kmeans7: k: '7' is not an integer >= 1"),
    (_set("natset.methods.roundabout.kmeans7.k", 0), "natset.methods.roundabout.kmeans7: k: 0 is not an integer >= 1"),
    (_set("natset.methods.roundabout.kmeans7.k", 2.5), "kmeans7: k: 2.5 is not an integer >= 1"),
    (_set("natset.methods.roundabout.hdbscan.min_cluster_size", 0), "hdbscan: min_cluster_size: 0 is not an integer >= 2"),
    (_set("natset.methods.roundabout.hdbscan.cluster_selection_epsilon", -1),
     "hdbscan: cluster_selection_epsilon: -1 is not a finite number >= 0"),
    (_set("natset.methods.roundabout.kmeans7.strategy", ["kmeans"]), "unknown clustering strategy ['kmeans']"),
    (_set("project.grid.roundabout.references.left.waypoints", [[1, 2, 3]]),
     "project.grid.roundabout.references.left.waypoints: [[1, 2, 3]] is not a list of at least 1 [x, y] pairs"),
    (_set("project.grid.roundabout.references.left.waypoints", "abc"), "references.left.waypoints: 'abc' is not a list"),
    (_set("project.grid.roundabout.references.left.waypoints", [[1, "a"]]), "references.left.waypoints: 'a' is not"),
    (_set("project.grid.roundabout.references.left.speed", 0), "references.left.speed: 0 is not a finite number > 0"),
    (_set("project.grid.roundabout.frame_skips", [1, 1]), "project.grid.roundabout.frame_skips: [1, 1] lists a frame skip twice"),
    (_set("experiments.roundabout.start_set", {"circle": {"center": [99.3, -0.3], "radius": -4}}),
     "experiments.roundabout.start_set.circle.radius: -4 is not a finite number > 0"),
    (_set("experiments.roundabout.start_set", {"circle": {"center": [99.3], "radius": 4}}),
     "experiments.roundabout.start_set.circle.center: [99.3] is not an [x, y] pair"),
    (_set("experiments.roundabout.end_set", {"polygon": [[0, 0], [1, 1]]}),
     "experiments.roundabout.end_set.polygon: [[0, 0], [1, 1]] is not a list of at least 3 [x, y] pairs"),
    (_set("experiments.roundabout.recordings", [0, 0]), "experiments.roundabout.recordings: [0, 0] lists a recording twice"),
    (_set("experiments.roundabout.dataset", ["rounD"]), "experiments.roundabout.dataset: ['rounD'] is not one of"),
    (_set("simulate.recordings", [{"dataset": "inD", "recording_id": 1, "location_id": 4, "map": "maps/DEU_AachenAseag-1.xml"}] * 2),
     "simulate.recordings[1]: inD recording 1 is listed twice"),
    (_set("simulate.recordings", {"dataset": "inD"}), "simulate.recordings: {'dataset': 'inD'} is not a list"),
    (_set("project.formulation", ["scip"]), "project.formulation: ['scip'] is not one of scip, engine, paper"),
    (_set("project.rules", ["speed"]), "project.rules: 'speed' is not one of none, road"),
    (_set("project.rules", ["none", "none"]), "project.rules: ['none', 'none'] lists a rule set twice"),
    (_set("project.rules", "road"), "project.rules: a non-empty list of rule sets (none, road) is needed"),
    (_set("closed_loop.compare_cold", 1), "closed_loop.compare_cold: 1 is not true or false"),
    (_set("context.headway", 0), "context.headway: 0 is not a finite number > 0"),
    (_set("context.gap", 1.0), "context: unknown key(s) gap"),
])
def test_a_bad_value_names_its_key(tmp_path, monkeypatch, change, message):
    with pytest.raises(ParamsError) as exc:
        _load(tmp_path, monkeypatch, change)
    assert message in str(exc.value)
    assert str(tmp_path / "params.yaml") in str(exc.value)


def test_a_bad_params_file_is_one_line_and_exit_1(tmp_path, monkeypatch, capsys):
    from pipelines.cli import main

    params = copy.deepcopy(BASE)
    params["select"]["rate"] = 2.7
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(ROOT)
    assert main(["stage", "select", "--params", str(tmp_path / "params.yaml")]) == 1
    err = capsys.readouterr().err
    assert "select.rate: 2.7 is not an integer" in err and "Traceback" not in err


@pytest.mark.parametrize("stage,change,message", [
    ("simulate", _set("simulate.recordings", "abc"), "simulate.recordings: 'abc' is not a list"),
    ("ingest", _set("ingest.raw_dir", 5), "ingest.raw_dir: 5 is not a string"),
    ("ingest", _set("ingest.raw_dir", None), "ingest.raw_dir: None is not a string"),
    ("ingest", _set("logs.maps.inD", [1, 2]), "logs.maps.inD: expected a mapping, got [1, 2]"),
    ("select", _set("experiments.roundabout.start_set", {"circle": {"center": [99.3, -0.3], "radius": -4}}),
     "experiments.roundabout.start_set.circle.radius: -4 is not a finite number > 0"),
    ("select", _set("experiments.roundabout.recordings", [0, 0]), "recordings: [0, 0] lists a recording twice"),
    ("natset", _set("natset.methods.roundabout.kmeans7.k", "7"), "k: '7' is not an integer >= 1"),
    ("natset", _set("natset.methods.roundabout.kmeans7.k", 0), "k: 0 is not an integer >= 1"),
    ("natset", _set("natset.methods.roundabout.hdbscan.min_cluster_size", 0), "min_cluster_size: 0 is not an integer >= 2"),
    ("project", _set("project.grid.roundabout.references.left.waypoints", "abc"), "waypoints: 'abc' is not a list"),
    ("project", _set("project.grid.roundabout.references.left.waypoints", [[1, 2, 3]]), "waypoints: [[1, 2, 3]] is not"),
    ("closed_loop", _set("closed_loop.method", ["a"]), "closed_loop.method: ['a'] is not a string"),
    ("closed_loop", _set("closed_loop.experiment", ["x"]), "closed_loop.experiment: ['x'] is not a string"),
])
def test_a_stage_refuses_a_bad_value_of_its_own_sections_in_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys,
                                                                                        stage, change, message):
    from pipelines.cli import main

    params = copy.deepcopy(BASE)
    change(params)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    (tmp_path / "maps").symlink_to(ROOT / "maps")  # the maps params.yaml names, by their relative paths
    monkeypatch.chdir(tmp_path)
    assert main(["stage", stage]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["maps", "params.yaml"], "nothing written"


def test_a_stage_reads_only_its_own_sections(tmp_path, monkeypatch):
    """A section the stage does not read is not checked by it (and is not a DVC param of it)."""
    from pipelines import select

    params = copy.deepcopy(BASE)
    params["natset"]["methods"]["roundabout"]["kmeans7"]["k"] = 0  # natset's, not select's
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(ROOT)
    loaded = select.load(tmp_path / "params.yaml")
    assert loaded.select.rate == 2 and loaded.natset is None and loaded.project is None
    assert set(loaded.experiments) == {"curved_road", "intersection", "roundabout", "stop_sign"}

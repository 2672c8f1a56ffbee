"""Run logs: every .rrd opens with the Rerun CLI, every .mcap with the mcap reader."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

import schemas
from natproj_core.data.tableio import read_table
from natproj_core.sets.conditioned import unconditioned
from pipelines import layout

STAGES = ("simulate", "ingest", "select", "slice", "natset", "project", "closed_loop")


def _rerun(*args) -> str:
    exe = Path(sys.executable).parent / "rerun"
    out = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout + out.stderr


def _timelines(rrd) -> set[str]:
    from rerun.chunk import RrdReader

    out = set()
    for chunk in RrdReader(rrd).stream():
        schema = chunk.to_record_batch().schema
        out |= {f.name for f in schema if (f.metadata or {}).get(b"rerun:kind") == b"index"}
    return out


def _files(project, ext):
    return sorted((project / "logs").glob(f"*/*.{ext}"))


def test_every_stage_writes_both_logs(project):
    for stage in STAGES:
        assert list((project / "logs" / stage).glob("*.rrd")), stage
        assert {p.stem for p in (project / "logs" / stage).glob("*.rrd")} == {p.stem for p in (project / "logs" / stage).glob("*.mcap")}


def test_rrd_files_verify_and_hold_the_expected_entities(project):
    rrds = _files(project, "rrd")
    assert "verified without error" in _rerun("rrd", "verify", *map(str, rrds))
    expected = {
        "simulate-rounD-00.rrd": ["/world/map", "/world/tracks/car", "/world/tracks/car/now", "/world/tracks/pedestrian",
                                  "/world/boxes/car", "/world/boxes/pedestrian", "/world/stops",
                                  "/metrics/standing_vehicles", "/metrics/interaction"],
        "slice-roundabout.rrd": ["/world/map", "/world/slices", "/metrics/hull_states"],
        "ingest-rounD-00.rrd": ["/world/map", "/world/tracks/car", "/world/tracks/pedestrian"],
        "select-roundabout.rrd": ["/world/map", "/world/selected", "/world/regions/start_set"],
        "natset-roundabout.rrd": ["/world/natset/kmeans7/hulls", "/world/natset/hdbscan/noise", "/metrics/kmeans7/area",
                                  "/world/natset/kmeans7/yielding_vehicle", "/world/support/yielding_vehicle"],
        "closed_loop-roundabout-kmeans7-encounters-free_trip_blind.rrd": ["/world/free_trip/blind/vehicle",
                                                                         "/world/free_trip/blind/driven"],
        "closed_loop-roundabout-kmeans7.rrd": ["/world/map", "/world/left/reference", "/world/left/projection",
                                               "/world/left/driven", "/world/left/vehicle", "/metrics/left/latency_ms"],
        "closed_loop-stop_sign-unimodal-road.rrd": ["/world/map", "/world/through/driven", "/world/rules/stop/lanelet_5"],
        "project-roundabout.rrd": ["/world/projection/left/reference", "/world/projection/left/kmeans7/fs8",
                                   "/metrics/distance/left/kmeans7/fs8", "/metrics/solve/left/kmeans7/fs8",
                                   "/world/rules/speed/13.89_mps_0_0"],
        # the stop line, and the reference's run through it marked as broken
        "project-stop_sign.rrd": ["/world/rules/stop/lanelet_5", "/world/violations"],
    }
    assert set(expected) <= {p.name for p in rrds}
    # each encounter's log: the driven vehicle among the others, and the context of every call
    met = [p for p in rrds if "-encounters-" in p.name and "free_trip" not in p.name]
    assert len(met) == 5, met
    for rrd in met:
        name = rrd.stem.rsplit("-encounters-", 1)[1]
        expected[rrd.name] = [f"/world/{name}/vehicle", f"/world/{name}/others/car", f"/metrics/{name}/context"]
    for rrd in rrds:
        printed = _rerun("rrd", "print", "-v", str(rrd))
        for entity in expected.get(rrd.name, []):
            assert entity in printed, (rrd.name, entity)
        if rrd.parent.name in ("simulate", "slice", "natset", "project", "closed_loop"):
            assert {"frame", "time"} <= _timelines(rrd), rrd.name


def test_natset_log_has_the_tables_clusters_at_mid_horizon(project):
    from rerun.chunk import RrdReader

    steps = unconditioned(read_table(project / layout.NATSET / "natset_steps", schemas.NATSET_STEPS))
    k7 = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "kmeans7")]
    hd = steps[(steps["experiment"] == "roundabout") & (steps["method"] == "hdbscan")]
    counts = {}
    for chunk in RrdReader(project / "logs" / "natset" / "natset-roundabout.rrd").stream():
        path = str(chunk.entity_path)
        if not path.endswith("/hulls"):
            continue
        batch = chunk.to_record_batch()
        frames = batch.column("frame").to_pylist()
        strips = batch.column("LineStrips2D:strips").to_pylist()
        for f, s in zip(frames, strips):
            counts[(path.split("/natset/")[1].removesuffix("/hulls"), f)] = len(s)  # method, or method/context
    for method, table in (("kmeans7", k7), ("hdbscan", hd)):
        mid = int(len(table) // 2)
        assert counts[(method, mid)] == int(table.set_index("step").at[mid, "n_clusters"])


def test_mcap_files_read_back(project):
    for path in _files(project, "mcap"):
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            topics = {c.topic for c in summary.channels.values()}
            schemas_ = {s.name for s in summary.schemas.values()}
            assert "/map" in topics and "foxglove.SceneUpdate" in schemas_
            assert summary.statistics.message_count > 0
            n = 0
            for schema, channel, message in reader.iter_messages():
                body = json.loads(message.data)  # every message decodes
                if schema.name == "foxglove.SceneUpdate":
                    assert all("lines" in e and "frame_id" in e for e in body["entities"])
                n += 1
            assert n == summary.statistics.message_count
            meta = list(reader.iter_metadata())
            assert any(m.name == "natproj" and m.metadata["stage"] == path.parent.name for m in meta)
        if path.name == "slice-roundabout.mcap":
            assert {"/slices", "/metrics"} <= topics
        if path.name == "simulate-rounD-00.mcap":
            assert {"/tracks", "/tracks/car"} <= topics
        if path.name == "natset-roundabout.mcap":
            assert {"/natset/kmeans7", "/natset/hdbscan", "/metrics"} <= topics
        if path.name == "project-roundabout.mcap":
            assert {"/projection/left", "/projection/down", "/projection/right", "/metrics"} <= topics


def test_logging_switch(tmp_path):
    from natproj_core.common.runlog import RunLog

    with RunLog(tmp_path, "x", enabled=False) as log:
        log.log_map([np.zeros((2, 2))])
    assert list(tmp_path.iterdir()) == []
    with RunLog(tmp_path, "x") as log:
        log.log_map([np.zeros((2, 2))])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap", "x.rrd"]


def test_every_context_has_its_colour():
    from natproj_core.data.context import Context
    from pipelines.logs import CONTEXT_COLOURS

    assert set(CONTEXT_COLOURS) == {c.value for c in Context}

"""natproj refresh: new recordings in, nothing lost when killed, only what changed re-run, a lock."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import schemas
from natproj_core.levelx import write_recording
from natproj_core.refresh import read_manifest, refresh_lock
from natproj_core.simulate import SimConfig, simulate
from natproj_core.tableio import read_table
from tests.conftest import ROOT, dvc

STAGES = ("ingest", "select")  # a short pipeline: enough to see what re-runs


def _natproj(work, *args, env=None):
    exe = Path(sys.executable).parent / "natproj"
    full_env = {**os.environ, "PATH": f"{exe.parent}{os.pathsep}{os.environ['PATH']}", **(env or {})}
    return subprocess.run([str(exe), *args], cwd=work, capture_output=True, text=True, env=full_env, timeout=600)


def _record(folder: Path, frankenburg, rid: int, seed: int) -> None:
    rec = simulate(frankenburg, rid, "inD", 2, SimConfig(duration=40.0, arrivals_per_minute=12), seed=seed)
    write_recording(rec, folder / "inD")


@pytest.fixture
def proj(tmp_path, frankenburg):
    work = tmp_path / "proj"
    for name in ("maps", "natproj_core", "pipelines", "schemas"):
        shutil.copytree(ROOT / name, work / name, ignore=shutil.ignore_patterns("__pycache__"))
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["ingest"]["raw_dir"] = "raw"
    params["logs"]["enabled"] = False
    params["experiments"] = {"intersection": {**params["experiments"]["intersection"], "recordings": [7, 8, 9]}}
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    full = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    (work / "dvc.yaml").write_text(yaml.safe_dump({"stages": {s: full["stages"][s] for s in STAGES}}, sort_keys=False))
    subprocess.run(["git", "init", "-q"], cwd=work, check=True)
    dvc(work, "init", "-q")
    dvc(work, "config", "core.analytics", "false")
    source = tmp_path / "incoming"
    _record(source, frankenburg, 7, seed=1)
    return work, source


def _log(work):
    return [json.loads(line) for line in (work / "refresh" / "log.jsonl").read_text().splitlines()]


def _tracks(work):
    t = read_table(work / "data" / "tracks", schemas.TRACKS)
    return sorted(t["recording_id"].unique().tolist())


def test_first_second_changed_and_corrupt(proj, frankenburg):
    work, source = proj
    first = _natproj(work, "refresh", "--source", str(source))
    assert first.returncode == 0, first.stderr
    assert _log(work)[-1]["new"] == ["inD/07"] and set(_log(work)[-1]["stages_run"]) == set(STAGES)
    assert _tracks(work) == [7]

    second = _natproj(work, "refresh", "--source", str(source))
    assert second.returncode == 0 and "nothing new" in second.stdout
    assert _log(work)[-1]["stages_run"] == [] and _log(work)[-1]["new"] == []

    _record(source, frankenburg, 7, seed=2)  # the same recording, changed
    changed = _natproj(work, "refresh", "--source", str(source))
    assert changed.returncode == 0
    assert _log(work)[-1]["changed"] == ["inD/07"] and set(_log(work)[-1]["stages_run"]) == set(STAGES)

    _record(source, frankenburg, 8, seed=3)  # a good one beside a corrupt one
    _record(source, frankenburg, 9, seed=4)
    bad = source / "inD" / "09_tracks.csv"
    bad.write_text(bad.read_text()[: len(bad.read_text()) // 3])  # truncated mid-line
    _record(source, frankenburg, 10, seed=5)
    (source / "inD" / "10_tracksMeta.csv").write_text("recordingId,trackId\n10,0\n")  # missing columns
    mixed = _natproj(work, "refresh", "--source", str(source))
    assert mixed.returncode == 2, mixed.stderr
    entry = _log(work)[-1]
    assert entry["new"] == ["inD/08"] and set(entry["refused"]) == {"inD/09", "inD/10"}
    assert "09_tracks.csv" in entry["refused"]["inD/09"] and "missing column" in entry["refused"]["inD/10"]
    assert _tracks(work) == [7, 8]
    reports = list((work / "refresh" / "quarantine").rglob("*_REFUSED.txt"))
    assert {p.name for p in reports} == {"09_REFUSED.txt", "10_REFUSED.txt"}
    assert set(read_manifest(work / "raw")) == {"inD/07", "inD/08"}


@pytest.mark.parametrize("point", ["mid-copy", "journal", "mid-rename", "manifest", "ingest-write"])
def test_killed_refresh_loses_nothing_and_the_next_completes(proj, frankenburg, point):
    work, source = proj
    assert _natproj(work, "refresh", "--source", str(source)).returncode == 0
    before = (work / "raw" / "inD" / "07_tracks.csv").read_bytes()
    _record(source, frankenburg, 7, seed=9)
    _record(source, frankenburg, 8, seed=8)
    killed = _natproj(work, "refresh", "--source", str(source), env={"NATPROJ_REFRESH_KILL_AT": point})
    assert killed.returncode != 0, killed.stdout
    # Raw data: every recording is whole, either the old or the new version.
    raw07 = (work / "raw" / "inD" / "07_tracks.csv").read_bytes()
    assert raw07 in (before, (source / "inD" / "07_tracks.csv").read_bytes())
    assert _tracks(work) == [7], "the previous outputs are still there and readable"
    again = _natproj(work, "refresh", "--source", str(source))
    assert again.returncode == 0, again.stderr
    assert (work / "raw" / "inD" / "07_tracks.csv").read_bytes() == (source / "inD" / "07_tracks.csv").read_bytes()
    assert set(read_manifest(work / "raw")) == {"inD/07", "inD/08"}
    assert _tracks(work) == [7, 8]
    assert not (work / "raw" / ".staging").exists() and not (work / "raw" / ".journal.json").exists()
    assert "up to date" in dvc(work, "status")


def test_lock(proj):
    work, source = proj
    with refresh_lock(work / "refresh" / "lock"):
        blocked = _natproj(work, "refresh", "--source", str(source))
    assert blocked.returncode == 75 and "another refresh is running" in blocked.stderr
    assert not (work / "raw" / "manifest.json").exists()
    assert _natproj(work, "refresh", "--source", str(source)).returncode == 0


def test_refuses_to_write_into_the_simulated_data(proj):
    work, source = proj
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["ingest"]["raw_dir"] = "data/raw"
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    out = _natproj(work, "refresh", "--source", str(source))
    assert out.returncode == 1 and "simulated default data" in out.stderr

"""natproj refresh: new recordings in, nothing lost when killed, only what changed re-run, a lock."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import schemas
from natproj_core.data.levelx import Recording, write_recording
from natproj_core.data.refresh import read_manifest, refresh_lock
from natproj_core.data.tableio import read_table
from natproj_core.twin.simulate import SimConfig, simulate
from tests.conftest import ROOT, copy_env, dvc

STAGES = ("ingest", "select")  # a short pipeline: enough to see what re-runs


def _natproj(work, *args, env=None):
    exe = Path(sys.executable).parent / "natproj"
    return subprocess.run([str(exe), *args], cwd=work, capture_output=True, text=True, env=copy_env(work, **(env or {})),
                          timeout=600)


_RECORDINGS: dict[tuple[int, int], Recording] = {}  # seeded, hence made once per test session


def _record(folder: Path, frankenburg, rid: int, seed: int) -> None:
    if (rid, seed) not in _RECORDINGS:
        config = SimConfig(duration=40.0, arrivals_per_minute=12)
        _RECORDINGS[rid, seed] = simulate(frankenburg, rid, "inD", 2, config, seed=seed)
    write_recording(_RECORDINGS[rid, seed], folder / "inD")


@pytest.fixture
def proj(tmp_path, frankenburg):
    work = tmp_path / "proj"
    for name in ("maps", "natproj_core", "pipelines", "schemas"):
        shutil.copytree(ROOT / name, work / name, ignore=shutil.ignore_patterns("__pycache__"))
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["ingest"]["raw_dir"] = "raw"
    params["logs"]["enabled"] = False
    # Any vehicle of the short recordings made below is one of the experiment's.
    params["experiments"] = {"intersection": {**params["experiments"]["intersection"], "recordings": [7, 8, 9], "held_out": [],
                                              "start_set": {"circle": {"center": [0.0, 0.0], "radius": 1000.0}},
                                              "end_set": None}}
    params["natset"]["methods"] = {"intersection": params["natset"]["methods"]["intersection"]}
    params["project"]["grid"] = {"intersection": params["project"]["grid"]["intersection"]}
    params["closed_loop"] = {**params["closed_loop"], "experiment": "intersection", "method": "kmeans3", "references": [],
                            "also": []}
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


def test_a_file_written_while_the_refresh_reads_it_waits_for_the_next(proj, monkeypatch):
    """A writer process appends to tracks.csv while the refresh copies it: nothing of it goes in,
    and the next refresh takes the finished file, with a manifest that describes raw/."""
    import natproj_core.data.refresh as refresh_core
    from natproj_core.data.refresh import hash_triplet
    from pipelines.params.full import load_params
    from pipelines.refresh import refresh

    work, source = proj
    monkeypatch.chdir(work)
    tracks = source / "inD" / "07_tracks.csv"
    real_copy = shutil.copyfile

    def copy_while_written(src, dst, **kwargs):
        if Path(src).name == tracks.name:
            writer = ("import sys; f = open(sys.argv[1], 'a'); "
                      "f.write('7,99999,' + ','.join(['0'] * 20) + '\\n'); f.close()")
            subprocess.run([sys.executable, "-c", writer, str(src)], check=True)
        return real_copy(src, dst, **kwargs)

    monkeypatch.setattr(refresh_core.shutil, "copyfile", copy_while_written)
    assert refresh(load_params(), source, repro=False) == 0
    assert not (work / "raw" / "inD" / "07_tracks.csv").exists()
    assert read_manifest(work / "raw") == {}
    assert not (work / "raw" / ".staging" / "inD" / "07_tracks.csv").exists()
    monkeypatch.undo()
    # The writer is done (its row is a bad one: the finished file gets validated and refused).
    lines = tracks.read_text().splitlines()
    tracks.write_text("\n".join(lines[:-1]) + "\n")
    monkeypatch.chdir(work)
    assert refresh(load_params(), source, repro=False) == 0
    raw = work / "raw" / "inD"
    assert (raw / "07_tracks.csv").read_bytes() == tracks.read_bytes()
    assert read_manifest(work / "raw") == {"inD/07": hash_triplet(raw, 7)}


def test_an_empty_source_is_an_error_and_prunes_nothing(proj, tmp_path):
    work, source = proj
    assert _natproj(work, "refresh", "--source", str(source)).returncode == 0
    empty = tmp_path / "unmounted"
    empty.mkdir()
    out = _natproj(work, "refresh", "--source", str(empty), "--prune")
    assert out.returncode == 1 and "no recordings" in out.stderr and "nothing was changed" in out.stderr
    assert (work / "raw" / "inD" / "07_tracks.csv").exists() and set(read_manifest(work / "raw")) == {"inD/07"}


def test_pruning_every_recording_needs_confirmation(proj, frankenburg, tmp_path):
    work, source = proj
    assert _natproj(work, "refresh", "--source", str(source), "--no-repro").returncode == 0
    other = tmp_path / "other"
    _record(other, frankenburg, 8, seed=3)
    out = _natproj(work, "refresh", "--source", str(other), "--prune", "--no-repro")
    assert out.returncode == 1 and "would remove every recording" in out.stderr and "--prune-all" in out.stderr
    assert set(read_manifest(work / "raw")) == {"inD/07"}
    assert _natproj(work, "refresh", "--source", str(other), "--prune-all", "--no-repro").returncode == 0
    assert set(read_manifest(work / "raw")) == {"inD/08"}
    assert not (work / "raw" / "inD" / "07_tracks.csv").exists()


def test_the_same_recording_twice_names_both_copies(proj, frankenburg):
    work, source = proj
    _record(source / "inD-dataset-v1.1" / "data", frankenburg, 7, seed=1)
    release = source / "inD-dataset-v1.1" / "data"
    (release / "inD").rename(release / "tmp")
    for f in (release / "tmp").iterdir():
        f.rename(release / f.name)
    (release / "tmp").rmdir()
    out = _natproj(work, "refresh", "--source", str(source), "--no-repro")
    assert out.returncode == 1 and "there twice" in out.stderr
    assert str(source / "inD") in out.stderr and str(release) in out.stderr
    assert not (work / "raw" / "manifest.json").exists()
    ingest = _natproj(work, "ingest", "--raw", str(source), "--out", str(work / "t"))
    assert ingest.returncode == 1 and "there twice" in ingest.stderr and not (work / "t").exists()


def test_the_dataset_comes_from_its_own_folder_names_only(tmp_path):
    from natproj_core.data.ingest import dataset_of

    for name, expected in (("inD", "inD"), ("rounD", "rounD"), ("inD-dataset-v1.1/data", "inD"),
                           ("rounD-dataset-v1.0/data", "rounD"), ("indigo/incoming", None), ("roundup", None),
                           ("indigo/rounD", "rounD"), ("rounds/inD", "inD")):
        (tmp_path / name).mkdir(parents=True, exist_ok=True)
        assert dataset_of(tmp_path / name) == expected, name


def test_a_refresh_killed_with_its_process_group_heals_in_one(proj, frankenburg):
    """systemd's timeout or the OOM killer: refresh, dvc repro and the stage die together."""
    work, source = proj
    assert _natproj(work, "refresh", "--source", str(source)).returncode == 0
    _record(source, frankenburg, 8, seed=8)
    exe = Path(sys.executable).parent / "natproj"
    env = copy_env(work, NATPROJ_REFRESH_KILL_GROUP_AT="ingest-write")
    killed = subprocess.run([str(exe), "refresh", "--source", str(source)], cwd=work, env=env, capture_output=True,
                            text=True, timeout=600, start_new_session=True)
    assert killed.returncode == -9
    lock = work / ".dvc" / "tmp" / "rwlock"
    assert lock.exists() and json.loads(lock.read_text()).get("write"), "the dead repro left its lock"
    again = _natproj(work, "refresh", "--source", str(source))
    assert again.returncode == 0, again.stderr
    assert _tracks(work) == [7, 8]
    assert "Data and pipelines are up to date." in dvc(work, "status")


def _start(work, *args, **env) -> subprocess.Popen:
    exe = Path(sys.executable).parent / "natproj"
    return subprocess.Popen([str(exe), *args], cwd=work, env=copy_env(work, **env), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _held(hold: Path) -> dict[str, str]:
    """The environment that holds a process at the checkpoint NATPROJ_HOLD_AT while `hold` exists."""
    hold.touch()
    return {"NATPROJ_HOLD_FILE": str(hold)}


def _wait_for(path: Path, process: subprocess.Popen, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert process.poll() is None, f"it ended before {path.name}: {process.communicate()}"
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


def test_two_real_refreshes_at_once_take_the_data_in_once(proj, frankenburg, tmp_path):
    work, source = proj
    hold = tmp_path / "hold"
    first = _start(work, "refresh", "--source", str(source), NATPROJ_HOLD_AT="refresh-locked", **_held(hold))
    try:
        _wait_for(Path(f"{hold}.reached"), first)  # the first holds the lock, nothing taken in yet
        second = _natproj(work, "refresh", "--source", str(source))
        assert second.returncode == 75 and "another refresh is running" in second.stderr, second.stderr
        assert not (work / "raw" / "manifest.json").exists()
    finally:
        hold.unlink(missing_ok=True)
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    # Started at the same moment: one takes the data in, the other waits its turn or finds nothing new.
    _record(source, frankenburg, 8, seed=8)
    both = [_start(work, "refresh", "--source", str(source)) for _ in range(2)]
    outcomes = [(p.wait(timeout=600), p.communicate()[1]) for p in both]
    assert sorted(code for code, _ in outcomes) in ([0, 0], [0, 75]), outcomes
    assert set(read_manifest(work / "raw")) == {"inD/07", "inD/08"}
    assert [e["new"] for e in _log(work)] == [["inD/07"], ["inD/08"]] + [[]] * (len(_log(work)) - 2)
    assert _tracks(work) == [7, 8] and "up to date" in dvc(work, "status")


def test_a_refresh_during_a_manual_repro_changes_nothing_and_says_try_later(proj, frankenburg, tmp_path):
    work, source = proj
    assert _natproj(work, "refresh", "--source", str(source)).returncode == 0
    _record(source, frankenburg, 8, seed=8)
    hold = tmp_path / "hold"
    exe = Path(sys.executable).parent / "dvc"
    manual = subprocess.Popen([str(exe), "repro", "--force", "ingest"], cwd=work, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              env=copy_env(work, NATPROJ_HOLD_AT="ingest-write", **_held(hold)))
    try:
        _wait_for(Path(f"{hold}.reached"), manual)  # the manual repro is inside its ingest stage
        busy = _natproj(work, "refresh", "--source", str(source))
        assert busy.returncode == 75 and "a dvc repro is running" in busy.stderr, busy.stderr
        assert set(read_manifest(work / "raw")) == {"inD/07"}, "nothing went in under the running pipeline"
    finally:
        hold.unlink(missing_ok=True)
    out, err = manual.communicate(timeout=600)
    assert manual.returncode == 0, out + err
    again = _natproj(work, "refresh", "--source", str(source))
    assert again.returncode == 0, again.stderr
    assert set(read_manifest(work / "raw")) == {"inD/07", "inD/08"}
    assert _tracks(work) == [7, 8] and "up to date" in dvc(work, "status")

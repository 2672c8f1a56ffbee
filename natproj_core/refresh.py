"""Scheduled dataset refresh: take new and changed recordings in, atomically, without losing any.

A refresh (1) finds recording triplets in a source folder and hashes them, (2) compares with the
manifest of the raw folder, (3) validates each new or changed recording with the reader and
quarantines the bad ones with a report, (4) stages the good files inside the raw folder, writes a
journal of the renames, performs them and writes the new manifest, each step atomic, and (5) lets
the caller re-run the pipeline. A refresh killed at any moment is rolled forward by the next one:
staged files and the journal survive, renames are idempotent, and the manifest is replaced last.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import signal
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from natproj_core.ingest import discover
from natproj_core.levelx import RecordingError, read_recording, triplet_paths

MANIFEST = "manifest.json"
STAGING = ".staging"
JOURNAL = ".journal.json"


class RefreshLocked(RuntimeError):
    """Another refresh holds the lock."""


@dataclass
class Plan:
    new: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    refused: dict[str, str] = field(default_factory=dict)  # recording key -> problem


def checkpoint(name: str) -> None:
    """Test hook: NATPROJ_REFRESH_KILL_AT=<name> kills the process here, as a power cut would."""
    if os.environ.get("NATPROJ_REFRESH_KILL_AT") == name:
        os.kill(os.getpid(), signal.SIGKILL)


@contextmanager
def refresh_lock(path: Path) -> Iterator[None]:
    """An exclusive, non-blocking lock; the kernel drops it if the holder dies."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = open(path, "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        raise RefreshLocked(f"another refresh is running (lock {path} is held)") from None
    try:
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def key_of(dataset: str, recording_id: int) -> str:
    return f"{dataset}/{recording_id:02d}"


def hash_triplet(folder: Path, recording_id: int) -> str:
    h = hashlib.sha256()
    for path in triplet_paths(folder, recording_id):
        h.update(path.name.encode())
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def read_manifest(raw: Path) -> dict[str, str]:
    path = raw / MANIFEST
    return json.loads(path.read_text())["recordings"] if path.exists() else {}


def _write_json(path: Path, payload: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as fh:
        json.dump(payload, fh, indent=1, sort_keys=True)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def plan(source: Path, raw: Path, prune: bool = False) -> tuple[Plan, dict[str, tuple[str, Path, int, str]]]:
    """What a refresh would do; incoming maps key -> (dataset, folder, id, hash) for new/changed."""
    manifest = read_manifest(raw)
    found = {}
    for dataset, folder, rid in discover(source):
        key = key_of(dataset, rid)
        try:
            found[key] = (dataset, folder, rid, hash_triplet(folder, rid))
        except OSError as exc:
            found[key] = (dataset, folder, rid, f"unreadable: {exc}")
    p = Plan()
    incoming = {}
    for key, (dataset, folder, rid, digest) in sorted(found.items()):
        if manifest.get(key) == digest:
            continue
        (p.changed if key in manifest else p.new).append(key)
        incoming[key] = (dataset, folder, rid, digest)
    if prune:
        p.removed = sorted(set(manifest) - set(found))
    return p, incoming


def validate(incoming: dict, p: Plan, quarantine: Path) -> dict:
    """Read every incoming recording; the bad ones go to quarantine with a report, the rest stay."""
    good = {}
    for key, (dataset, folder, rid, digest) in incoming.items():
        try:
            if digest.startswith("unreadable"):
                raise RecordingError(f"{folder}: {digest}")
            read_recording(folder, rid, dataset)
            good[key] = (dataset, folder, rid, digest)
        except RecordingError as exc:
            p.refused[key] = str(exc)
            dest = quarantine / time.strftime("%Y%m%dT%H%M%S") / dataset
            dest.mkdir(parents=True, exist_ok=True)
            for src in triplet_paths(folder, rid):
                if src.exists():
                    shutil.copy2(src, dest / src.name)
            (dest / f"{rid:02d}_REFUSED.txt").write_text(f"{key}: {exc}\n")
    for key in p.refused:
        for lst in (p.new, p.changed):
            if key in lst:
                lst.remove(key)
    return good


def commit(raw: Path, good: dict, removed: list[str]) -> None:
    """Stage, journal, rename, manifest: each step survives a kill and the next refresh finishes it."""
    staging = raw / STAGING
    renames = []
    for key, (dataset, folder, rid, _) in sorted(good.items()):
        for src in triplet_paths(folder, rid):
            staged = staging / dataset / src.name
            staged.parent.mkdir(parents=True, exist_ok=True)
            tmp = staged.with_name(f".{staged.name}.tmp")
            shutil.copyfile(src, tmp)
            os.replace(tmp, staged)
            checkpoint("mid-copy")
            renames.append((str(staged.relative_to(raw)), str((raw / dataset / src.name).relative_to(raw))))
    manifest = read_manifest(raw)
    manifest.update({key: digest for key, (_, _, _, digest) in good.items()})
    for key in removed:
        manifest.pop(key, None)
    deletions = [str((raw / key.split("/")[0] / p.name).relative_to(raw))
                 for key in removed for p in triplet_paths(Path("."), int(key.split("/")[1]))]
    _write_json(raw / JOURNAL, {"renames": renames, "deletions": deletions, "manifest": manifest})
    checkpoint("journal")
    roll_forward(raw)


def roll_forward(raw: Path) -> bool:
    """Finish an interrupted commit, if the journal says there is one. True if there was."""
    journal = raw / JOURNAL
    if not journal.exists():
        shutil.rmtree(raw / STAGING, ignore_errors=True)  # staged files of a refresh killed before its journal
        return False
    plan_ = json.loads(journal.read_text())
    for i, (staged, final) in enumerate(plan_["renames"]):
        src, dst = raw / staged, raw / final
        if src.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
        if i == 0:
            checkpoint("mid-rename")
    for rel in plan_["deletions"]:
        (raw / rel).unlink(missing_ok=True)
    _write_json(raw / MANIFEST, {"recordings": plan_["manifest"]})
    checkpoint("manifest")
    journal.unlink()
    shutil.rmtree(raw / STAGING, ignore_errors=True)
    return True

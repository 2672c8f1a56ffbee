"""Scheduled dataset refresh: take new and changed recordings in, atomically, without losing any.

A refresh (1) finds recording triplets in a source folder and hashes them, (2) compares with the
manifest of the raw folder, (3) copies each new or changed triplet into a staging folder inside
the raw folder and hashes the copy (a triplet whose source changes while it is copied, such as a
file still being written, is left for the next refresh), (4) validates the staged copies with the
reader and quarantines the bad ones with a report, (5) writes a journal of the renames, performs
them and writes the new manifest, each step atomic, and (6) lets the caller re-run the pipeline.
What is validated is exactly what is committed, and the manifest describes the bytes in raw/. A refresh killed at any moment is rolled forward by the next one:
staged files and the journal survive, renames are idempotent, and the manifest is replaced last.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from natproj_core.common.faults import checkpoint
from natproj_core.data.ingest import discover
from natproj_core.data.levelx import RecordingError, read_recording, triplet_paths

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
    unsettled: list[str] = field(default_factory=list)  # changed while being copied: next time
    found: int = 0  # recordings in the source


def _holds_dvc(pid: int) -> bool:
    """Whether `pid` is a live DVC process: not gone, not a zombie nobody reaped yet, and not a
    reused PID of some other program."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    proc = Path(f"/proc/{pid}")
    if not proc.exists():  # no procfs here: trust the signal check
        return True
    try:
        state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except (OSError, IndexError):
        return False  # it ended while we looked
    return state != "Z" and "dvc" in cmdline


def _stage_locks(repo: Path) -> tuple[Path, dict, set[int]]:
    """DVC's stage lock (.dvc/tmp/rwlock): its path, its entries and the PIDs that hold them."""
    path = repo / ".dvc" / "tmp" / "rwlock"
    try:
        locks = json.loads(path.read_text() or "{}")
    except (FileNotFoundError, json.JSONDecodeError):
        return path, {}, set()
    holders = [i for infos in locks.get("read", {}).values() for i in infos] + list(locks.get("write", {}).values())
    return path, locks, {int(i.get("pid", 0)) for i in holders}


def running_dvc(repo: Path) -> list[int]:
    """The live DVC processes that hold stage locks of `repo`: a `dvc repro` under way."""
    return sorted(pid for pid in _stage_locks(repo)[2] if _holds_dvc(pid))


def clear_stale_dvc_locks(repo: Path) -> list[int]:
    """Drop the entries of DVC's stage lock (.dvc/tmp/rwlock) whose process no longer exists: a
    `dvc repro` killed with its refresh leaves them behind, and the next one would refuse to
    run ("is busy, it is being blocked by"). Entries of live processes stay. The dead PIDs."""
    path, locks, pids = _stage_locks(repo)
    dead = {pid for pid in pids if not _holds_dvc(pid)}
    if dead:
        read = {p: [i for i in infos if int(i.get("pid", 0)) not in dead] for p, infos in locks.get("read", {}).items()}
        _write_json(path, {"read": {p: infos for p, infos in read.items() if infos},
                           "write": {p: i for p, i in locks.get("write", {}).items() if int(i.get("pid", 0)) not in dead}})
    return sorted(dead)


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
    p = Plan(found=len(found))
    incoming = {}
    for key, (dataset, folder, rid, digest) in sorted(found.items()):
        if manifest.get(key) == digest:
            continue
        (p.changed if key in manifest else p.new).append(key)
        incoming[key] = (dataset, folder, rid, digest)
    if prune:
        p.removed = sorted(set(manifest) - set(found))
    return p, incoming


def _signature(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_size, st.st_mtime_ns


def stage(raw: Path, incoming: dict, p: Plan) -> dict:
    """Copy each incoming triplet into the staging folder and hash the copy; key -> (dataset,
    staged folder, id, digest of the copy). A triplet whose source changed while it was copied,
    or since it was hashed, is left out (in `p.unsettled`) for the next refresh to take."""
    staged = {}
    for key, (dataset, folder, rid, digest) in sorted(incoming.items()):
        if digest.startswith("unreadable"):
            staged[key] = incoming[key]  # validate() refuses it with the reason
            continue
        dest = raw / STAGING / dataset
        dest.mkdir(parents=True, exist_ok=True)
        sources = triplet_paths(folder, rid)
        try:
            before = [_signature(src) for src in sources]
            for src in sources:
                tmp = dest / f".{src.name}.tmp"
                shutil.copyfile(src, tmp)
                os.replace(tmp, dest / src.name)
                checkpoint("mid-copy")
            settled = [_signature(src) for src in sources] == before and hash_triplet(dest, rid) == digest
        except OSError:  # vanished or unreadable mid-copy: it is still being worked on
            settled = False
        if not settled:
            p.unsettled.append(key)
            for src in sources:
                (dest / src.name).unlink(missing_ok=True)
            continue
        staged[key] = (dataset, dest, rid, digest)
    for key in p.unsettled:
        for lst in (p.new, p.changed):
            if key in lst:
                lst.remove(key)
    return staged


def validate(staged: dict, p: Plan, quarantine: Path) -> dict:
    """Read every staged recording; the bad ones go to quarantine with a report, the rest stay."""
    good = {}
    for key, (dataset, folder, rid, digest) in staged.items():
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
    """Journal, rename the staged files, manifest: each step survives a kill and the next refresh
    finishes it."""
    renames = [(str((folder / src.name).relative_to(raw)), str((raw / dataset / src.name).relative_to(raw)))
               for key, (dataset, folder, rid, _) in sorted(good.items()) for src in triplet_paths(folder, rid)]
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

"""`natproj refresh`: what a cron entry or a systemd timer runs to take in new recordings."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from natproj_core.common.errors import InputError
from natproj_core.common.faults import checkpoint
from natproj_core.data.refresh import (
    RefreshLocked,
    clear_stale_dvc_locks,
    commit,
    plan,
    read_manifest,
    refresh_lock,
    roll_forward,
    running_dvc,
    stage,
    validate,
)
from pipelines import layout
from pipelines.params.base import Params

EXIT_REFUSED = 2  # something was quarantined; the rest went in
EXIT_BUSY = 75  # EX_TEMPFAIL: another refresh, or a dvc repro, is running; try again later


def _repro() -> tuple[bool, list[str], str]:
    clear_stale_dvc_locks(Path("."))
    out = subprocess.run([sys.executable, "-m", "dvc", "repro"], capture_output=True, text=True)
    log = out.stdout + out.stderr
    return out.returncode == 0, re.findall(r"Running stage '([^']+)'", log), log


def refresh(params: Params, source: Path, prune: bool = False, repro: bool = True, prune_all: bool = False) -> int:
    raw = params.raw_dir
    if raw.resolve() == layout.RAW.resolve():
        raise InputError(f"ingest.raw_dir is {raw}, the simulated default data that the simulate stage owns; "
                         "point it at a folder of your own (for example raw/) before refreshing into it")
    if not source.is_dir():
        raise FileNotFoundError(f"{source}: the refresh source is not a folder")
    raw.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    pending = layout.REFRESH / "pending"  # set while the pipeline has not caught up with the raw data
    with refresh_lock(layout.REFRESH / "lock"):
        checkpoint("refresh-locked")
        running = running_dvc(Path("."))
        if running:  # new data must not go in under a running pipeline
            raise RefreshLocked(f"a dvc repro is running (PID {', '.join(map(str, running))}); nothing was changed")
        recovered = roll_forward(raw)
        p, incoming = plan(source, raw, prune)
        if not p.found:  # an unmounted share looks like this: never prune on it
            raise InputError(f"{source}: no recordings (NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv) "
                             "in the refresh source; nothing was changed")
        manifest = read_manifest(raw)
        if manifest and set(p.removed) == set(manifest) and not prune_all:
            raise InputError(f"{source}: --prune would remove every recording in {raw} ({len(manifest)}); "
                             "nothing was changed (pass --prune-all to confirm)")
        good = validate(stage(raw, incoming, p), p, layout.REFRESH / "quarantine")
        if good or p.removed:
            pending.touch()
            commit(raw, good, p.removed)
        ran, ok, repro_log = [], True, ""
        if repro and (pending.exists() or recovered):
            ok, ran, repro_log = _repro()
            if ok:
                pending.unlink(missing_ok=True)
        entry = {
            "at": datetime.now(timezone.utc).isoformat(timespec="seconds"), "source": str(source),
            "new": p.new, "changed": p.changed, "removed": p.removed, "refused": p.refused,
            "unsettled": p.unsettled,
            "recovered_interrupted_commit": recovered, "stages_run": ran, "repro_ok": ok,
            "seconds": round(time.perf_counter() - start, 2),
        }
        with open(layout.REFRESH / "log.jsonl", "a") as fh:
            fh.write(json.dumps(entry) + "\n")
    if not (good or p.removed or p.refused or ran):
        print(f"refresh: nothing new in {source}")
    else:
        print(f"refresh: {len(p.new)} new, {len(p.changed)} changed, {len(p.removed)} removed, "
              f"{len(p.refused)} refused; stages run: {', '.join(ran) or 'none'}")
    for key, problem in p.refused.items():
        print(f"refresh: refused {key}: {problem}", file=sys.stderr)
    for key in p.unsettled:
        print(f"refresh: {key} changed while it was read (still being written?); left for the next refresh",
              file=sys.stderr)
    if not ok and running_dvc(Path(".")):  # a dvc repro started beside ours
        print("refresh: the new data is in, but another dvc repro is running; the next refresh runs the pipeline",
              file=sys.stderr)
        return EXIT_BUSY
    if not ok:
        print("refresh: dvc repro failed; the next refresh runs it again\n" + repro_log[-2000:], file=sys.stderr)
        return 1
    return EXIT_REFUSED if p.refused else 0

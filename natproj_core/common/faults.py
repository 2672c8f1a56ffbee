"""Test hooks at named points of a process. NATPROJ_REFRESH_KILL_AT=<name> kills the process
itself there, as a power cut, the OOM killer or systemd's timeout would, and
NATPROJ_REFRESH_KILL_GROUP_AT=<name> its whole process group (a refresh with its `dvc repro` and
the stage). NATPROJ_HOLD_AT=<name> holds it there while the file NATPROJ_HOLD_FILE exists, after
creating <that file>.reached: a test can then run something else beside it. Unset, a checkpoint
costs three environment lookups."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

HOLD_LIMIT = 300.0  # s; a hold never outlives a forgotten test


def checkpoint(name: str) -> None:
    if os.environ.get("NATPROJ_REFRESH_KILL_AT") == name:
        os.kill(os.getpid(), signal.SIGKILL)
    if os.environ.get("NATPROJ_REFRESH_KILL_GROUP_AT") == name:
        os.killpg(os.getpgid(0), signal.SIGKILL)
    if os.environ.get("NATPROJ_HOLD_AT") == name:
        hold = Path(os.environ["NATPROJ_HOLD_FILE"])
        Path(f"{hold}.reached").touch()
        deadline = time.monotonic() + HOLD_LIMIT
        while hold.exists() and time.monotonic() < deadline:
            time.sleep(0.05)

"""Test hooks that kill a process at a named point, as a power cut, the OOM killer or systemd's
timeout would: NATPROJ_REFRESH_KILL_AT=<name> kills the process itself,
NATPROJ_REFRESH_KILL_GROUP_AT=<name> its whole process group (a refresh with its `dvc repro` and
the stage). Unset, a checkpoint costs one environment lookup."""

from __future__ import annotations

import os
import signal


def checkpoint(name: str) -> None:
    if os.environ.get("NATPROJ_REFRESH_KILL_AT") == name:
        os.kill(os.getpid(), signal.SIGKILL)
    if os.environ.get("NATPROJ_REFRESH_KILL_GROUP_AT") == name:
        os.killpg(os.getpgid(0), signal.SIGKILL)

"""Progress of long stages: a live line on a terminal, one closing line in logs and CI."""

from __future__ import annotations

import os
import sys
import time


class Progress:
    def __init__(self, stage: str, total: int, stream=None):
        self.stage, self.total, self.done_count = stage, total, 0
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty() and not os.environ.get("CI")
        self.start = time.perf_counter()

    def step(self, detail: str = "") -> None:
        self.done_count += 1
        if self.live:
            elapsed = time.perf_counter() - self.start
            line = f"{self.stage}: {self.done_count}/{self.total} in {elapsed:.1f} s  {detail}"
            self.stream.write("\r\033[K" + line[:160])
            self.stream.flush()

    def done(self) -> None:
        if self.live:
            self.stream.write("\n")
        elapsed = time.perf_counter() - self.start
        print(f"{self.stage}: {self.done_count}/{self.total} done in {elapsed:.1f} s", file=self.stream)

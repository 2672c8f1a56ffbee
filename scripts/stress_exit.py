"""Run natproj's entry points many times and count abnormal exits (not part of CI).

    python scripts/stress_exit.py [--runs 100] [--only slice project-file ...]

Run it from the repository root after `dvc repro` (the stages read the pipeline's data and
rewrite their own outputs with the same content). An exit is abnormal when the process dies of
a signal or returns a status other than the one expected (0; 3 is never expected here). Prints
one line per entry point and a summary, and exits 1 if any run was abnormal.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from pipelines.cli import STAGES


def _project_files(work: Path) -> list[str]:
    """A one-set half-space file and a reference from the pipeline's own outputs."""
    hs = pd.read_parquet("data/natset/halfspaces")
    hs = hs[(hs["experiment"] == "roundabout") & (hs["method"] == "kmeans5")]
    hs.drop(columns=["experiment", "method"]).to_parquet(work / "h.parquet")
    traj = pd.read_parquet("data/trajectories")
    one = traj[traj["experiment"] == "roundabout"].groupby(["recording_id", "track_id"]).head(150)
    first = one.groupby(["recording_id", "track_id"]).ngroup() == 0
    ref = one[first].sort_values("step")[["step", "x", "vx", "y", "vy"]].reset_index(drop=True)
    ref["step"] = range(len(ref))
    ref["y"] += 1.0  # beside the human, so that the projection has work to do
    ref.to_parquet(work / "r.parquet")
    return ["natproj", "project", "--halfspaces", str(work / "h.parquet"), "--reference", str(work / "r.parquet"),
            "--out", str(work / "out.parquet"), "--frame-skip", "4", "--time-limit", "60"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--only", nargs="*", help=f"entry points: {' '.join(STAGES)} project-file")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="natproj-stress-"))
    commands = {f"stage {s}": ["natproj", "stage", s] for s in STAGES}
    commands["project-file"] = _project_files(work)
    wanted = set(a.only) if a.only else None
    abnormal = 0
    for name, cmd in commands.items():
        if wanted and name.removeprefix("stage ") not in wanted:
            continue
        codes: collections.Counter = collections.Counter()
        start = time.perf_counter()
        for _ in range(a.runs):
            out = subprocess.run(cmd, capture_output=True, text=True)
            codes[out.returncode] += 1
            if out.returncode != 0:
                print(f"  {name}: exit {out.returncode}\n{out.stderr[-2000:]}", file=sys.stderr)
        bad = sum(n for code, n in codes.items() if code != 0)
        abnormal += bad
        print(f"{name}: {a.runs} runs, {bad} abnormal, exit codes {dict(codes)}, "
              f"{(time.perf_counter() - start) / a.runs:.1f} s per run", flush=True)
    print(f"total abnormal exits: {abnormal}")
    return 1 if abnormal else 0


if __name__ == "__main__":
    sys.exit(main())

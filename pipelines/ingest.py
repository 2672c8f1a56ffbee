"""Stage `ingest`: raw inD/rounD triplets -> one validated tracks table, partitioned by recording."""

from __future__ import annotations

from pathlib import Path

import schemas
from natproj_core.ingest import ingest
from natproj_core.tableio import write_table
from pipelines import layout
from pipelines.config import Params


def ingest_to(raw: Path, out: Path, dataset: str | None = None) -> int:
    tracks = ingest(raw, dataset)  # validates everything before anything is written
    write_table(tracks, out, schemas.TRACKS, partition_cols=["dataset", "recording_id"])
    return len(tracks)


def run(params: Params) -> None:
    n = ingest_to(params.raw_dir, layout.TRACKS)
    print(f"ingest: {n} rows from {params.raw_dir} -> {layout.TRACKS}")

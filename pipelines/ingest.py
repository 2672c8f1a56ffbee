"""Stage `ingest`: raw inD/rounD triplets -> one validated tracks table, partitioned by recording."""

from __future__ import annotations

from pathlib import Path

import schemas
from natproj_core.common.faults import checkpoint
from natproj_core.data.ingest import ingest
from natproj_core.data.tableio import check_output, read_table, write_table
from pipelines import layout
from pipelines.logs import lane_lines, stage_log
from pipelines.params import ingest as ingest_section
from pipelines.params import logs
from pipelines.params.base import Document, Params


def ingest_to(raw: Path, out: Path, dataset: str | None = None, force: bool = False) -> int:
    check_output(out, schemas.TRACKS, inputs=(raw,), force=force)
    tracks = ingest(raw, dataset)  # validates everything before anything is written
    checkpoint("ingest-write")
    write_table(tracks, out, schemas.TRACKS, partition_cols=["dataset", "recording_id"])
    return len(tracks)


def load(path: Path) -> Params:
    doc = Document.read(path)
    return Params(doc.path, raw_dir=ingest_section.read(doc), logs=logs.read(doc))


def run(params: Params) -> None:
    n = ingest_to(params.raw_dir, layout.TRACKS)
    print(f"ingest: {n} rows from {params.raw_dir} -> {layout.TRACKS}")
    tracks = read_table(layout.TRACKS, schemas.TRACKS)
    for (dataset, rid), rec in tracks.groupby(["dataset", "recording_id"]):
        loc = int(rec["location_id"].iloc[0])
        with stage_log(params, "ingest", f"{dataset}-{rid:02d}", dataset=dataset, recording_id=rid, location_id=loc) as log:
            if (dataset, loc) in params.logs.maps:
                log.log_map(lane_lines(params.logs.maps[(dataset, loc)]))
            log.log_tracks(rec)

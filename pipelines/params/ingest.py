"""Section `ingest`: where the raw recordings are."""

from __future__ import annotations

from pathlib import Path

from pipelines.params.base import Document, ParamsError


def read(doc: Document) -> Path:
    spec = doc.section("ingest")
    if "raw_dir" not in spec:
        raise ParamsError(f"{doc.where('ingest.raw_dir')}: missing")
    return Path(doc.text(spec["raw_dir"], "ingest.raw_dir"))

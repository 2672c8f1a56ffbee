"""Every section of params.yaml, read and checked: for the commands that span the grid (bench,
refresh, closed-loop) and for a whole check of the file."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from pipelines.params import closed_loop, context, grid, ingest, simulate
from pipelines.params.base import Document, Params


def load_params(path: str | Path = "params.yaml") -> Params:
    doc = Document.read(path)
    params = grid.read(doc)
    return replace(params, simulations=simulate.read(doc), raw_dir=ingest.read(doc), context=context.read(doc),
                   closed_loop=closed_loop.read(doc, params.experiments, params.project))

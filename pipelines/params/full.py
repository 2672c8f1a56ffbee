"""Every section of params.yaml, read and checked: for the commands that span the grid (bench,
refresh, closed-loop) and for a whole check of the file."""

from __future__ import annotations

from pathlib import Path

from pipelines.params import closed_loop, experiments, ingest, logs, natset, project, select, simulate
from pipelines.params.base import Document, Params


def load_params(path: str | Path = "params.yaml") -> Params:
    doc = Document.read(path)
    selected = select.read(doc)
    natset_config, exps = natset.read(doc, experiments.read(doc))
    project_config, exps = project.read(doc, exps, selected)
    return Params(doc.path, simulations=simulate.read(doc), raw_dir=ingest.read(doc), select=selected,
                  experiments=exps, natset=natset_config, project=project_config, logs=logs.read(doc),
                  closed_loop=closed_loop.read(doc, exps, project_config))

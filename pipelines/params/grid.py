"""The sections that make the projection grid (select, experiments, natset and project), read
together: what the project stage, the closed loop and the bench read."""

from __future__ import annotations

from pipelines.params import experiments, logs, natset, project, select
from pipelines.params.base import Document, Params


def read(doc: Document) -> Params:
    selected = select.read(doc)
    natset_config, exps = natset.read(doc, experiments.read(doc))
    project_config, exps = project.read(doc, exps, selected)
    return Params(doc.path, select=selected, experiments=exps, natset=natset_config, project=project_config,
                  logs=logs.read(doc))

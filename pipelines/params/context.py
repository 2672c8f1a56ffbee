"""Section `context`: the thresholds of the interaction labels; each key overrides the default
of the field of that name of `ContextRules` (natproj_core/data/context.py), which says what
it means."""

from __future__ import annotations

from dataclasses import fields, replace

from natproj_core.common import checks
from natproj_core.data.context import ContextRules
from pipelines.params.base import Document, keys


def read(doc: Document) -> ContextRules:
    spec = doc.section("context")
    names = [f.name for f in fields(ContextRules)]
    keys(spec, names, doc.where("context"))
    return replace(ContextRules(), **{k: float(doc.number(v, f"context.{k}", checks.POSITIVE)) for k, v in spec.items()})

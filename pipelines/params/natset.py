"""Section `natset`: the clustering seed, the least hull width and each experiment's methods."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from natproj_core.common import checks
from natproj_core.common.errors import InputError
from natproj_core.sets.clustering import make_strategy
from natproj_core.sets.hulls import MIN_WIDTH
from pipelines.params.base import Document, ParamsError, keys
from pipelines.params.experiments import Experiment


@dataclass(frozen=True)
class Method:
    strategy: str
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class NatsetConfig:
    seed: int = 0  # random state of the clustering at every step
    min_width: float = MIN_WIDTH  # m; thinner clusters become rectangles this wide
    # The methods the coverage stage builds again for every recording it leaves out: their
    # whole cost once more per recording, so the quick one unless told.
    coverage_methods: tuple[str, ...] = ("unimodal",)


def read(doc: Document, experiments: Mapping[str, Experiment]) -> tuple[NatsetConfig, dict[str, Experiment]]:
    """The section's figures, and the experiments with their methods."""
    spec = doc.section("natset")
    by_experiment = keys(spec.get("methods") or {}, experiments, doc.where("natset.methods"))
    config = NatsetConfig(doc.number(spec.get("seed", 0), "natset.seed", checks.ANY_INT),
                          doc.number(spec.get("min_width", MIN_WIDTH), "natset.min_width", checks.POSITIVE),
                          _coverage_methods(doc, spec.get("coverage_methods", list(NatsetConfig.coverage_methods)),
                                            by_experiment))
    with_methods = {}
    for name, exp in experiments.items():
        if not by_experiment.get(name):
            raise ParamsError(f"{doc.where(f'natset.methods.{name}')}: every experiment needs its methods")
        methods = keys(by_experiment[name], by_experiment[name], doc.where(f"natset.methods.{name}"))
        with_methods[name] = replace(exp, methods={str(m): _method(doc, f"natset.methods.{name}.{m}", s)
                                                   for m, s in methods.items()})
    return config, with_methods


def _coverage_methods(doc: Document, names, by_experiment: Mapping[str, Any]) -> tuple[str, ...]:
    where = doc.where("natset.coverage_methods")
    if not isinstance(names, list):
        raise ParamsError(f"{where}: a list of method names is needed, got {names!r}")
    known = {str(m) for methods in by_experiment.values() for m in (methods or {})}
    unknown = [n for n in names if str(n) not in known]
    if unknown:
        raise ParamsError(f"{where}: no experiment has a method {unknown[0]!r} (natset.methods has: {', '.join(sorted(known))})")
    return tuple(map(str, names))


def _method(doc: Document, key: str, spec) -> Method:
    spec = keys(spec, spec, doc.where(key))
    options = {k: v for k, v in spec.items() if k != "strategy"}
    try:
        make_strategy(spec.get("strategy"), **options)  # checks the strategy's options by value
    except InputError as exc:
        raise ParamsError(f"{doc.where(key)}: {exc}") from None
    return Method(spec["strategy"], options)

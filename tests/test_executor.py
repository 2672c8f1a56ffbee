"""The grid's solves give the same results on a local process pool and on a Dask cluster."""

from __future__ import annotations

import distributed

from natproj_core.executor import make_executor
from natproj_core.grid import Cell, solve_cell
from tests.test_projection import random_problem


def _cells():
    return [Cell("toy", "boxes", fs, f"r{seed}", random_problem(seed, n_steps=8, frame_skip=fs))
            for seed in range(4) for fs in (1, 2)]


def _table(executor):
    return [(c.key, r.status, round(r.objective, 9), tuple(sorted(r.hulls.items())))
            for c, r in executor.map(solve_cell, _cells())]


def test_dask_cluster_gives_the_process_pool_results(monkeypatch):
    monkeypatch.delenv("NATPROJ_DASK_SCHEDULER", raising=False)
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    with make_executor(max_workers=2) as pool:
        local = _table(pool)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        monkeypatch.setenv("NATPROJ_DASK_SCHEDULER", cluster.scheduler_address)
        with make_executor() as dask_pool:
            assert type(dask_pool).__module__.startswith("distributed")
            remote = _table(dask_pool)
    assert remote == local
    assert all(status == "optimal" for _, status, _, _ in local)

"""The grid's solves give the same results on a local process pool and on a Dask cluster; a
stage's own pool reports a failure at once and stops the rest."""

from __future__ import annotations

import time

import distributed
import pytest

from natproj_core.common.executor import LocalPool, in_order, make_executor
from natproj_core.projection.grid import Cell, solve_cell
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
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster:
        monkeypatch.setenv("NATPROJ_DASK_SCHEDULER", cluster.scheduler_address)
        with make_executor() as dask_pool:
            assert type(dask_pool).__module__.startswith("distributed")
            remote = _table(dask_pool)
    assert remote == local
    assert all(status == "optimal" for _, status, _, _ in local)


def test_grid_on_a_dask_cluster_gives_the_same_results_table(project, tmp_path, monkeypatch):
    """The project stage of the scratch pipeline, re-run on a LocalCluster, against its process-pool run."""
    import shutil

    import pandas as pd
    import yaml

    import schemas
    from natproj_core.data.tableio import read_table
    from pipelines import layout
    from pipelines.cli import main

    work = tmp_path / "dask"
    for name in ("natset", "trajectories"):
        shutil.copytree(project / "data" / name, work / "data" / name)
    shutil.copytree(project / "maps", work / "maps")
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["project"]["grid"]["roundabout"]["frame_skips"] = [8]  # a part of the grid is enough to compare
    params["logs"]["enabled"] = False
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(work)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster:
        monkeypatch.setenv("NATPROJ_DASK_SCHEDULER", cluster.scheduler_address)
        assert main(["stage", "project"]) == 0
    cols = ["experiment", "method", "frame_skip", "reference", "rules", "status", "objective", "nodes"]

    def table(root):
        t = read_table(root / layout.SOLVES, schemas.SOLVES)
        t = t[(t["experiment"] != "roundabout") | (t["frame_skip"] == 8)]
        return t[cols].sort_values(cols[:5]).reset_index(drop=True)

    assert len(table(work)) == (4 + 2 + 12) * 2  # curved road, intersection, stop sign, roundabout; rules none and road
    pd.testing.assert_frame_equal(table(work), table(project))


def _slow(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def _fail(message: str) -> None:
    raise ValueError(message)


def test_in_order_yields_in_the_given_order():
    with LocalPool(max_workers=2) as pool:  # two workers, so that the second job finishes first
        assert list(in_order([pool.submit(_slow, s) for s in (0.3, 0.0, 0.1)])) == [0.3, 0.0, 0.1]


def test_a_later_failure_is_raised_before_an_earlier_job_ends_and_the_running_jobs_are_stopped():
    start = time.monotonic()
    with LocalPool(max_workers=2) as pool:  # two workers, so that the failing job starts
        futures = [pool.submit(_slow, 120.0), pool.submit(_fail, "the second job"), pool.submit(_slow, 120.0)]
        with pytest.raises(ValueError, match="the second job"):
            next(in_order(futures))
        pool.terminate_workers()
    # Left to run, the first job alone would hold the pool for two minutes.
    assert time.monotonic() - start < 60.0
    assert futures[2].cancelled() or futures[2].exception(timeout=30) is not None

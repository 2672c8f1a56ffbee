"""Where independent solves run: a local process pool, or a Dask cluster when one is named.

The address comes from the environment (never from params, so it cannot change DVC hashes):
NATPROJ_DASK_SCHEDULER, else Dask's own DASK_SCHEDULER_ADDRESS.
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Iterator


def scheduler_address() -> str | None:
    return os.environ.get("NATPROJ_DASK_SCHEDULER") or os.environ.get("DASK_SCHEDULER_ADDRESS") or None


def local_pool(jobs: int) -> ProcessPoolExecutor:
    """A process pool for `jobs` independent pieces of a stage's own work (never Dask's): one
    worker per core, no more than there are jobs. Submit every job before the stage starts its
    logs, so the workers are forked from a process without the logger's threads."""
    return ProcessPoolExecutor(max_workers=max(1, min(jobs, os.cpu_count() or 1)))


@contextmanager
def make_executor(max_workers: int | None = None) -> Iterator[Executor]:
    address = scheduler_address()
    if address:
        from distributed import Client

        with Client(address) as client:
            yield client.get_executor()
        return
    with ProcessPoolExecutor(max_workers=max_workers or os.cpu_count() or 1) as pool:
        yield pool

"""Where independent solves run: a local process pool, or a Dask cluster when one is named.

The address comes from the environment (never from params, so it cannot change DVC hashes):
NATPROJ_DASK_SCHEDULER, else Dask's own DASK_SCHEDULER_ADDRESS.
"""

from __future__ import annotations

import os
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Iterator, TypeVar

T = TypeVar("T")


def scheduler_address() -> str | None:
    return os.environ.get("NATPROJ_DASK_SCHEDULER") or os.environ.get("DASK_SCHEDULER_ADDRESS") or None


class LocalPool(ProcessPoolExecutor):
    """A process pool whose running jobs can be stopped, for a stage that has already failed."""

    def terminate_workers(self) -> None:
        """Cancel the jobs not started and kill the running ones (Python 3.14 has this method;
        3.11's shutdown lets the jobs already handed to a worker run to their end)."""
        running = list((self._processes or {}).values())  # shutdown lets go of them
        calls = self._call_queue
        self.shutdown(wait=False, cancel_futures=True)
        for process in running:
            process.terminate()
        # A job being written to the workers' pipe when they died blocks its feeder thread for
        # good (nobody reads the pipe again), and exit would wait for that thread
        # (python/cpython#94777): it no longer does.
        if calls is not None:
            calls.cancel_join_thread()


def local_pool(jobs: int) -> LocalPool:
    """A process pool for `jobs` independent pieces of a stage's own work (never Dask's): one
    worker per core, no more than there are jobs. Submit every job before the stage starts its
    logs, so the workers are forked from a process without the logger's threads."""
    return LocalPool(max_workers=max(1, min(jobs, os.cpu_count() or 1)))


def in_order(futures: list[Future[T]]) -> Iterator[T]:
    """The futures' results in their given order, while the first failure among all of them is
    raised as soon as it happens, not when its turn comes."""
    pending = set(futures)
    for future in futures:
        while not future.done():
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for finished in done:
                if finished.exception() is not None:
                    raise finished.exception()
        yield future.result()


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

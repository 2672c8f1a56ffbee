"""One call for every formulation, with solver crashes contained in a child process.

SCIP 10 can abort the whole process on larger MIQPs (heap corruption in METIS, reached through
the NLP heuristic mpec -> Ipopt -> MUMPS; scipopt/scip#211). A solve that kills its process
comes back as status "error" with the signal named, instead of taking the caller down.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
from typing import Callable

from natproj_core.baseline import solve_paper
from natproj_core.engine import solve_engine
from natproj_core.projection import ProjectionProblem, ProjectionResult
from natproj_core.scip_host import solve_scip

FORMULATIONS: dict[str, Callable[..., ProjectionResult]] = {"scip": solve_scip, "engine": solve_engine, "paper": solve_paper}


def project(
    problem: ProjectionProblem,
    formulation: str = "engine",
    time_limit: float = 60.0,
    gap: float = 1e-4,
    isolate: bool | None = None,
) -> ProjectionResult:
    """Solve the projection; `isolate` (default: for the SCIP baseline) runs it in a child process."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown formulation {formulation!r} (known: {', '.join(FORMULATIONS)})")
    if isolate is None:
        isolate = formulation == "paper"
    solver = FORMULATIONS[formulation]
    if not isolate:
        return solver(problem, time_limit=time_limit, gap=gap)
    return run_isolated(solver, problem, time_limit, gap, formulation)


def run_isolated(solver: Callable, problem: ProjectionProblem, time_limit: float, gap: float, formulation: str) -> ProjectionResult:
    start = time.perf_counter()
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, solver, problem, time_limit, gap), daemon=True)
    proc.start()
    child.close()
    # A hung solver is stopped well after its own time limit.
    result = None
    try:
        if parent.poll(time_limit + 60.0):
            result = parent.recv()
    except EOFError:  # the child died before it could send anything
        pass
    proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if isinstance(result, ProjectionResult):
        return result
    if isinstance(result, BaseException):
        message = f"the solver raised {type(result).__name__}: {result}"
    elif proc.exitcode is not None and proc.exitcode < 0:
        message = f"the solver process died with {signal.Signals(-proc.exitcode).name}"
    else:
        message = f"the solver process ended without a result (exit code {proc.exitcode})"
    return ProjectionResult("error", float("nan"), float("-inf"), float("inf"), time.perf_counter() - start, 0,
                            None, None, formulation=formulation, message=message)


def _child(conn, solver, problem, time_limit, gap):
    try:
        conn.send(solver(problem, time_limit=time_limit, gap=gap))
    except Exception as exc:  # reported to the parent, which turns it into status "error"
        conn.send(exc)
    finally:
        conn.close()

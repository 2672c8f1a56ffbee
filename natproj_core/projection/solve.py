"""One call for every formulation, with SCIP's crashes contained in a child process.

SCIP 10 can abort the whole process on larger MIQPs (heap corruption in METIS, reached through
the NLP heuristic mpec -> Ipopt -> MUMPS; scipopt/scip#211). A solve that kills its process
comes back as status "error" with the signal named, instead of taking the caller down.

The SCIP formulations run in one long-lived child process per caller process (`SolverProcess`),
which solves one problem after the other: starting a Python process with SCIP loaded takes
longer than most projections. A child that dies is replaced by a new one for the next solve.
"""

from __future__ import annotations

import atexit
import gc
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Callable

from natproj_core.projection import defaults
from natproj_core.projection.banded import GAP_TOL as BANDED_GAP_TOL
from natproj_core.projection.baseline import solve_paper
from natproj_core.projection.engine import rules_conflict, solve_engine
from natproj_core.projection.formulation import Formulation, formulation
from natproj_core.projection.problem import ProjectionProblem, ProjectionResult
from natproj_core.projection.scip_host import solve_scip
from natproj_core.projection.status import Status
from natproj_core.projection.stops import STOP_MESSAGE, solve_with_stop

SOLVERS: dict[Formulation, Callable[..., ProjectionResult]] = {
    Formulation.SCIP: solve_scip, Formulation.ENGINE: solve_engine, Formulation.PAPER: solve_paper,
}
ISOLATED = frozenset({Formulation.SCIP, Formulation.PAPER})  # what runs SCIP's native code
CERTIFIABLE_GAP = 10 * BANDED_GAP_TOL  # a leaf closes at its QP's relative tolerance; a little slack on top
HANG_MARGIN = 60.0  # s past its own time limit after which a silent solver process is killed


def project(
    problem: ProjectionProblem,
    formulation_name: str | Formulation = defaults.FORMULATION,
    time_limit: float = defaults.TIME_LIMIT,
    gap: float = defaults.GAP,
    isolate: bool | None = None,
) -> ProjectionResult:
    """Solve the projection; `isolate` (default: for the formulations that run SCIP) solves it in
    this process's solver child process."""
    form = formulation(formulation_name)
    if isolate is None:
        isolate = form in ISOLATED
    solve = _Solve(SOLVERS[form], form, isolate)
    if problem.rules.stop is not None and form is Formulation.SCIP:
        # The stop rule's windows by the engine's own search here; SCIP solves the alternative
        # the best of them keeps, so its model holds that alternative's rows (docs/rules.md).
        explore = _Solve(solve_engine, Formulation.ENGINE, False)
        result = solve_with_stop(problem, explore, time_limit, gap, form.value, final=solve)
        result.stats["windows_by"] = explore.form.value
    elif problem.rules.stop is not None:
        result = solve_with_stop(problem, solve, time_limit, gap, form.value)
    else:
        result = solve(problem, time_limit=time_limit, gap=gap)
    if result.status is Status.INFEASIBLE and problem.rules and not result.message.startswith(STOP_MESSAGE):
        why = rules_conflict(problem)
        if why:
            result.message = f"{why}; {result.message}".rstrip("; ")
    return _certified(result, gap)


@dataclass(frozen=True)
class _Solve:
    """One formulation's solve, in this process or in the solver process."""

    solver: Callable[..., ProjectionResult]
    form: Formulation
    isolate: bool
    # The engine's relaxed regions of the set's steps, shared by the solves of one projection
    # (the stop rule's windows search the same set again and again).
    regions: dict = field(default_factory=dict, compare=False)

    def __call__(self, problem: ProjectionProblem, time_limit: float, gap: float,
                 cutoff: float = float("inf"), node_limit: int | None = None) -> ProjectionResult:
        """`cutoff`: an objective the caller has a trajectory for; the engine prunes by it.
        `node_limit`: the engine's node budget. The other formulations solve as asked, to the
        time limit."""
        if self.isolate:
            return run_isolated(self.solver, problem, time_limit, gap, self.form.value)
        if self.form is Formulation.ENGINE:
            return self.solver(problem, time_limit=time_limit, gap=gap, regions=self.regions, cutoff=cutoff,
                               node_limit=node_limit)
        return self.solver(problem, time_limit=time_limit, gap=gap)


def _certified(result: ProjectionResult, gap: float) -> ProjectionResult:
    """`optimal` means the certified gap is within the one asked for (or within CERTIFIABLE_GAP,
    the finest the node QPs' tolerance certifies, when less was asked): a solver that says
    optimal while the bound it hands back certifies less is reported as an error, not a result:
    its trajectory is dropped, so no caller can take it for a certified one."""
    if result.status is Status.OPTIMAL and not result.gap <= max(gap, CERTIFIABLE_GAP) * (1 + 1e-6):
        result.message = (f"the solver reported optimal, but its bound certifies a gap of {result.gap:.3g} "
                          f"(asked for {gap:g}); {result.message}").rstrip("; ")
        result.status = Status.ERROR
        result.states = result.controls = None
        result.hulls, result.objective, result.gap = {}, float("nan"), float("inf")
    return result


class SolverProcess:
    """A child Python process that runs solves sent to it, one at a time, until it is closed.

    A plain subprocess talking over two pipes, not a multiprocessing child, so that it also works
    from daemonic processes (Dask's workers); it exits on its own when the pipes close."""

    def __init__(self):
        self._proc: subprocess.Popen | None = None
        self._jobs = self._results = None

    def solve(self, solver: Callable, problem: ProjectionProblem, time_limit: float, gap: float,
              formulation: str) -> ProjectionResult:
        start = time.perf_counter()
        if self._proc is None or self._proc.poll() is not None:
            self._start()
        result = None
        try:
            self._jobs.send((solver, problem, time_limit, gap))
            if self._results.poll(time_limit + HANG_MARGIN):
                result = self._results.recv()
        except (EOFError, OSError):  # the child died mid-solve
            pass
        if isinstance(result, ProjectionResult):
            return result
        message = f"the solver raised {result}" if isinstance(result, BaseException) else self._bury()
        return ProjectionResult(Status.ERROR, float("nan"), float("-inf"), float("inf"), time.perf_counter() - start, 0,
                                None, None, formulation=formulation, message=message)

    def forget(self) -> None:
        """In a forked child: the solver process is the parent's, not ours to use or stop."""
        self._proc = self._jobs = self._results = None

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            try:
                self._jobs.send(None)
                self._proc.wait(5.0)
            except (OSError, subprocess.TimeoutExpired):
                pass
        self._bury()

    def _start(self) -> None:
        job_r, job_w = os.pipe()
        result_r, result_w = os.pipe()
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from natproj_core.projection.solve import serve; serve(*map(int, sys.argv[1:]))",
             str(job_r), str(result_w)],
            pass_fds=(job_r, result_w), stdin=subprocess.DEVNULL)
        os.close(job_r)
        os.close(result_w)
        self._jobs, self._results = Connection(job_w, readable=False), Connection(result_r, writable=False)
        self._jobs.send(sys.path)  # so that the child imports what this process imports

    def _bury(self) -> str:
        """Stop the child (if it still runs), close the pipes, and say how it ended."""
        proc, self._proc = self._proc, None
        for conn in (self._jobs, self._results):
            if conn is not None:
                conn.close()
        self._jobs = self._results = None
        if proc is None:
            return "no solver process"
        try:
            proc.wait(1.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return "the solver process hung past its time limit and was killed"
        if proc.returncode < 0:
            return f"the solver process died with {signal.Signals(-proc.returncode).name}"
        return f"the solver process ended without a result (exit code {proc.returncode})"


_PROCESS = SolverProcess()
atexit.register(_PROCESS.close)
os.register_at_fork(after_in_child=_PROCESS.forget)


def run_isolated(solver: Callable, problem: ProjectionProblem, time_limit: float, gap: float, formulation: str) -> ProjectionResult:
    return _PROCESS.solve(solver, problem, time_limit, gap, formulation)


def serve(job_fd: int, result_fd: int) -> None:
    """The solver process's loop: solve each job sent, send back its result, until told to stop."""
    jobs, results = Connection(job_fd, writable=False), Connection(result_fd, readable=False)
    sys.path[:] = jobs.recv()
    while True:
        try:
            job = jobs.recv()
        except EOFError:  # the parent is gone
            return
        if job is None:
            return
        solver, problem, time_limit, gap = job
        # What lives before the solve is set aside from the garbage collector meanwhile, so the
        # collection after SCIP's solve (scip_host) scans only what the solve made.
        gc.freeze()
        try:
            result = solver(problem, time_limit=time_limit, gap=gap)
        except Exception as exc:  # reported to the parent, which turns it into status "error"
            result = RuntimeError(f"{type(exc).__name__}: {exc}")  # picklable, whatever exc holds
        finally:
            gc.unfreeze()
        results.send(result)

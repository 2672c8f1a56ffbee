"""Formulation `scip`: the paper's MIQP as a SCIP model, solved by SCIP's branch-and-bound with
the engine's machinery (`natproj_core.projection.engine.HullSearch`) plugged into SCIP's tree.

The model is exactly the problem of `natproj_core.projection.problem`: states and controls (with the
control box as bounds, when there is one), the dynamics as equality rows, one binary per (enforced step, hull), exactly one hull per enforced
step, the hull rows switched off by big-M, and the quadratic cost as an epigraph (SCIP's
objectives are linear): minimise c subject to c >= sum ||x_t - x^a_t||^2 + gamma sum ||u_t||^2.

Big-M per row (docs/engine.md): when z_tj = 0 the position y_t lies in some other hull i of
step t (exactly one binary is 1), so the row G_r y <= h_r of hull j is implied by
G_r y <= h_r + M_r with M_r = max(0, max over the other hulls' vertices v of G_r v - h_r): the
least constant that is valid, per row.

SCIP drives the search (node selection, the tree, bounds, limits, the final status); the
problem-specific parts are plugins:

* `HullRelaxator` gives every node its bound: the banded QP's dual bound plus the free bounds
  and the trellis shortest path, for the node's domains (which hulls each step still allows);
  it closes nodes that cannot beat the incumbent and nodes whose relaxation optimum is feasible.
* `HullBranching` branches on the engine's step, one child per allowed hull, each child's lower
  bound and estimate set from the free bounds, the most promising child first.
* `ReducedCostFixing` fixes out, in a child, the hulls whose bound from the parent's free
  bounds reaches the cutoff (with the cutoff of the moment, which may have improved since).
* `SequenceHeuristic` hands every incumbent (rounding, fixed-sequence QPs) to SCIP as a complete
  assignment (states, controls, binaries, cost); SCIP checks it against every constraint of the
  model before it accepts it, and the search keeps only what SCIP accepted.

SCIP's LP is off (the relaxator is the node's relaxation), and so are presolving (the plugins
address the original variables), separation and SCIP's own heuristics. The plugins keep each
node's domains themselves, keyed by node number: reading a thousand local bounds per node one
by one would cost more than SCIP's whole node.

A Python exception in a plugin cannot propagate through SCIP: the plugin stores it, interrupts
the solve, and the result is status "error" with the exception's message.
"""

from __future__ import annotations

import gc
import os
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
from pyscipopt import SCIP_HEURTIMING, SCIP_PARAMSETTING, SCIP_PROPTIMING, SCIP_RESULT, Branchrule, Heur, Model, Prop
from pyscipopt.scip import Relax

from natproj_core.projection import defaults
from natproj_core.projection.engine import HullSearch, NodeEval, NodeKind, _Parent
from natproj_core.projection.problem import (
    GAP_FLOOR,
    ProjectionProblem,
    ProjectionResult,
    QPSolution,
    chosen_hulls,
    relative_gap,
)
from natproj_core.projection.status import Status

FORMULATION = "scip"
# SCIP's settings, chosen by measurement (docs/engine.md): the plugins do the work SCIP's LP,
# cuts, presolve and heuristics would do, and do it faster for this problem.
SETTINGS = {
    "lp/solvefreq": -1,
    "parallel/maxnthreads": 1,
    "conflict/enable": False,
    "misc/usesymmetry": 0,
    # SCIP's bound propagation through the dynamics rows and the cost's epigraph (9 of every 10
    # seconds of SCIP's own time when on) cannot move a hull binary: the fixing plugin does that.
    "constraints/linear/propfreq": -1,
    "constraints/nonlinear/propfreq": -1,
    "propagating/maxrounds": 1,
    # The engine's order: best bound first, plunging depth first into the most promising child
    # for as long as there is one (SCIP's automatic plunge limit stops after a few levels and
    # finds good incumbents much later: 1.5x the nodes on the hardest cell).
    "nodeselection/bfs/stdpriority": 1_000_000,
    "nodeselection/bfs/minplungedepth": 1_000_000,
    "nodeselection/bfs/maxplungedepth": 1_000_000,
    "nodeselection/bfs/maxplungequot": 1e20,
    "display/verblevel": 0,
}


def _num(v: float) -> str:
    """A number for the LP file, exactly (17 significant digits round-trip a double)."""
    return f"{v:.17g}"


class Plugin(Enum):
    """The plugins, named as SCIP lists them; also the keys of the time spent in each."""

    RELAXATOR = "hullbound"
    BRANCHING = "hullbranch"
    PROPAGATOR = "hullfixing"
    HEURISTIC = "hullsequence"


@dataclass
class NodeRecord:
    """What the plugins know about one SCIP node: its domains and what it inherits."""

    mask: np.ndarray  # allowed hulls (flat, in HullSearch order)
    parent: _Parent | None = None  # warm start
    estimate: float = -np.inf  # inherited bound
    pending: np.ndarray | None = None  # flat hulls to fix out in SCIP's domains at this node
    inherited: np.ndarray | None = None  # the parent's child bounds (per flat hull), for fixing
    propagated: bool = False
    evaluation: NodeEval | None = None


class ScipModel:
    """The paper's problem as a SCIP model. It is written in CPLEX LP format and read by SCIP's
    own reader: one C parse instead of thousands of Python-level constraint calls. Coefficients
    carry their sign ("+0.5 x"), which the reader takes as one term, in 17 significant digits."""

    def __init__(self, problem: ProjectionProblem, search: HullSearch | None):
        self.problem = problem
        N, ref = problem.n_steps, problem.reference
        self.model = Model()
        self.model.hideOutput()
        lines = ["Minimize", " obj: cost", "Subject To"]
        lines += self._dynamics()
        lines += self._rule_rows()
        self.n_hulls = 0
        if search is not None:
            lines += self._hull_rows(search)
        lines += self._epigraph()
        lines.append("Bounds")
        lines += [f" x0_{i} = {_num(ref[0, i])}" for i in range(4)]
        lines += [f" x{t}_{i} free" for t in range(1, N + 1) for i in range(4)]
        box = problem.u_max
        lines += [f" u{t}_{i} free" if box is None else f" {_num(-box)} <= u{t}_{i} <= {_num(box)}"
                  for t in range(N) for i in range(2)]
        lines += [f" c{t} >= 0" for t in range(N + 1)]
        if self.n_hulls:
            lines += ["Binaries", " " + " ".join(f"z{f}" for f in range(self.n_hulls))]
        lines.append("End")
        with tempfile.TemporaryDirectory(prefix="natproj-scip-") as tmp:
            path = os.path.join(tmp, "projection.lp")
            with open(path, "w") as fh:
                fh.write("\n".join(lines) + "\n")
            self.model.readProblem(path)
        # The cost's epigraphs and the rules' rows are checked on every solution SCIP is offered
        # (the model stays exact) but not enforced on the tree's pseudo solutions: the relaxator
        # bounds the cost, and every solution it hands SCIP keeps the rules (the node QPs hold them).
        for cons in self.model.getConss(transformed=False):
            if cons.getConshdlrName() == "nonlinear" or cons.name.startswith("rule"):
                self.model.setEnforced(cons, False)

    def _bind(self, by_name: dict) -> None:
        N = self.problem.n_steps
        self.x = [[by_name[f"x{t}_{i}"] for i in range(4)] for t in range(N + 1)]
        self.u = [[by_name[f"u{t}_{i}"] for i in range(2)] for t in range(N)]
        self.z = [by_name[f"z{f}"] for f in range(self.n_hulls)]
        self.c = [by_name[f"c{t}"] for t in range(N + 1)]
        self.cost = by_name["cost"]

    def _dynamics(self) -> list[str]:
        """x_{t+1} - A x_t - B u_t = 0, row by row, the nonzero coefficients only."""
        A, B, N = self.problem.dynamics.A, self.problem.dynamics.B, self.problem.n_steps
        terms = [[(f"{-A[i, j]:+.17g}", f"x{{t}}_{j}") for j in range(4) if A[i, j]]
                 + [(f"{-B[i, j]:+.17g}", f"u{{t}}_{j}") for j in range(2) if B[i, j]] for i in range(4)]
        rows = [f" d{{t}}_{i}: x{{t1}}_{i} " + " ".join(f"{c} {v}" for c, v in row) + " = 0" for i, row in enumerate(terms)]
        return [row.format(t=t, t1=t + 1) for t in range(N) for row in rows]

    def _rule_rows(self) -> list[str]:
        """The rules themselves, as SCIP checks them: the speed limit as the disc
        vx^2 + vy^2 <= v_max^2 at every state (the node QPs keep the polygon inside it), the stop
        line's rows as they are (linear: behind the line, near it, standing), and so the braking
        rows for the other road users' lines."""
        rules, N = self.problem.rules, self.problem.n_steps
        lines = []
        if rules.speed is not None:
            lines += [f" rule{t}: [ x{t}_1^2 + x{t}_3^2 ] <= {_num(rules.speed.limit(t) ** 2)}"
                      for t in range(N + 1) if np.isfinite(rules.speed.limit(t))]
        for name, rows in (("stop", rules.stop.rows(N, rules.stop_window(N)) if rules.stop is not None else None),
                           ("braking", rules.braking)):
            for i, (t, coef, rhs) in enumerate(zip(rows.step, rows.coefficients, rows.rhs) if rows is not None else ()):
                terms = " ".join(f"{c:+.17g} x{t}_{j}" for j, c in enumerate(coef) if c != 0.0)
                lines.append(f" rule_{name}{i}: {terms} <= {_num(rhs)}")
        return lines

    def _hull_rows(self, search: HullSearch) -> list[str]:
        problem, lines, flat = self.problem, [], 0
        for k, t in enumerate(search.steps):
            hulls = problem.hulls(t)
            names = []
            for j, hull in enumerate(hulls):
                others = [h.vertices for i, h in enumerate(hulls) if i != j]
                big_m = (np.maximum((np.vstack(others) @ hull.G.T - hull.h).max(0), 0.0) if others
                         else np.zeros(len(hull.h)))
                lines += [f" h{flat}_{r}: {g0:+.17g} x{t}_0 {g1:+.17g} x{t}_2 {m:+.17g} z{flat} <= {rhs:.17g}"
                          for r, (g0, g1, m, rhs) in enumerate(zip(hull.G[:, 0], hull.G[:, 1], big_m, hull.h + big_m))]
                names.append(f"z{flat}")
                flat += 1
            lines.append(f" one{k}: " + " + ".join(names) + " = 1")
        self.n_hulls = flat
        return lines

    def _epigraph(self) -> list[str]:
        """cost = sum_t c_t, c_t >= ||x_t - x^a_t||^2 + gamma ||u_t||^2, one small epigraph per step
        (one epigraph over all terms costs SCIP a tenth of a second to set up), each expanded as
        c_t + sum 2 r x - [x^2 + gamma u^2] >= sum r^2."""
        p = self.problem
        ref, N = p.reference, p.n_steps
        lines = [" epi: cost " + " ".join(f"- c{t}" for t in range(N + 1)) + " = 0"]
        gamma = f"{-p.gamma:+.17g}"
        for t in range(N + 1):
            linear = " ".join(f"{2 * ref[t, i]:+.17g} x{t}_{i}" for i in range(4))
            square = " ".join(f"-1 x{t}_{i}^2" for i in range(4))
            if t < N:
                square += f" {gamma} u{t}_0^2 {gamma} u{t}_1^2"
            lines.append(f" epi{t}: c{t} {linear} + [ {square} ] >= {_num((ref[t]**2).sum())}")
        return lines

    def transformed(self) -> None:
        """Bind SCIP's transformed variables (what callbacks see), once the solve started."""
        self._bind({v.name.removeprefix("t_"): v for v in self.model.getVars(transformed=True)})

    def trajectory(self, sol) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        x = np.array([[m.getSolVal(sol, v) for v in row] for row in self.x])
        u = np.array([[m.getSolVal(sol, v) for v in row] for row in self.u]).reshape(-1, 2)
        return x, u


@dataclass
class Host:
    """What the plugins share: the model, the search, the node records and their bookkeeping."""

    problem: ProjectionProblem
    search: HullSearch | None
    scip: ScipModel
    records: dict[int, NodeRecord] = field(default_factory=dict)
    closed: float = np.inf  # least bound of a node closed as solved (the certificate keeps it)
    error: str | None = None
    seconds: dict[Plugin, float] = field(default_factory=lambda: {p: 0.0 for p in Plugin})
    offered: int = 0
    skipped: int = 0  # nodes closed on their inherited bound, before any QP
    accepted: int = 0
    heuristic: SequenceHeuristic | None = None  # the channel of incumbents into SCIP
    ready: bool = False  # the transformed variables are known
    started: bool = False  # the root has its record

    @property
    def model(self) -> Model:
        return self.scip.model

    def guarded(self, plugin: Plugin, fn, fallback: dict) -> dict:
        """Run one callback; an exception ends the solve (status "error") instead of vanishing."""
        if self.error is not None:
            return fallback
        start = time.perf_counter()
        try:
            if not self.ready:
                self.scip.transformed()
                self.ready = True
            return fn()
        except Exception as exc:  # reported as status "error" with this message
            where = traceback.extract_tb(exc.__traceback__)[-1]
            self.error = (f"{plugin.value} raised {type(exc).__name__}: {exc} "
                          f"(at {Path(where.filename).name}:{where.lineno})")
            self.model.interruptSolve()
            return fallback
        finally:
            self.seconds[plugin] += time.perf_counter() - start

    def record(self) -> tuple[int, NodeRecord | None]:
        """The current node's record; None once the node is closed (SCIP may still call in)."""
        node = self.model.getCurrentNode()
        number = node.getNumber()
        if number not in self.records and node.getDepth() == 0 and not self.started:
            self.started = True
            root = self.search.root_mask() if self.search else np.zeros(0, dtype=bool)
            self.records[number] = NodeRecord(root, pending=np.flatnonzero(~root))
        return number, self.records.get(number)


class HullRelaxator(Relax):
    def __init__(self, host: Host):
        self.host = host

    def relaxexec(self):
        return self.host.guarded(Plugin.RELAXATOR, self._exec, {"result": SCIP_RESULT.CUTOFF})

    def _exec(self) -> dict:
        host = self.host
        if host.search is None:  # nothing enforced: one QP solves the problem
            sol = host.problem.qp.solve({})
            host.heuristic.offer(sol, {})
            host.closed = min(host.closed, sol.bound)
            return {"result": SCIP_RESULT.CUTOFF, "lowerbound": sol.bound}
        number, rec = host.record()
        if rec is None:
            return {"result": SCIP_RESULT.CUTOFF, "lowerbound": 1e20}
        if rec.evaluation is not None:  # SCIP may run the relaxation loop twice at one node
            return {"result": SCIP_RESULT.SUCCESS, "lowerbound": rec.evaluation.bound}
        if rec.estimate >= host.search.cutoff():  # an incumbent found since it was created
            del host.records[number]
            host.closed = min(host.closed, rec.estimate)
            host.skipped += 1
            return {"result": SCIP_RESULT.CUTOFF, "lowerbound": rec.estimate}
        ev = host.search.evaluate(rec.mask, rec.parent, rec.estimate)
        rec.evaluation = ev
        host.closed = min(host.closed, ev.dropped)
        if ev.kind is NodeKind.BRANCH:
            return {"result": SCIP_RESULT.SUCCESS, "lowerbound": ev.bound}
        # Infeasible, pruned by its bound, or solved (its incumbent already offered): nothing
        # below this node can beat the incumbent by more than the gap.
        del host.records[number]
        return {"result": SCIP_RESULT.CUTOFF, "lowerbound": min(ev.bound, 1e20)}


class HullBranching(Branchrule):
    def __init__(self, host: Host):
        self.host = host

    def branchexecps(self, allowaddcons):
        return self.host.guarded(Plugin.BRANCHING, self._exec, {"result": SCIP_RESULT.CUTOFF})

    def branchexecext(self, allowaddcons):
        return self.branchexecps(allowaddcons)

    def branchexeclp(self, allowaddcons):
        return self.branchexecps(allowaddcons)

    def _exec(self) -> dict:
        host = self.host
        model, search, z = host.model, host.search, host.scip.z
        number, rec = host.record()
        ev = host.records.pop(number).evaluation if rec is not None else None
        if ev is None or ev.kind is not NodeKind.BRANCH:
            raise RuntimeError(f"node {number} reached branching without a branching decision")
        first = search.first
        step = np.arange(first[ev.step], first[ev.step + 1])
        fixed_here = step[rec.mask[step]]  # the step's hulls still open in SCIP's domains
        outside = np.ones(len(rec.mask), dtype=bool)
        outside[step] = False
        pending = np.flatnonzero(rec.mask & ~ev.tight & outside)
        limit = search.cutoff()
        made = 0
        for i, child in enumerate(ev.children):
            if child.bound >= limit:
                host.closed = min(host.closed, child.bound)
                break
            node = model.createChild(-float(i), child.bound)  # the most promising child is plunged into first
            for f in fixed_here:
                if f != child.hull:
                    model.chgVarUbNode(node, z[f], 0.0)
            model.updateNodeLowerbound(node, child.bound)
            host.records[node.getNumber()] = NodeRecord(child.mask, ev.here, child.bound, pending, ev.child_bounds)
            made += 1
        return {"result": SCIP_RESULT.BRANCHED if made else SCIP_RESULT.CUTOFF}


class ReducedCostFixing(Prop):
    def __init__(self, host: Host):
        self.host = host

    def propexec(self, proptiming):
        return self.host.guarded(Plugin.PROPAGATOR, self._exec, {"result": SCIP_RESULT.DIDNOTRUN})

    def _exec(self) -> dict:
        host = self.host
        if host.search is None:
            return {"result": SCIP_RESULT.DIDNOTRUN}
        _, rec = host.record()
        if rec is None or rec.propagated:
            return {"result": SCIP_RESULT.DIDNOTFIND}
        rec.propagated = True
        search, first = host.search, host.search.first
        drop = np.zeros(len(rec.mask), dtype=bool)
        if rec.inherited is not None:
            # The parent's free bounds hold for this subtree; the cutoff may have improved since.
            free = np.add.reduceat(rec.mask, first[:-1])[search.of_step] > 1
            drop = rec.mask & free & (rec.inherited >= search.cutoff())
            if drop.any():
                host.closed = min(host.closed, float(rec.inherited[drop].min()))
            if (np.add.reduceat(rec.mask & ~drop, first[:-1]) == 0).any():
                return {"result": SCIP_RESULT.CUTOFF}
            rec.mask = rec.mask & ~drop
        fix = np.union1d(rec.pending if rec.pending is not None else [], np.flatnonzero(drop)).astype(int)
        z = host.scip.z
        for f in fix:
            infeasible, _ = host.model.tightenVarUb(z[f], 0.0)
            if infeasible:
                raise RuntimeError(f"fixing out hull {f} emptied a domain the search thought open")
        return {"result": SCIP_RESULT.REDUCEDDOM if len(fix) else SCIP_RESULT.DIDNOTFIND}


class SequenceHeuristic(Heur):
    """Incumbents into SCIP. Whatever the search finds is offered at once (`offer`, the search's
    `admit`); SCIP's call at the root, before anything is solved, offers the hull sequence
    nearest to the reference."""

    def __init__(self, host: Host):
        self.host = host

    def heurexec(self, heurtiming, nodeinfeasible):
        return self.host.guarded(Plugin.HEURISTIC, self._exec, {"result": SCIP_RESULT.DIDNOTRUN})

    def _exec(self) -> dict:
        search = self.host.search
        if search is None or search.best is not None:
            return {"result": SCIP_RESULT.DIDNOTRUN}
        nearest = search.metric.argmin(search.metric.violations(self.host.problem.reference[:, [0, 2]]))
        return {"result": SCIP_RESULT.FOUNDSOL if search.try_incumbent(nearest) else SCIP_RESULT.DIDNOTFIND}

    def offer(self, sol: QPSolution, sequence: dict[int, int]) -> bool:
        """A complete assignment of the model's variables; True if SCIP accepted it."""
        host = self.host
        if not host.ready:
            host.scip.transformed()
            host.ready = True
        scip, model, problem = host.scip, host.model, host.problem
        s = model.createSol(self)
        for row, values in zip(scip.x, sol.x):
            for var, value in zip(row, values):
                model.setSolVal(s, var, float(value))
        for row, values in zip(scip.u, sol.u):
            for var, value in zip(row, values):
                model.setSolVal(s, var, float(value))
        if host.search is not None:
            chosen = set(int(host.search.first[k] + sequence[t]) for k, t in enumerate(host.search.steps))
            for f, var in enumerate(scip.z):
                model.setSolVal(s, var, 1.0 if f in chosen else 0.0)
        per_step = ((sol.x - problem.reference) ** 2).sum(1)
        per_step[:-1] += problem.gamma * (sol.u**2).sum(1)
        for var, value in zip(scip.c, per_step):
            model.setSolVal(s, var, float(value))
        model.setSolVal(s, scip.cost, float(per_step.sum()))
        host.offered += 1
        accepted = bool(model.trySol(s, printreason=False, completely=True))
        host.accepted += accepted
        return accepted


def solve_scip(problem: ProjectionProblem, time_limit: float = defaults.TIME_LIMIT, gap: float = defaults.GAP) -> ProjectionResult:
    start = time.perf_counter()
    reason = problem.structural_infeasibility()
    if reason:
        return _result(problem, Status.INFEASIBLE, None, np.inf, 0, start, reason)
    search = HullSearch(problem, gap) if problem.enforced else None
    scip = ScipModel(problem, search)
    host = Host(problem, search, scip)
    model = scip.model
    model.setPresolve(SCIP_PARAMSETTING.OFF)
    model.setHeuristics(SCIP_PARAMSETTING.OFF)
    model.setSeparating(SCIP_PARAMSETTING.OFF)
    for name, value in SETTINGS.items():
        model.setParam(name, value)
    model.setParam("limits/time", max(float(time_limit) - (time.perf_counter() - start), 0.01))
    model.setParam("limits/gap", float(gap))
    model.setParam("limits/absgap", float(gap) * GAP_FLOOR)  # the gap's floor near a zero cost
    host.heuristic = SequenceHeuristic(host)
    model.includeRelax(HullRelaxator(host), Plugin.RELAXATOR.value, "node bound: banded QP and free bounds",
                       priority=10000, freq=1)
    model.includeBranchrule(HullBranching(host), Plugin.BRANCHING.value, "one child per allowed hull",
                            priority=1000000, maxdepth=-1, maxbounddist=1.0)
    model.includeProp(ReducedCostFixing(host), Plugin.PROPAGATOR.value, "hulls the free bounds rule out",
                      presolpriority=0, presolmaxrounds=0, proptiming=SCIP_PROPTIMING.BEFORELP, priority=1000000,
                      freq=1, delay=False)
    model.includeHeur(host.heuristic, Plugin.HEURISTIC.value, "fixed-sequence QPs", "Q", priority=1000000,
                      freq=0, maxdepth=0, timingmask=SCIP_HEURTIMING.BEFORENODE)
    if search is not None:
        search.admit = host.heuristic.offer
    built = time.perf_counter()
    model.optimize()
    result = _collect(problem, host, start)
    # What SCIP itself took: the solve less the plugins' time (the model's build before it).
    solving = time.perf_counter() - built
    result.stats.update(model_seconds=round(built - start, 4),
                        scip_own_seconds=round(max(solving - sum(host.seconds.values()), 0.0), 4))
    # PySCIPOpt's variable wrappers are reference cycles: collect them now, outside the solve's
    # time and before the next solve, instead of in the middle of some later one.
    del host, scip, model
    gc.collect()
    return result


STATUS = {"optimal": Status.OPTIMAL, "gaplimit": Status.OPTIMAL, "timelimit": Status.TIME_LIMIT, "infeasible": Status.INFEASIBLE}


def _collect(problem: ProjectionProblem, host: Host, start: float) -> ProjectionResult:
    model = host.model
    scip_status = model.getStatus()
    nodes = int(model.getNNodes())
    dual = float(model.getDualbound())
    # The plugins prune what cannot beat the incumbent by more than the gap, and close a solved
    # node at its QP's tolerance: SCIP's tree no longer holds those bounds, the certificate does.
    lower = min(dual, host.closed)
    stats = {f"{p.name.lower()}_seconds": round(v, 4) for p, v in host.seconds.items()}
    stats.update(scip_status=scip_status, scip_dual_bound=dual, scip_gap=float(model.getGap()),
                 solutions_accepted=host.accepted, solutions_refused=host.offered - host.accepted,
                 skipped=host.skipped, qp_nodes=host.search.nodes if host.search else 1)
    if host.error is not None:
        return _result(problem, Status.ERROR, None, -np.inf, nodes, start, host.error, stats)
    status = STATUS.get(scip_status, Status.ERROR)
    best = model.getBestSol() if model.getNSols() else None
    if best is None:
        message = f"SCIP status {scip_status}, no solution"
        if status is Status.OPTIMAL:
            status = Status.INFEASIBLE
        return _result(problem, status, None, lower, nodes, start, message, stats)
    checked = bool(model.checkSol(best, printreason=False, completely=True, original=True))
    stats["solution_checked"] = checked
    if not checked:
        return _result(problem, Status.ERROR, None, lower, nodes, start,
                       "SCIP's check of the final solution on the original problem failed", stats)
    x, u = host.scip.trajectory(best)
    return _result(problem, status, (x, u), lower, nodes, start, f"SCIP status {scip_status}", stats)


def _result(problem, status, traj, lower, nodes, start, message, stats=None) -> ProjectionResult:
    seconds = time.perf_counter() - start
    if traj is None:
        return ProjectionResult(status, float("nan"), lower, float("inf"), seconds, nodes, None, None,
                                formulation=FORMULATION, message=message, stats=stats or {})
    x, u = traj
    obj = problem.objective(x, u)
    lower = min(lower, obj)
    return ProjectionResult(status, obj, lower, relative_gap(obj, lower), seconds, nodes, x, u,
                            chosen_hulls(problem, x), formulation=FORMULATION, message=message, stats=stats or {})

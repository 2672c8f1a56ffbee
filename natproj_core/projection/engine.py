"""The project's projection engine: branch-and-bound over hull choices with QP node bounds.

Node relaxation: steps whose hull is fixed are constrained to that hull; the others to the
convex hull of their step's union. Every node QP is solved by the banded interior-point method
of `natproj_core.projection.banded` (positions-only form, warm-started from the parent node); the dual
function at its multipliers is a proven lower bound for the node's subtree, and the solve stops
as soon as that bound reaches the incumbent's cutoff.

What makes it fast is a second, free bound. The cost is a convex quadratic, so around the
Lagrangian's minimiser z* at the node's multipliers the Lagrangian is exactly
L(z*) + (z - z*)' P (z - z*) / 2, and every point of the subtree costs at least that. Moving
only the position at step t from y*_t to y therefore costs at least
(y - y*_t)' S_t (y - y*_t) + g_t' (y*_t - y),  with S_t the inverse of the position block of the
reduced Hessian's inverse (precomputed once per problem) and g_t = G_t' lambda_t the step's
polygon multipliers (what leaving the region's boundary costs). So before solving anything:

* a child "step t in hull j" is bounded by  bound + d_t(j)  (d: the least of that over hull j),
  and children that cannot beat the incumbent are never solved;
* the branching step is the one farthest (in S_t) from its allowed hulls: the most decisive one.

A third bound covers all steps at once. In the position moves d_t = y_t - y*_t the growth
(z - z*)' P (z - z*) / 2 is the sum of ||d_t||^2, of the velocity changes ||(d_{t+1} - d_t) / dt||^2
and of the control changes (dropped: >= 0). With the multipliers' terms, every trajectory of the
subtree with y_t in hull j_t costs at least

    L(z*) + sum_t c_t(j_t) + sum_{consecutive enforced t < t'} e_t(j_t, j_t'),

* c_t(j) = min_{y in hull j} ||y - y*_t||^2 + lambda_t' (h_t - G_t y): the squared Euclidean
  distance from the shifted point y*_t + g_t / 2 to hull j, less ||g_t||^2 / 4 (the Lagrangian
  dual of the step's disjunction at the node's multipliers);
* e_t(i, j) = dist^2(y*_t' - y*_t, H_j - H_i) / (f dt^2): the velocity changes from t to t'
  (frame skip f) cost at least ||d_t' - d_t||^2 / (f dt^2), and y_t' - y_t lies in the Minkowski
  difference of the two hulls.

Without the transition terms e the least over hull sequences falls apart into per-step minima
(cheap, so it is tried first), which let consecutive steps sit in hulls far apart. With them it
is a shortest path through the time-layered graph of hulls (the trellis of the Graphs-of-Convex-
Sets relaxation, each edge bounded from below instead of optimised): one Dijkstra from the first
step and one from the last give, for every (step, hull), the best sequence through it, which
bounds the child that fixes it. Distances to the Minkowski differences are bounded through
their support functions in a fixed fan of directions: exact up to the fan's angular step, and a
bound whatever it is. (Measured on the 7-means frame-skip-1 cells: 1,219 / 484 / 688 nodes for
down / left / right, against 1,975 / 919 / 1,371 with the per-step minima alone.)

The free bounds tighten a node's domains: a hull j of step t whose child bound is past the
incumbent is dropped for the whole subtree (reduced-cost fixing), and the union of the hulls
left is the tighter relaxation of its children. The hulls of all steps sit in one flat array,
so a node's bookkeeping is a few vectorised numpy operations.

Incumbents come from rounding each node's solution to the nearest hulls and re-solving; the
search plunges depth-first into the best child and otherwise takes the smallest bound first, so
the smallest open bound is the global lower bound and the search stops within `gap` of the best.
The bound reported is the least of everything still open or pruned within the gap.
"""

from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import ConvexHull

from natproj_core.common.kept import KeptByIdentity
from natproj_core.projection import defaults
from natproj_core.projection.problem import (
    FEASIBILITY_TOL,
    ProjectionProblem,
    ProjectionResult,
    QPSolution,
    gap_scale,
    relative_gap,
)
from natproj_core.projection.status import Status
from natproj_core.sets.hulls import Hull, from_vertices


def union_hull(hulls: tuple[Hull, ...]) -> Hull:
    if len(hulls) == 1:
        return hulls[0]
    pts = np.vstack([h.vertices for h in hulls])
    return from_vertices(pts[ConvexHull(pts).vertices])


METRICS_KEPT = 8  # the metrics of the latest problems kept: a stop rule's windows share one
_metrics: KeptByIdentity[_Metric] = KeptByIdentity(METRICS_KEPT)


def metric_of(problem: ProjectionProblem) -> _Metric:
    """The problem's `_Metric`, shared with every problem of the same cost, enforced steps and
    hulls (the stop rule's windows, which differ in their rule rows only)."""
    steps = problem.enforced
    hulls = tuple(problem.hulls(t) for t in steps)
    structure = problem.qp.structure
    return _metrics.get((id(structure), steps, tuple(map(id, hulls))), (hulls, structure), lambda: _Metric(problem))


class _Metric:
    """Distances from the positions of a node to every hull, in the S_t metric (see the module
    docstring) and Euclidean; all hulls of all enforced steps laid out flat, step by step."""

    def __init__(self, problem: ProjectionProblem):
        N = problem.n_steps
        cov = problem.qp.position_covariance()
        self.steps = list(problem.enforced)
        hull_step, verts, edge_R, edge_step, facet_G, facet_h, facet_step = [], [], [], [], [], [], []
        self.R = np.zeros((N, 2, 2))  # per step (index t - 1); zero where nothing is enforced
        edge_start, facet_start, step_start = [], [], []
        for t in self.steps:
            # y_1 is fixed by x_0: no displacement is possible there, so any other hull is infinitely far.
            R = np.linalg.cholesky(np.linalg.inv(cov[t])).T if t >= 2 else np.eye(2) * 1e9
            self.R[t - 1] = R
            step_start.append(len(hull_step))
            for hull in problem.hulls(t):
                edge_start.append(len(edge_step))
                facet_start.append(len(facet_step))
                verts.append(hull.vertices)
                edge_R += [R] * len(hull.vertices)
                edge_step += [t] * len(hull.vertices)
                facet_G.append(hull.G)
                facet_h.append(hull.h)
                facet_step += [t] * len(hull.h)
                hull_step.append(t)
        self.hull_t = np.array(hull_step)  # the step of each flat hull
        self.step_start = np.array(step_start + [len(hull_step)])
        self.step_pos = np.repeat(np.arange(len(self.steps)), np.diff(self.step_start))
        self.edge_step = np.array(edge_step) - 1
        self.edge_start = np.array(edge_start)
        self.G, self.h = np.vstack(facet_G), np.concatenate(facet_h)
        self.facet_step = np.array(facet_step) - 1
        self.facet_start = np.array(facet_start)
        self.vertices = a = np.vstack(verts)  # all hulls' vertices, hull after hull
        nxt = np.arange(1, len(a) + 1)
        nxt[np.append(self.edge_start[1:], len(a)) - 1] = self.edge_start  # the last vertex joins the first
        b = a[nxt]
        edge_R = np.array(edge_R)
        unused = (self.R == 0).all(axis=(1, 2))  # steps not enforced: any invertible stand-in will do
        self.R_inv = np.linalg.inv(self.R + unused[:, None, None] * np.eye(2))
        self._plain = self._edges(a, b)
        self._scaled = self._edges(np.einsum("eij,ej->ei", edge_R, a), np.einsum("eij,ej->ei", edge_R, b))
        self._chain: _Chain | None = None

    def chain(self, problem: ProjectionProblem) -> _Chain:
        """The transition bound over these hulls, built once for every problem that shares the
        metric (the stop rule's windows solve one after another)."""
        if self._chain is None:  # two threads may both build it: the same bound either way
            self._chain = _Chain(problem, self)
        return self._chain

    @staticmethod
    def _edges(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ab = b - a
        return a, ab, np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)

    def _squared(self, p: np.ndarray, edges, outside: np.ndarray) -> np.ndarray:
        a, ab, ab2 = edges
        pa = p - a
        s = np.clip(np.einsum("ij,ij->i", pa, ab) / ab2, 0.0, 1.0)
        off = s[:, None] * ab - pa
        d2 = np.einsum("ij,ij->i", off, off)
        return np.where(outside, np.minimum.reduceat(d2, self.edge_start), 0.0)

    def _outside(self, yy: np.ndarray) -> np.ndarray:
        return self._violations(yy) > FEASIBILITY_TOL

    def step_min(self, v: np.ndarray) -> np.ndarray:
        """The least of v (flat) over the hulls of each enforced step."""
        return np.minimum.reduceat(v, self.step_start[:-1])

    def argmin(self, v: np.ndarray) -> np.ndarray:
        """For each enforced step, the flat index of its hull with the least v."""
        order = np.lexsort((v, self.step_pos))
        return order[self.step_start[:-1]]

    def violations(self, y: np.ndarray) -> np.ndarray:
        """max (G y_t - h) of every hull (flat order), given positions y (N + 1, 2): <= 0 inside."""
        return self._violations(y[1:])

    def _violations(self, yy: np.ndarray) -> np.ndarray:
        return np.maximum.reduceat(np.einsum("ij,ij->i", self.G, yy[self.facet_step]) - self.h, self.facet_start)

    def distances(self, y: np.ndarray, pull: np.ndarray | None = None) -> np.ndarray:
        """d_t(j) for every hull (flat order), given positions y (N + 1, 2) with y[t] at step t.

        With the node's multipliers `pull` (g_t per step), the least over hull j of
        (y - y_t)' S_t (y - y_t) + g_t' (y_t - y): leaving the region's boundary costs too.
        """
        yy = y[1:]
        if pull is None:
            p = np.einsum("tij,tj->ti", self.R, yy)
            return self._squared(p[self.edge_step], self._scaled, self._outside(yy))
        # In the coordinates v = R y the cost is ||v - c||^2 - ||R^-T g / 2||^2, c = R y_t + R^-T g / 2.
        shift = np.einsum("tji,tj->ti", self.R_inv, pull[1:]) / 2
        c = np.einsum("tij,tj->ti", self.R, yy) + shift
        inner = np.einsum("tij,tj->ti", self.R_inv, c)  # c back in positions, for the inside test
        d = self._squared(c[self.edge_step], self._scaled, self._outside(inner))
        return d - np.einsum("ij,ij->i", shift, shift)[self.edge_step[self.edge_start]]

    def disjunction_terms(self, sol: QPSolution, mask: np.ndarray) -> np.ndarray:
        """c_t(j) of the module docstring for every hull (flat order), inf where not allowed."""
        y, g = sol.center, sol.pull
        return np.where(mask, self.euclidean(y + g / 2) - (g[self.hull_t] ** 2).sum(1) / 4, np.inf)

    def euclidean(self, c: np.ndarray) -> np.ndarray:
        """Squared Euclidean distances from c[t] to every hull of step t (flat order)."""
        cc = c[1:]
        return self._squared(cc[self.edge_step], self._plain, self._outside(cc))


@dataclass(frozen=True)
class _Parent:
    """What a child node starts from: the parent's QP solution (warm start), its domains and the
    polygon of each step (the child re-derives only the steps whose domain changed)."""

    sol: QPSolution
    mask: np.ndarray
    cons: dict[int, tuple[np.ndarray, np.ndarray]]


class _Chain:
    """The transition bound of the module docstring: per pair of consecutive enforced steps, the
    least velocity cost of going from each hull of the first to each hull of the second, and the
    shortest path through the trellis of hulls they and the node terms make."""

    DIRECTIONS = 16  # fan of support directions (measured: 8 costs 7-28 % more nodes, 32 saves 1-3 %)
    EPS = 1e-9  # added to every edge: csgraph treats an explicit zero as "no edge"

    def __init__(self, problem: ProjectionProblem, metric: _Metric):
        steps, first = metric.steps, metric.step_start
        angle = 2 * np.pi * np.arange(self.DIRECTIONS) / self.DIRECTIONS
        self.fan = np.column_stack([np.cos(angle), np.sin(angle)])
        support = np.maximum.reduceat(metric.vertices @ self.fan.T, metric.edge_start)  # per hull, per direction
        opposite = np.roll(support, self.DIRECTIONS // 2, axis=1)  # support of -H in each direction
        pairs = [np.stack(np.meshgrid(np.arange(first[k], first[k + 1]), np.arange(first[k + 1], first[k + 2]),
                                      indexing="ij"), -1).reshape(-1, 2) for k in range(len(steps) - 1)]
        pairs = np.vstack(pairs) if pairs else np.zeros((0, 2), dtype=int)
        self.a, self.b = pairs[:, 0], pairs[:, 1]  # flat hull indices, step k and step k + 1
        self.pair_step = metric.step_pos[self.a]
        self.support = support[self.b] + opposite[self.a]  # support function of H_b - H_a in the fan
        stp = np.array(steps)
        self.steps, self.n = stp, len(steps)
        self.weight = 1.0 / (np.diff(stp) * problem.dynamics.dt**2)  # per pair of consecutive enforced steps
        self.first, self.of_step = first, metric.step_pos
        self.source, self.sink = len(metric.step_pos), len(metric.step_pos) + 1

    def bounds(self, y: np.ndarray, terms: np.ndarray, mask: np.ndarray) -> tuple[float, np.ndarray]:
        """Given the node terms (flat, inf where not allowed) at centre y: the least path cost and,
        per flat hull, the least cost of a path through it (inf where not allowed)."""
        keep = mask[self.a] & mask[self.b]
        a, b, k = self.a[keep], self.b[keep], self.pair_step[keep]
        shift = y[self.steps[1:]] - y[self.steps[:-1]]  # y*_t' - y*_t per pair of steps
        reach = ((shift @ self.fan.T)[k] - self.support[keep]).max(1)
        floor = np.minimum.reduceat(terms, self.first[:-1])  # per step, so that every edge is >= 0
        cost = terms - floor[self.of_step]
        edge = self.weight[k] * np.maximum(reach, 0.0) ** 2 + cost[b] + self.EPS
        start = np.flatnonzero(mask[: self.first[1]])
        end = np.flatnonzero(mask[self.first[-2]:]) + self.first[-2]
        rows = np.concatenate([a, np.full(len(start), self.source), end])
        cols = np.concatenate([b, start, np.full(len(end), self.sink)])
        w = np.concatenate([edge, cost[start] + self.EPS, np.full(len(end), self.EPS)])
        size = self.sink + 1
        forward = dijkstra(sp.csr_matrix((w, (rows, cols)), shape=(size, size)), indices=self.source)
        backward = dijkstra(sp.csr_matrix((w, (cols, rows)), shape=(size, size)), indices=self.sink)
        through = forward[: self.source] + backward[: self.source]
        # Every source-to-sink path has n + 1 edges.
        base = floor.sum() - (self.n + 1) * self.EPS
        return float(forward[self.sink] + base), np.where(mask, through + base, np.inf)


class NodeKind(Enum):
    """What evaluating one node of the search showed."""

    INFEASIBLE = "infeasible"  # the node's QP has no solution
    PRUNED = "pruned"  # its bound reaches the cutoff
    LEAF = "leaf"  # the relaxation's optimum lies in one allowed hull per step: the subtree is solved
    BRANCH = "branch"


@dataclass(frozen=True)
class Child:
    bound: float  # proven bound of the child's subtree (free bounds of its parent)
    hull: int  # flat index of the hull the child fixes at the branching step
    mask: np.ndarray  # the child's allowed hulls (its parent's, tightened, with the step fixed)


@dataclass(frozen=True)
class NodeEval:
    kind: NodeKind
    bound: float  # proven lower bound of the node's subtree (inf where the QP is infeasible)
    # The least bound of everything this node dropped because it could not beat the cutoff:
    # itself (pruned, or closed as a leaf), hulls fixed out, children not created.
    dropped: float = np.inf
    here: _Parent | None = None  # what the children warm-start from
    tight: np.ndarray | None = None  # the node's allowed hulls after reduced-cost fixing
    child_bounds: np.ndarray | None = None  # per flat hull: the bound of "its step in this hull"
    step: int = -1  # the branching step (its position in the enforced steps)
    children: tuple[Child, ...] = ()  # the children below the cutoff, most promising first


class HullSearch:
    """The problem-specific machinery of the branch-and-bound over hull choices, independent of
    who drives the tree: node bounds, reduced-cost fixing, the branching step and the children's
    bounds, and incumbents (rounding and fixed-sequence QPs). `solve_engine` drives it with its
    own best-first search; `natproj_core.projection.scip_host` drives it from SCIP's tree through plugins.

    `gap`: nodes that cannot beat the incumbent by more than this relative gap are pruned (0:
    only those that cannot beat it at all). `admit(solution, sequence)` is asked before an
    improving incumbent is kept (SCIP checks it against its model there). `known`: an objective
    some trajectory outside this search reaches; nodes that cannot beat it are pruned as if it
    were the incumbent."""

    ROUND_EVERY = 8  # nodes between roundings of a branching node's solution (and at the root)

    def __init__(self, problem: ProjectionProblem, gap: float = 0.0,
                 admit: Callable[[QPSolution, dict[int, int]], bool] | None = None, regions: dict | None = None,
                 known: float = float("inf")):
        self.problem, self.gap, self.known = problem, gap, known
        self.admit = admit or (lambda sol, seq: True)
        self.steps = problem.enforced
        self.metric = metric_of(problem)
        self.chain = self.metric.chain(problem)
        self.first = self.metric.step_start  # flat index of each enforced step's first hull
        self.of_step = self.metric.step_pos  # for each flat hull, the position of its step in `steps`
        # Relaxed regions by (the step's hulls, which of them are allowed): domains repeat within a
        # search, and across searches over the same set when the caller shares `regions`.
        self._regions: dict[tuple[int, bytes], tuple[np.ndarray, np.ndarray]] = {} if regions is None else regions
        self._tried: set[bytes] = set()
        self.nodes = 0
        self.best_obj, self.best = float("inf"), None  # the incumbent: (QPSolution, sequence)

    def root_mask(self) -> np.ndarray:
        root = np.ones(len(self.of_step), dtype=bool)
        first, problem = self.first, self.problem
        if self.steps and self.steps[0] == 1:
            # The position at step 1 is fixed by x_0, so its hull is known before any search.
            p1 = (problem.dynamics.A @ problem.reference[0])[[0, 2]]
            root[first[0]:first[1]] = False
            root[first[0] + int(np.argmin([h.violation(p1) for h in problem.hulls(1)]))] = True
        allowed = problem.rules.hulls or {}
        for k, t in enumerate(self.steps):
            if t in allowed:  # the rules leave these hulls only (a standstill's place)
                keep = np.zeros(first[k + 1] - first[k], dtype=bool)
                keep[list(allowed[t])] = True
                root[first[k]:first[k + 1]] &= keep
        return root

    def cutoff(self) -> float:
        best = min(self.best_obj, self.known)
        return best - self.gap * gap_scale(best) if np.isfinite(best) else float("inf")

    def flat(self, sequence: dict[int, int]) -> np.ndarray:
        """{step: hull of that step} for every enforced step, as flat hull indices."""
        return np.array([self.first[k] + sequence[t] for k, t in enumerate(self.steps)], dtype=np.int64)

    def sequence(self, choice: np.ndarray) -> dict[int, int]:
        """Flat hull indices, one per enforced step, as {step: hull of that step}."""
        return {t: int(j - self.first[k]) for k, (t, j) in enumerate(zip(self.steps, choice))}

    def relax(self, mask: np.ndarray, cutoff: float, parent: _Parent | None) -> tuple[QPSolution, dict]:
        """The node QP: each step in the convex hull of its allowed hulls. Only the steps whose
        domain differs from the parent's get their region looked up (cached: domains repeat)."""
        self.nodes += 1
        first, steps = self.first, self.steps
        if parent is None:
            cons, changed = {}, range(len(steps))
        else:
            cons = dict(parent.cons)
            changed = np.flatnonzero(np.add.reduceat(mask != parent.mask, first[:-1]))
        for k in changed:
            allowed = mask[first[k]:first[k + 1]]
            hulls = self.problem.hulls(steps[k])
            key = (id(hulls), allowed.tobytes())
            if key not in self._regions:
                region = union_hull(tuple(h for h, a in zip(hulls, allowed) if a))
                self._regions[key] = (region.G, region.h)
            cons[steps[k]] = self._regions[key]
        return self.problem.qp.solve(cons, cutoff, parent.sol if parent else None), cons

    def try_incumbent(self, choice: np.ndarray) -> QPSolution | None:
        """Solve the QP of one hull per step (flat indices); keep it if it is the best so far."""
        key = choice.tobytes()
        if key in self._tried:
            return None
        self._tried.add(key)
        seq = self.sequence(choice)
        cand = self.problem.qp.solve_sequence(seq)
        if cand.ok and cand.objective < min(self.best_obj, self.known) and self.admit(cand, seq):
            self.best_obj, self.best = cand.objective, (cand, seq)
            return cand
        return None

    def polish(self, sol: QPSolution | None, mask: np.ndarray) -> None:
        """Round to the nearest allowed hulls, re-solve, and repeat while that improves."""
        metric = self.metric
        while sol is not None:
            sol = self.try_incumbent(metric.argmin(np.where(mask, metric.violations(sol.x[:, [0, 2]]), np.inf)))

    def evaluate(self, mask: np.ndarray, parent: _Parent | None = None, estimate: float = -np.inf) -> NodeEval:
        """Solve one node (allowed hulls `mask`, inherited bound `estimate`) and decide its fate."""
        metric, first, of_step = self.metric, self.first, self.of_step
        sol, cons = self.relax(mask, self.cutoff(), parent)
        if sol.status == "cutoff":
            return NodeEval(NodeKind.PRUNED, sol.bound, sol.bound)
        if not sol.ok:
            return NodeEval(NodeKind.INFEASIBLE, np.inf)
        if self.nodes == 1:
            self.polish(sol, mask)
        # Free bounds (module docstring), added to this QP's own bound, never to the inherited estimate.
        bound, y = sol.bound, sol.center
        single = bound + metric.distances(y, sol.pull)
        term = metric.disjunction_terms(sol, mask)
        total = bound + metric.step_min(term).sum()
        limit = self.cutoff()
        if total < limit:  # the cheap sum first; the transition bound only where it could matter
            path, through = self.chain.bounds(y, term, mask)
            total = bound + path
        if total >= limit:
            return NodeEval(NodeKind.PRUNED, total, total)
        child = np.maximum(single, bound + through)  # bound of "this step in this hull"
        # Drop, for the whole subtree, the hulls the free bounds show cannot beat the incumbent.
        free = np.add.reduceat(mask, first[:-1])[of_step] > 1
        tight = mask & (~free | (child < limit))
        dropped = float(child[mask & ~tight].min()) if (mask & ~tight).any() else np.inf
        if (np.add.reduceat(tight, first[:-1]) == 0).any():
            # Some step has no hull left that could beat the incumbent.
            return NodeEval(NodeKind.PRUNED, max(total, dropped), dropped)
        # Every step the QP did not pin to one hull must lie in one of its (tightened) allowed hulls.
        # Bounds are centred on the Lagrangian minimiser; membership is the QP's own (feasible)
        # solution's, so a closed node's sequence attains its bound. (Measured: branching on the
        # pure S_t-distance beats branching on the bound with the multiplier term.)
        gap_to = np.where(tight, metric.distances(sol.x[:, [0, 2]]), np.inf)
        worst = metric.step_min(np.where(free, gap_to, 0.0))
        if worst.max() <= 0:
            # The relaxation's optimum lies in one allowed hull per step: that sequence is the
            # subtree's best, up to the QP's tolerance, which the bound keeps in the certificate.
            self.try_incumbent(metric.argmin(gap_to))
            return NodeEval(NodeKind.LEAF, total, min(dropped, bound))
        k = int(np.argmax(worst))  # branch on the step farthest from its allowed hulls
        if self.nodes % self.ROUND_EVERY == 1:
            self.polish(sol, tight)
        limit = self.cutoff()
        js = np.flatnonzero(tight[first[k]:first[k + 1]]) + first[k]
        children = []
        for child_bound, j in sorted((max(estimate, float(child[j])), int(j)) for j in js):
            if child_bound >= limit:
                dropped = min(dropped, child_bound)
                break
            sub = tight.copy()
            sub[first[k]:first[k + 1]] = False
            sub[j] = True
            children.append(Child(child_bound, j, sub))
        return NodeEval(NodeKind.BRANCH, total, dropped, _Parent(sol, mask, cons), tight, child, k, tuple(children))


def solve_engine(problem: ProjectionProblem, time_limit: float = defaults.TIME_LIMIT, gap: float = defaults.GAP,
                 warm: Sequence[dict[int, int]] = (), started: float | None = None,
                 regions: dict | None = None, cutoff: float = float("inf"),
                 node_limit: int | None = None) -> ProjectionResult:
    """The stand-alone engine: `HullSearch` driven best bound first, plunging depth first into
    the most promising child, until the gap is closed.

    `warm`: hull sequences ({enforced step: hull}) to try as incumbents before the search, e.g. a
    previous solution shifted in time. `started`: the `time.perf_counter()` at which the time
    limit's clock started, if before this call. The search never starts a node it expects to
    finish past the limit (expected: the slowest node so far after the root), so it returns by
    the limit up to one node's overrun; the bound it returns holds whenever it stops.
    `regions`: the relaxed regions' cache (`HullSearch`), shared by the caller's searches over
    one set. `cutoff`: an objective the caller already has a trajectory for (the stop rule's
    search, from another of its windows); with one, `infeasible` means that no trajectory beats
    it, by at least the returned bound. `node_limit`: nodes the search may evaluate, at most
    (status `node_limit` once they are spent): a budget that, unlike time, is the same on every
    machine."""
    start = time.perf_counter() if started is None else started
    trivial = _without_search(problem, start)
    if trivial is not None:
        return trivial
    search = HullSearch(problem, gap, regions=regions, known=cutoff)
    for sequence in warm:
        search.try_incumbent(search.flat(sequence))
    stats = {"warm_objective": search.best_obj} if warm else {}
    counter = itertools.count()
    # Open nodes: (bound, tie-break, allowed hulls, the parent to warm-start from).
    heap: list[tuple[float, int, np.ndarray, _Parent | None]] = [(-np.inf, next(counter), search.root_mask(), None)]
    status, lower = Status.OPTIMAL, -np.inf
    # The least bound of everything pruned within the gap: the certificate is min(open, pruned).
    pruned = np.inf
    plunge: tuple[float, np.ndarray, _Parent] | None = None
    slowest = 0.0  # s, the longest node evaluation so far, after the root
    while heap or plunge:
        if plunge is not None:
            (estimate, mask, parent), plunge = plunge, None
        else:
            estimate, _, mask, parent = heapq.heappop(heap)
        lower = min(estimate, heap[0][0], pruned) if heap else min(estimate, pruned)
        if relative_gap(search.best_obj, lower) <= gap:
            lower = min(lower, search.best_obj)
            break
        now = time.perf_counter()
        if now - start + slowest > time_limit:
            status = Status.TIME_LIMIT
            heapq.heappush(heap, (estimate, next(counter), mask, parent))
            break
        if estimate >= search.cutoff():
            pruned = min(pruned, estimate)
            continue
        if node_limit is not None and search.nodes >= node_limit:
            status = Status.NODE_LIMIT
            heapq.heappush(heap, (estimate, next(counter), mask, parent))
            break
        root = search.nodes == 0
        node = search.evaluate(mask, parent, estimate)
        if not root:  # the root's roundings make it slower than any node after it
            slowest = max(slowest, time.perf_counter() - now)
        if node.kind is NodeKind.INFEASIBLE and search.nodes == 1:
            return _finish(problem, Status.INFEASIBLE, None, np.inf, search.nodes, start,
                           "no trajectory reaches the union of the hulls at every enforced step")
        pruned = min(pruned, node.dropped)
        for i, child in enumerate(node.children):
            if i == 0:
                plunge = (child.bound, child.mask, node.here)  # depth first into the most promising child
            else:
                heapq.heappush(heap, (child.bound, next(counter), child.mask, node.here))
    else:
        lower = pruned  # every node closed
    return _outcome(problem, search, status, lower, start, stats)


def rules_conflict(problem: ProjectionProblem) -> str | None:
    """Why the rules cannot be kept, where the relaxation shows it: the first enforced step by
    which no trajectory keeping the rules reaches the union of every step's hulls (bisection
    over the enforced steps; a relaxation that is infeasible proves it)."""
    if not problem.rules or not problem.enforced:
        return None
    regions = {t: union_hull(problem.hulls(t)) for t in problem.enforced}

    def feasible(k: int) -> bool:
        return problem.qp.solve({t: (regions[t].G, regions[t].h) for t in problem.enforced[:k]}).ok

    if feasible(len(problem.enforced)):
        return None
    lo, hi = 0, len(problem.enforced)  # feasible(lo), not feasible(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return (f"{problem.rules.describe()} cannot be kept: no trajectory within it reaches the set's hulls at step "
            f"{problem.enforced[hi - 1]}")


def _without_search(problem: ProjectionProblem, start: float) -> ProjectionResult | None:
    """The result when no search is needed: infeasible on its face, or nothing enforced."""
    reason = problem.structural_infeasibility()
    if reason:
        return _finish(problem, Status.INFEASIBLE, None, float("inf"), 0, start, reason)
    if not problem.enforced:
        sol = problem.qp.solve({})
        return _finish(problem, Status.OPTIMAL, (sol, {}), sol.objective, 1, start)
    return None


def _outcome(problem: ProjectionProblem, search: HullSearch, status: Status, lower: float, start: float,
             stats: dict) -> ProjectionResult:
    """The result of a search that stopped with `status` and the bound `lower`."""
    nodes = search.nodes
    if search.best is None:
        if status in (Status.TIME_LIMIT, Status.NODE_LIMIT):
            return _finish(problem, status, None, lower, nodes, start, "no feasible hull sequence found in time"
                           if status is Status.TIME_LIMIT else "no feasible hull sequence found within the node budget", stats)
        why = "no hull sequence beats the cutoff" if np.isfinite(lower) else "no hull sequence admits a dynamically feasible trajectory"
        return _finish(problem, Status.INFEASIBLE, None, lower, nodes, start, why, stats)
    return _finish(problem, status, search.best, min(lower, search.best_obj), nodes, start, stats=stats)


def _finish(problem, status, best, lower, nodes, start, message="", stats=None) -> ProjectionResult:
    seconds = time.perf_counter() - start
    if best is None:
        return ProjectionResult(status, float("nan"), lower, float("inf"), seconds, nodes, None, None,
                                formulation="engine", message=message, stats=stats or {})
    sol, seq = best
    return ProjectionResult(status, sol.objective, lower, relative_gap(sol.objective, lower), seconds, nodes,
                            sol.x, sol.u, seq, formulation="engine", message=message, stats=stats or {})

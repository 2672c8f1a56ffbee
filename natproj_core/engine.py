"""The project's projection engine: branch-and-bound over hull choices with QP node bounds.

Node relaxation: steps whose hull is fixed are constrained to that hull; the others to the
convex hull of their step's union. Every node QP is solved by Clarabel; its dual objective is a
proven lower bound for the node's subtree.

What makes it fast is a second, free bound. The cost is a convex quadratic, so around a node's
optimum z* its Lagrangian is exactly  L(z*) + (z - z*)' P (z - z*) / 2,  and every point of the
subtree costs at least that. Moving only the position at step t from y*_t to y therefore costs at
least  (y - y*_t)' S_t (y - y*_t),  with S_t the inverse of the position block of the reduced
Hessian's inverse (precomputed once per problem). So before solving anything:

* a child "step t in hull j" is bounded by  bound + d_t(j)  (d: the S_t-distance from y*_t to
  hull j), and children that cannot beat the incumbent are never solved;
* the node itself is bounded by  bound + max_t min_j d_t(j), since step t must be in some hull;
* the branching step is the one with the largest min_j d_t(j): the most decisive one.

The same bound tightens a node's domains: a hull j of step t with  bound + d_t(j)  past the
incumbent is dropped for the whole subtree (reduced-cost fixing), the union of the hulls left is
the tighter relaxation of its children.

Incumbents come from rounding each node's solution to the nearest hulls and re-solving; the
search plunges depth-first into the best child and otherwise takes the smallest bound first, so
the smallest open bound is the global lower bound and the search stops within `gap` of the best.
"""

from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial import ConvexHull

from natproj_core.hulls import Hull, from_vertices
from natproj_core.projection import FEASIBILITY_TOL, ProjectionProblem, ProjectionResult, QPSolution, relative_gap


def union_hull(hulls: tuple[Hull, ...]) -> Hull:
    if len(hulls) == 1:
        return hulls[0]
    pts = np.vstack([h.vertices for h in hulls])
    return from_vertices(pts[ConvexHull(pts).vertices])


class _Metric:
    """S_t-distances from the positions of a node to every hull (see the module docstring).

    All hulls of all enforced steps are laid out flat, so one node's distances are a few
    vectorised numpy operations.
    """

    def __init__(self, problem: ProjectionProblem):
        N, dyn = problem.n_steps, problem.dynamics
        A, B = dyn.A, dyn.B
        # Positions y_t = L_t u + const: impulse responses of the double integrator.
        powers = [B]
        for _ in range(N - 1):
            powers.append(A @ powers[-1])
        lag = np.arange(N)[:, None] - np.arange(N)[None, :]  # block (t-1, k) is A^(t-1-k) B for k < t
        blocks = np.where((lag >= 0)[:, :, None, None], np.stack(powers)[np.clip(lag, 0, N - 1)], 0.0)
        F = blocks.transpose(0, 2, 1, 3).reshape(4 * N, 2 * N)
        H = F.T @ F + problem.gamma * np.eye(2 * N)
        rows = np.ravel([[4 * (t - 1), 4 * (t - 1) + 2] for t in range(1, N + 1)])
        L = F[rows]  # (2N, 2N): y_1..y_N
        W = cho_solve(cho_factor(H), L.T)
        self.steps = list(problem.enforced)
        hull_step, edge_a, edge_b, edge_R, edge_step, facet_G, facet_h, facet_step = [], [], [], [], [], [], [], []
        edge_start, facet_start = [], []
        self.hull_index: dict[int, np.ndarray] = {}
        for t in self.steps:
            M = L[2 * (t - 1):2 * t] @ W[:, 2 * (t - 1):2 * t]
            # y_1 is fixed by x_0: no displacement is possible there, so any other hull is infinitely far.
            R = np.linalg.cholesky(np.linalg.inv(M)).T if np.linalg.cond(M) < 1e12 else np.eye(2) * 1e9
            first = len(hull_step)
            for hull in problem.hulls(t):
                edge_start.append(len(edge_step))
                facet_start.append(len(facet_step))
                v = hull.vertices @ R.T
                edge_a.append(v)
                edge_b.append(np.roll(v, -1, axis=0))
                edge_R += [R] * len(v)
                edge_step += [t] * len(v)
                facet_G.append(hull.G)
                facet_h.append(hull.h)
                facet_step += [t] * len(hull.h)
                hull_step.append(t)
            self.hull_index[t] = np.arange(first, len(hull_step))
        self.hull_step = np.array(hull_step)
        self.a, self.b = np.vstack(edge_a), np.vstack(edge_b)
        self.ab = self.b - self.a
        self.ab2 = np.maximum((self.ab**2).sum(1), 1e-300)
        self.R = np.array(edge_R)
        self.edge_step = np.array(edge_step) - 1
        self.edge_start = np.array(edge_start)
        self.G, self.h = np.vstack(facet_G), np.concatenate(facet_h)
        self.facet_step = np.array(facet_step) - 1
        self.facet_start = np.array(facet_start)

    def distances(self, y: np.ndarray) -> np.ndarray:
        """d_t(j) for every hull (flat order), given positions y (N + 1, 2) with y[t] at step t."""
        yy = y[1:]
        p = np.einsum("eij,ej->ei", self.R, yy[self.edge_step])
        s = np.clip(((p - self.a) * self.ab).sum(1) / self.ab2, 0.0, 1.0)
        d2 = ((self.a + s[:, None] * self.ab - p) ** 2).sum(1)
        dist = np.minimum.reduceat(d2, self.edge_start)
        viol = (self.G * yy[self.facet_step]).sum(1) - self.h
        inside = np.maximum.reduceat(viol, self.facet_start) <= FEASIBILITY_TOL
        return np.where(inside, 0.0, dist)


@dataclass
class _Node:
    domains: dict[int, tuple[int, ...]]  # the hulls still allowed at each enforced step


def solve_engine(problem: ProjectionProblem, time_limit: float = 60.0, gap: float = 1e-4) -> ProjectionResult:
    start = time.perf_counter()
    qp, steps = problem.qp, problem.enforced
    reason = problem.structural_infeasibility()
    if reason:
        return _finish(problem, "infeasible", None, float("inf"), 0, start, reason)
    metric = _Metric(problem)
    regions: dict[tuple[int, tuple[int, ...]], Hull] = {}
    nodes = 0

    def region(t: int, allowed: tuple[int, ...]) -> Hull:
        """The convex hull of the allowed hulls of step t (cached: domains repeat across nodes)."""
        key = (t, allowed)
        if key not in regions:
            regions[key] = union_hull(tuple(problem.hulls(t)[j] for j in allowed))
        return regions[key]

    def relax(domains: dict[int, tuple[int, ...]]) -> QPSolution:
        nonlocal nodes
        nodes += 1
        return qp.solve({t: (r.G, r.h) for t in steps for r in (region(t, domains[t]),)})

    best_obj, best = float("inf"), None

    def try_incumbent(seq: dict[int, int]) -> QPSolution | None:
        nonlocal best_obj, best
        cand = qp.solve_sequence(seq)
        if cand.ok and cand.objective < best_obj:
            best_obj, best = cand.objective, (cand, dict(seq))
            return cand
        return None

    def polish(sol: QPSolution, domains: dict[int, tuple[int, ...]]) -> None:
        """Round to the nearest allowed hulls, re-solve, and repeat while that improves."""
        seen = set()
        while sol is not None:
            seq = {t: min(dom, key=lambda j: problem.hulls(t)[j].violation(sol.x[t, [0, 2]])) for t, dom in domains.items()}
            key = tuple(sorted(seq.items()))
            if key in seen:
                return
            seen.add(key)
            sol = try_incumbent(seq)

    def cutoff() -> float:
        return best_obj - gap * abs(best_obj) if np.isfinite(best_obj) else float("inf")

    root = {t: tuple(range(len(problem.hulls(t)))) for t in steps}
    if steps and steps[0] == 1:
        # The position at step 1 is fixed by x_0, so its hull is known before any search.
        p1 = (problem.dynamics.A @ problem.reference[0])[[0, 2]]
        root[1] = (int(np.argmin([h.violation(p1) for h in problem.hulls(1)])),)

    counter = itertools.count()
    heap: list[tuple[float, int, _Node]] = [(-np.inf, next(counter), _Node(root))]
    status, lower = "optimal", -np.inf
    plunge: tuple[float, _Node] | None = None
    while heap or plunge:
        if plunge is not None:
            (estimate, node), plunge = plunge, None
        else:
            estimate, _, node = heapq.heappop(heap)
        lower = min(estimate, heap[0][0]) if heap else estimate
        if relative_gap(best_obj, lower) <= gap:
            lower = min(lower, best_obj)
            break
        if time.perf_counter() - start > time_limit:
            status = "time_limit"
            heapq.heappush(heap, (estimate, next(counter), node))
            break
        if estimate >= cutoff():
            continue
        sol = relax(node.domains)
        if not sol.ok:
            if nodes == 1:
                return _finish(problem, "infeasible", None, np.inf, nodes, start,
                               "no trajectory reaches the union of the hulls at every enforced step")
            continue
        # The free bound adds to this QP's own bound, never to the inherited estimate.
        bound = sol.bound
        if nodes == 1:
            polish(sol, node.domains)
        # Drop, for the whole subtree, the hulls the free bound shows cannot beat the incumbent.
        # (Re-solving the node with the tighter domains cost more time than it saved.)
        flat = metric.distances(sol.x[:, [0, 2]])
        limit = cutoff()
        domains = {t: tuple(j for j, dj in zip(dom, flat[metric.hull_index[t][list(dom)]]) if bound + dj < limit)
                   if len(dom) > 1 else dom for t, dom in node.domains.items()}
        if any(not dom for dom in domains.values()):
            continue  # some step has no hull left that could beat the incumbent
        # Every step the QP did not pin to one hull must lie in one of its (tightened) allowed hulls.
        dist = {t: flat[metric.hull_index[t][list(domains[t])]] for t, dom in node.domains.items() if len(dom) > 1}
        violated = {t: d for t, d in dist.items() if d.min() > 0}
        if not violated:
            seq = {t: dom[int(np.argmin(dist[t]))] if t in dist else dom[0] for t, dom in domains.items()}
            try_incumbent(seq)
            continue
        t_branch = max(violated, key=lambda t: violated[t].min())
        if max(estimate, bound + violated[t_branch].min()) >= cutoff():
            continue
        if nodes % 8 == 1:
            polish(sol, domains)
        children = sorted((max(estimate, bound + d), j) for j, d in zip(domains[t_branch], violated[t_branch])
                          if max(estimate, bound + d) < cutoff())
        for k, (child_bound, j) in enumerate(children):
            child = _Node({**domains, t_branch: (j,)})
            if k == 0:
                plunge = (child_bound, child)  # depth first into the most promising child
            else:
                heapq.heappush(heap, (child_bound, next(counter), child))
    else:
        lower = best_obj  # every node closed
    if best is None:
        if status == "time_limit":
            return _finish(problem, "time_limit", None, lower, nodes, start, "no feasible hull sequence found in time")
        return _finish(problem, "infeasible", None, lower, nodes, start,
                       "no hull sequence admits a dynamically feasible trajectory")
    return _finish(problem, status, best, min(lower, best_obj), nodes, start)


def _finish(problem, status, best, lower, nodes, start, message="") -> ProjectionResult:
    seconds = time.perf_counter() - start
    if best is None:
        return ProjectionResult(status, float("nan"), lower, float("inf"), seconds, nodes, None, None,
                                formulation="engine", message=message)
    sol, seq = best
    return ProjectionResult(status, sol.objective, lower, relative_gap(sol.objective, lower), seconds, nodes,
                            sol.x, sol.u, seq, formulation="engine", message=message)

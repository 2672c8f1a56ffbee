"""The projection problem (docs/method.md), its result, and the fixed-hull-sequence QP.

    min  sum_t ||x_t - x^a_t||^2 + gamma sum_t ||u_t||^2
    s.t. x_{t+1} = A x_t + B u_t,  x_0 = x^a_0,
         y_t = C x_t in one hull of step t, for every enforced step t = dphi, 2 dphi, ... <= min(T-1, Ta).

With the hull of every enforced step fixed ("a hull sequence") the problem is a sparse convex QP,
solved here by the banded interior-point method of `natproj_core.projection.banded` (by Clarabel when a
control box couples the steps); both engines use it for incumbents and the final trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import clarabel
import numpy as np
import scipy.sparse as sp

from natproj_core.common.errors import InputError
from natproj_core.projection import defaults
from natproj_core.projection.banded import BandedQP, PairRows
from natproj_core.projection.dynamics import DoubleIntegrator
from natproj_core.projection.rules import ProjectionRules
from natproj_core.projection.status import Status
from natproj_core.sets.hulls import Hull
from natproj_core.sets.natset import NatSet

FEASIBILITY_TOL = 1e-7  # m; a position this close to a hull counts as inside
GAP_FLOOR = 1.0  # cost units (m^2); below this objective the gap is measured absolutely
WARM_FLOOR = 0.1  # least slack, and least slack x multiplier, of a warm start (measured: fewer iterations than 1e-2 or 1)

_SETTINGS = clarabel.DefaultSettings()
_SETTINGS.verbose = False
_SETTINGS.max_threads = 1
_SETTINGS.equilibrate_enable = False  # measured: fewer iterations on these well-scaled QPs (deviation form)


@dataclass(frozen=True)
class ProjectionProblem:
    reference: np.ndarray  # (Ta + 1, 4) states x^a_0..x^a_Ta, columns [px, vx, py, vy]
    natset: NatSet
    frame_skip: int = 1
    gamma: float = defaults.GAMMA
    dynamics: DoubleIntegrator = DoubleIntegrator()
    u_max: float | None = None  # optional box |u_i| <= u_max on each control component
    # The first step that may be enforced. Online (natproj_core.projection.online) it is 2: the position at
    # step 1 is fixed by the vehicle's current state, so no plan can change it.
    enforce_from: int = 1
    rules: ProjectionRules = ProjectionRules()  # rules of the road the projection keeps at every state

    def __post_init__(self):
        ref = np.asarray(self.reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 4 or len(ref) < 2:
            raise InputError(f"reference must be (Ta + 1, 4) with Ta >= 1, got shape {ref.shape}")
        if not np.isfinite(ref).all():
            raise InputError("reference has non-finite values")
        if self.frame_skip < 1:
            raise InputError(f"frame skip must be >= 1, got {self.frame_skip}")
        object.__setattr__(self, "reference", ref)

    @property
    def n_steps(self) -> int:
        """Ta: controls u_0..u_{Ta-1}, states x_0..x_Ta."""
        return len(self.reference) - 1

    @cached_property
    def enforced(self) -> tuple[int, ...]:
        last = min(self.natset.horizon - 1, self.n_steps)
        return tuple(t for t in range(self.frame_skip, last + 1, self.frame_skip) if t >= self.enforce_from)

    def structural_infeasibility(self) -> str | None:
        """Why no trajectory can satisfy the constraints, when that shows without solving."""
        for t in self.enforced:
            if not self.hulls(t):
                return f"step {t} is enforced but has no hull"
        if self.enforced and self.enforced[0] == 1:
            # p_1 = p_0 + dt v_0 does not depend on any control.
            p1 = (self.dynamics.A @ self.reference[0])[[0, 2]]
            viol = min(float(h.violation(p1)) for h in self.hulls(1))
            if viol > FEASIBILITY_TOL:
                return (f"the position at step 1 is fixed by x_0 to ({p1[0]:.3f}, {p1[1]:.3f}), "
                        f"{viol:.3g} m outside every hull of step 1")
        rows = self.rules.rows(self.n_steps)
        at_start = rows.step == 0  # x_0 is given: its rows hold or nothing can help
        if at_start.any():
            viol = rows.violations(self.reference)[at_start]
            if viol.max() > FEASIBILITY_TOL:
                name = rows.names[int(rows.rule[at_start][np.argmax(viol)])]
                speed = float(np.hypot(self.reference[0, 1], self.reference[0, 3]))
                return f"{name} is broken at step 0: the start state x_0 (speed {speed:.2f} m/s) breaks it by {viol.max():.3g}"
        return None

    def hulls(self, t: int) -> tuple[Hull, ...]:
        return self.natset.steps[t]

    def objective(self, x: np.ndarray, u: np.ndarray) -> float:
        """The cost recomputed from a trajectory (never the solver's own number)."""
        return float(((x - self.reference) ** 2).sum() + self.gamma * (u**2).sum())

    @cached_property
    def qp(self) -> "SequenceQP":
        return SequenceQP(self)


@dataclass
class ProjectionResult:
    status: Status
    objective: float  # recomputed from states and controls; nan without a trajectory
    lower_bound: float
    gap: float  # (objective - lower_bound) / max(|objective|, GAP_FLOOR)
    solve_seconds: float
    nodes: int
    states: np.ndarray | None  # (Ta + 1, 4)
    controls: np.ndarray | None  # (Ta, 2)
    hulls: dict[int, int] = field(default_factory=dict)  # enforced step -> chosen hull
    formulation: str = ""
    message: str = ""
    stats: dict = field(default_factory=dict)  # solver figures beyond the common ones (SCIP's, per plugin)

    def __post_init__(self):
        self.status = Status(self.status)
        if self.states is not None and not self.status.has_trajectory:
            raise ValueError(f"a result of status {self.status} carries a trajectory")

    def summary(self) -> dict:
        """Plain figures, JSON-ready: a non-finite number (no trajectory, no bound) is None."""
        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "status": self.status.value, "objective": num(self.objective), "lower_bound": num(self.lower_bound),
            "gap": num(self.gap), "solve_seconds": round(self.solve_seconds, 4), "nodes": self.nodes,
            "formulation": self.formulation, "message": self.message,
        }


def gap_scale(objective: float) -> float:
    """What a relative gap is relative to: |objective|, but at least GAP_FLOOR, so that near a
    zero cost the gap is absolute (in cost units) instead of dividing by almost nothing."""
    return max(abs(objective), GAP_FLOOR)


def relative_gap(objective: float, bound: float) -> float:
    if not np.isfinite(objective):
        return float("inf")
    return max(objective - bound, 0.0) / gap_scale(objective)


def chosen_hulls(problem: ProjectionProblem, x: np.ndarray) -> dict[int, int]:
    """For each enforced step, the hull the trajectory is deepest inside."""
    out = {}
    for t in problem.enforced:
        viol = [hull.violation(x[t, [0, 2]]) for hull in problem.hulls(t)]
        out[t] = int(np.argmin(viol))
    return out


@dataclass(frozen=True)
class QPSolution:
    ok: bool
    objective: float  # primal objective (including the constant), inf when infeasible
    bound: float  # a lower bound: the dual objective (weak duality)
    x: np.ndarray | None
    u: np.ndarray | None
    status: str
    pull: np.ndarray | None = None  # (N + 1, 2): G_t' lambda_t, the polygon multipliers summed per step
    warm: tuple | None = field(default=None, repr=False)  # what a related solve can start from
    # Positions (N + 1, 2) of the Lagrangian's minimiser at the multipliers behind `bound`: the
    # centre of the bound's exact quadratic growth (the optimum itself, up to the tolerance).
    center: np.ndarray | None = None


def _upper_band(P: sp.spmatrix, u: int) -> np.ndarray:
    """LAPACK's upper banded storage of a symmetric matrix: ab[u + i - j, j] = P[i, j], i <= j."""
    n = P.shape[0]
    ab = np.zeros((u + 1, n))
    for k in range(u + 1):
        d = P.diagonal(k)  # empty when k >= n: a short horizon
        ab[u - k, n - len(d):] = d
    return ab


@dataclass(frozen=True)
class CostStructure:
    """What the positions-only QP's cost is apart from the reference: the maps from the positions
    p_0 .. p_{N+1} (one coordinate) to p_1..p_N, v_1..v_N and u_0..u_{N-1}, the Hessian over the free
    positions p_2.. (upper triangle, both coordinates interleaved), its banded Cholesky factor and
    the position covariance. It depends on the horizon, the dynamics and gamma only, so every
    problem of one shape shares it (the grid's cells, an online projector's successive calls)."""

    Ep: sp.csc_matrix
    Ev: sp.csc_matrix
    Eu: sp.csc_matrix
    P: sp.csc_matrix
    band: np.ndarray  # P in LAPACK's upper banded storage
    factor: np.ndarray  # its banded Cholesky factor
    covariance: np.ndarray  # (N + 1, 2, 2), see SequenceQP.position_covariance


@lru_cache(maxsize=16)
def cost_structure(n_steps: int, dt: float, mass: float, gamma: float) -> CostStructure:
    N, n = n_steps, n_steps + 2
    Ep = sp.eye(N, n, k=1, format="csc")
    Ev = ((sp.eye(N, n, k=2) - sp.eye(N, n, k=1)) / dt).tocsc()
    Eu = (mass * (sp.eye(N, n, k=2) - 2 * sp.eye(N, n, k=1) + sp.eye(N, n)) / dt**2).tocsc()
    Hfull = (Ep.T @ Ep + Ev.T @ Ev + gamma * Eu.T @ Eu).tocsc()
    free = slice(2, n)
    # Clarabel reads only the upper triangle of P.
    P = sp.triu(sp.kron(2.0 * Hfull[free, free], sp.eye(2), format="csc"), format="csc")
    band = _upper_band(P, 4)
    qp = BandedQP(band, np.zeros(P.shape[0]))
    covariance = np.zeros((N + 1, 2, 2))
    covariance[2:] = 2.0 * qp.inverse_blocks()[:-1]  # the cost's Hessian is P / 2
    for a in (band, qp.factor, covariance):
        a.setflags(write=False)  # shared between problems
    return CostStructure(Ep, Ev, Eu, P, band, qp.factor, covariance)


class LazyRuleRows:
    """The rules' rows in the QP's deviation variables, active only once some solution broke
    them. The rules are the same at every node, so a row activated once stays active for every
    later solve of the problem; a QP with fewer rows is a relaxation, so its bound holds, and no
    solution leaves `SequenceQP.solve` while it breaks a row (it is solved again with the row).
    A limit the trajectory keeps far from costs one check per solve instead of its rows.

    pos . p_t + vel . v_t <= rhs with v_t = (p_{t+1} - p_t) / dt is
    (pos - vel / dt) . p_t + (vel / dt) . p_{t+1} <= rhs. A row of state 1 touches only p_2 (p_1
    is fixed): a one-block row. A row of state 0 touches nothing free
    (`ProjectionProblem.structural_infeasibility` checks it)."""

    TOL = 1e-9  # what a solution may break a row by (the interior-point method's own tolerance)

    def __init__(self, rows, anchor: np.ndarray, dt: float):
        keep = rows.step >= 1
        t, a, b = rows.step[keep], rows.pos[keep] - rows.vel[keep] / dt, rows.vel[keep] / dt
        self.t, self.a, self.b = t, a, b
        # A row joins with the rest of its rule's rows at its state (a speed polygon, a stop line's rows).
        self.group = t * (int(rows.rule.max(initial=0)) + 1) + rows.rule[keep]
        self.rhs = rows.rhs[keep] - np.einsum("ij,ij->i", a, anchor[t]) - np.einsum("ij,ij->i", b, anchor[t + 1])
        self.active = np.zeros(0, dtype=np.int64)  # sorted indices of the active rows
        self._built: tuple | None = None

    def __len__(self) -> int:
        return len(self.rhs)

    def rows(self):
        """(blocks, G, h) of the active one-block rows, and the active pair rows."""
        if self._built is None:
            idx = self.active
            t, a, b, rhs = self.t[idx], self.a[idx], self.b[idx], self.rhs[idx]
            one = t == 1
            self._built = (np.zeros(one.sum(), dtype=np.int64), b[one], rhs[one],
                           PairRows(t[~one] - 2, np.hstack([a[~one], b[~one]]), rhs[~one]))
        return self._built

    def activate_broken(self, w: np.ndarray) -> bool:
        """Activate the rows the deviations w (p_2..p_{N+1}) break; True if there were any."""
        if not len(self.rhs):
            return False
        d = np.vstack([np.zeros((2, 2)), w.reshape(-1, 2)])  # deviations of p_0..p_{N+1}; p_0, p_1 are fixed
        viol = np.einsum("ij,ij->i", self.a, d[self.t]) + np.einsum("ij,ij->i", self.b, d[self.t + 1]) - self.rhs
        viol[self.active] = 0.0  # the solver's own tolerance on the rows it had
        broken = np.flatnonzero(viol > self.TOL)
        if not len(broken):
            return False
        # The whole polygon of each broken row's rule and state: its neighbours are next.
        groups = np.unique(self.group[broken])
        self.active = np.union1d(self.active, np.flatnonzero(np.isin(self.group, groups)))
        self._built = None
        return True

    def carry(self, z: np.ndarray, was: np.ndarray, floor: float) -> np.ndarray:
        """Multipliers z of the rows that were active (`was`) for the rows active now; rows
        activated since start from `floor`."""
        out = np.full(len(self.active), floor)
        if len(was):
            where = np.empty(len(self.rhs), dtype=np.int64)
            where[self._order(self.active)] = np.arange(len(self.active))
            out[where[self._order(was)]] = z
        return out

    def _order(self, idx: np.ndarray) -> np.ndarray:
        """Row indices in the order `rows` lays them out: one-block rows first."""
        return np.concatenate([idx[self.t[idx] == 1], idx[self.t[idx] != 1]])


class SequenceQP:
    """The QP with the position at chosen steps constrained to chosen polygons, in positions only.

    The double integrator is flat in its position: with p_0, p_1 = p_0 + dt v_0 fixed by x_0, the
    positions p_2 .. p_{N+1} determine every velocity v_t = (p_{t+1} - p_t) / dt and control
    u_t = M (v_{t+1} - v_t) / dt. So the QP has no equality constraints at all, a banded Hessian
    and one polygon row block per constrained step: a KKT system less than half the size of the
    state-and-control form. Variables are deviations from the reference positions (extended to
    N + 1 by its last velocity), so the objective has a small constant and the solver's relative
    tolerances act on the cost itself.
    """

    def __init__(self, problem: ProjectionProblem):
        self.problem = problem
        N, dyn = problem.n_steps, problem.dynamics
        self.N = N
        ref = problem.reference
        pos = ref[:, [0, 2]]
        self._anchor = np.vstack([pos, pos[-1] + dyn.dt * ref[-1, [1, 3]]])  # (N + 2, 2)
        self._anchor[1] = pos[0] + dyn.dt * ref[0, [1, 3]]  # p_1 is fixed by x_0
        self.structure = cs = cost_structure(N, float(dyn.dt), float(dyn.mass), float(problem.gamma))
        Ep, Ev, Eu = cs.Ep, cs.Ev, cs.Eu
        self.P = cs.P
        free = slice(2, N + 2)
        g = problem.gamma
        # Residuals of the anchor trajectory against the reference, one column per coordinate.
        a = self._anchor
        rp, rv = Ep @ a - pos[1:], Ev @ a - ref[1:, [1, 3]]
        ru = Eu @ a
        self.q = 2.0 * (Ep[:, free].T @ rp + Ev[:, free].T @ rv + g * Eu[:, free].T @ ru).ravel()
        self.const = float((rp**2).sum() + (rv**2).sum() + g * (ru**2).sum())
        self._banded = BandedQP(cs.band, self.q, cs.factor)
        self._rules = LazyRuleRows(problem.rules.rows(N), self._anchor, float(dyn.dt))
        self._box = None
        if problem.u_max is not None:
            # |u| <= u_max on each component: u = Eu_free w + Eu a, per coordinate.
            U = sp.kron(Eu[:, free], sp.eye(2)).tocoo()
            self._box = (sp.vstack([U, -U]).tocoo(), np.concatenate([problem.u_max - ru.ravel(), problem.u_max + ru.ravel()]))

    def solve(self, constraints: dict[int, tuple[np.ndarray, np.ndarray]], cutoff: float = np.inf,
              warm: QPSolution | None = None) -> QPSolution:
        """Solve with y_t in {G y <= h} for each (t: (G, h)) of `constraints`.

        With a finite cutoff the solve may stop early with status "cutoff" once its lower bound
        reaches it (then only `bound` is meaningful). `warm`: the solution of a related problem
        (a parent node) to start from; multipliers carry over where a step keeps its polygon.
        """
        p1 = self._anchor[1]
        if 1 in constraints and (constraints[1][0] @ p1 - constraints[1][1]).max() > FEASIBILITY_TOL:
            return QPSolution(False, float("inf"), float("inf"), None, None, "PrimalInfeasible")
        steps = sorted(t for t in constraints if t >= 2)  # p_1 is a constant, checked above
        if self._box is None:
            sol = self._solve_banded(constraints, steps, cutoff, warm)
            if sol is not None:
                return sol
        return self._solve_clarabel(constraints, steps)

    def position_covariance(self) -> np.ndarray:
        """(N + 1, 2, 2): for each step, the inverse of what moving its position alone costs per
        unit (the position block of the cost Hessian's inverse); zero at steps 0 and 1, which
        x_0 fixes. Shared, read-only."""
        return self.structure.covariance

    def _rows(self, constraints, steps):
        """All polygon rows, step by step: normals, right-hand sides in deviation variables, the
        step of each row and the number of rows per step."""
        polygons = [constraints[t][0] for t in steps]
        counts = np.array([len(G) for G in polygons], dtype=int)
        G = np.concatenate(polygons) if steps else np.zeros((0, 2))
        h = np.concatenate([constraints[t][1] for t in steps]) if steps else np.zeros(0)
        row_step = np.repeat(np.array(steps, dtype=int), counts)
        return polygons, G, h - np.einsum("ij,ij->i", G, self._anchor[row_step]), row_step, counts

    def _solve_banded(self, constraints, steps, cutoff, warm) -> QPSolution | None:
        """The structured interior-point path (no control box); None if it did not converge.
        Rows: the polygons', then the rules' active rows (`LazyRuleRows`): a solution that breaks
        a rule row not yet active activates it and is solved again, from where it stopped."""
        polygons, G, h, row_step, counts = self._rows(constraints, steps)
        m = len(h)
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(int)
        ids = np.zeros(self.N + 2, dtype=np.int64)  # which polygon each step has (0: none)
        ids[steps] = [id(P) for P in polygons]
        start = None
        if warm is not None and warm.warm is not None:
            w, z_prev, ids_prev, offsets_prev, on_prev = warm.warm
            # A step that keeps its polygon keeps its multipliers; a new polygon starts from scratch.
            keep = np.repeat(ids_prev[steps] == ids[steps], counts)
            src = np.repeat(offsets_prev[steps] - offsets, counts) + np.arange(m)
            z0 = np.where(keep, z_prev[np.where(keep, src, 0)], WARM_FLOOR) if m else z_prev[:0]
            start = (w, z0, z_prev[len(z_prev) - len(on_prev):], on_prev)
        while True:
            on = self._rules.active
            if start is not None:
                w, z0, z_rules, on_prev = start
                start = (w, np.concatenate([z0, self._rules.carry(z_rules, on_prev, WARM_FLOOR)]))
            rb, rG, rh, pairs = self._rules.rows()
            try:
                res = self._banded.solve(np.concatenate([row_step - 2, rb]), np.vstack([G, rG]), np.concatenate([h, rh]),
                                         cutoff - self.const, warm=start, floor=WARM_FLOOR, offset=self.const,
                                         pairs=pairs)
            except np.linalg.LinAlgError:  # an infeasible QP drives the multipliers to overflow: Clarabel decides
                return None
            bound = res.bound + self.const
            if res.status == "cutoff":  # a bound with fewer rows is a bound all the same
                return QPSolution(True, float("inf"), bound, None, None, "cutoff")
            if res.status != "solved":
                return None
            if not self._rules.activate_broken(res.x):
                break
            start = (res.x, res.z[:m], res.z[m:], on)
        x, u = self._trajectory(res.x.reshape(self.N, 2))
        obj = self.problem.objective(x, u)
        pull = self._per_step(row_step, G, res.z[:m])
        step_offsets = np.zeros(self.N + 2, dtype=int)
        step_offsets[steps] = offsets
        center = self._anchor[:-1].copy()
        center[2:] += res.center.reshape(self.N, 2)[:-1]
        return QPSolution(True, obj, min(bound, obj), x, u, "Solved", pull, (res.x, res.z, ids, step_offsets, on), center)

    def _solve_clarabel(self, constraints, steps) -> QPSolution:
        """Clarabel, with the rules' rows activated as in `_solve_banded`."""
        while True:
            sol, w = self._clarabel_once(constraints, steps)
            if w is None or not self._rules.activate_broken(w):
                return sol

    def _clarabel_once(self, constraints, steps) -> tuple[QPSolution, np.ndarray | None]:
        _, G, h, row_step, _ = self._rows(constraints, steps)
        m, col = len(h), 2 * (row_step - 2)
        rows, cols, vals, rhs = [np.arange(m), np.arange(m)], [col, col + 1], [G[:, 0], G[:, 1]], [h]
        rb, rG, rh, pairs = self._rules.rows()
        at = m
        for block, F, f in ((rb, rG, rh), (pairs.block, pairs.F, pairs.f)):
            r = np.arange(at, at + len(f))
            for k in range(F.shape[1]):
                rows.append(r)
                cols.append(2 * block + k)
                vals.append(F[:, k])
            rhs.append(f)
            at += len(f)
        if self._box is not None:
            box, brhs = self._box
            rows.append(box.row + at)
            cols.append(box.col)
            vals.append(box.data)
            rhs.append(brhs)
        b = np.concatenate(rhs)
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(len(b), 2 * self.N))
        cones = [clarabel.NonnegativeConeT(len(b))] if len(b) else []
        sol = clarabel.DefaultSolver(self.P, self.q, A, b, cones, _SETTINGS).solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return QPSolution(False, float("inf"), float("inf") if "Infeasible" in status else -float("inf"), None, None,
                              status), None
        w = np.asarray(sol.x)
        x, u = self._trajectory(w.reshape(self.N, 2))
        obj = self.problem.objective(x, u)
        bound = min(float(sol.obj_val_dual) + self.const, obj)
        pull = self._per_step(row_step, G, np.maximum(np.asarray(sol.z)[:m], 0.0))
        return QPSolution(True, obj, bound, x, u, status, pull, center=x[:, [0, 2]]), w

    def _per_step(self, row_step: np.ndarray, G: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(N + 1, 2): G_t' z_t, each step's polygon multipliers summed into one vector."""
        return np.column_stack([np.bincount(row_step, G[:, k] * z, self.N + 1) for k in (0, 1)])

    def _trajectory(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States x_0..x_N and controls from the position deviations w of p_2..p_{N+1}."""
        p = self._anchor.copy()
        p[2:] += w
        dyn = self.problem.dynamics
        v = np.diff(p, axis=0) / dyn.dt  # v_0 .. v_N
        u = dyn.mass * np.diff(v, axis=0) / dyn.dt  # u_0 .. u_{N-1}
        x = np.column_stack([p[:-1, 0], v[:, 0], p[:-1, 1], v[:, 1]])
        return x, u

    def solve_sequence(self, hulls: dict[int, int]) -> QPSolution:
        p = self.problem
        return self.solve({t: (p.hulls(t)[j].G, p.hulls(t)[j].h) for t, j in hulls.items()})

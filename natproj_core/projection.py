"""The projection problem (DESIGN.md section 1), its result, and the fixed-hull-sequence QP.

    min  sum_t ||x_t - x^a_t||^2 + gamma sum_t ||u_t||^2
    s.t. x_{t+1} = A x_t + B u_t,  x_0 = x^a_0,
         y_t = C x_t in one hull of step t, for every enforced step t = dphi, 2 dphi, ... <= min(T-1, Ta).

With the hull of every enforced step fixed ("a hull sequence") the problem is a sparse convex QP,
solved here with Clarabel; both engines use it for incumbents and for the final trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import clarabel
import numpy as np
import scipy.sparse as sp

from natproj_core.dynamics import DoubleIntegrator
from natproj_core.hulls import Hull
from natproj_core.natset import NatSet

STATUSES = ("optimal", "time_limit", "infeasible", "error")
FEASIBILITY_TOL = 1e-7  # m; a position this close to a hull counts as inside

_SETTINGS = clarabel.DefaultSettings()
_SETTINGS.verbose = False
_SETTINGS.max_threads = 1


@dataclass(frozen=True)
class ProjectionProblem:
    reference: np.ndarray  # (Ta + 1, 4) states x^a_0..x^a_Ta, columns [px, vx, py, vy]
    natset: NatSet
    frame_skip: int = 1
    gamma: float = 0.1
    dynamics: DoubleIntegrator = DoubleIntegrator()
    u_max: float | None = None  # optional box |u_i| <= u_max on each control component

    def __post_init__(self):
        ref = np.asarray(self.reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != 4 or len(ref) < 2:
            raise ValueError(f"reference must be (Ta + 1, 4) with Ta >= 1, got shape {ref.shape}")
        if not np.isfinite(ref).all():
            raise ValueError("reference has non-finite values")
        if self.frame_skip < 1:
            raise ValueError(f"frame skip must be >= 1, got {self.frame_skip}")
        object.__setattr__(self, "reference", ref)

    @property
    def n_steps(self) -> int:
        """Ta: controls u_0..u_{Ta-1}, states x_0..x_Ta."""
        return len(self.reference) - 1

    @cached_property
    def enforced(self) -> tuple[int, ...]:
        last = min(self.natset.horizon - 1, self.n_steps)
        return tuple(range(self.frame_skip, last + 1, self.frame_skip))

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
    status: str  # one of STATUSES
    objective: float  # recomputed from states and controls; nan without a trajectory
    lower_bound: float
    gap: float  # (objective - lower_bound) / max(|objective|, 1e-9)
    solve_seconds: float
    nodes: int
    states: np.ndarray | None  # (Ta + 1, 4)
    controls: np.ndarray | None  # (Ta, 2)
    hulls: dict[int, int] = field(default_factory=dict)  # enforced step -> chosen hull
    formulation: str = ""
    message: str = ""

    def summary(self) -> dict:
        """Plain figures, JSON-ready: a non-finite number (no trajectory, no bound) is None."""
        def num(v: float) -> float | None:
            return float(v) if np.isfinite(v) else None

        return {
            "status": self.status, "objective": num(self.objective), "lower_bound": num(self.lower_bound),
            "gap": num(self.gap), "solve_seconds": round(self.solve_seconds, 4), "nodes": self.nodes,
            "formulation": self.formulation, "message": self.message,
        }


def relative_gap(objective: float, bound: float) -> float:
    if not np.isfinite(objective):
        return float("inf")
    return max(objective - bound, 0.0) / max(abs(objective), 1e-9)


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


class SequenceQP:
    """The sparse QP with the position at chosen steps constrained to chosen polygons.

    Variables z = [x_1 .. x_N, u_0 .. u_{N-1}]; x_0 is fixed to the reference's first state.
    """

    def __init__(self, problem: ProjectionProblem):
        self.problem = problem
        N, dyn = problem.n_steps, problem.dynamics
        self.N = N
        self.nx, self.nu = 4 * N, 2 * N
        ref = problem.reference
        self.P = sp.block_diag([2.0 * sp.eye(self.nx), 2.0 * problem.gamma * sp.eye(self.nu)], format="csc")
        self.q = np.concatenate([-2.0 * ref[1:].ravel(), np.zeros(self.nu)])
        self.const = float((ref[1:] ** 2).sum())
        # Dynamics: x_{t+1} - A x_t - B u_t = 0 (t = 0: right-hand side A x_0).
        A, B = dyn.A, dyn.B
        eye_x = sp.eye(self.nx)
        shift = sp.kron(sp.eye(N, k=-1), A)  # x_t feeds x_{t+1}
        eq = sp.hstack([eye_x - shift, -sp.kron(sp.eye(N), B)]).tocoo()
        self._eq = (eq.row, eq.col, eq.data)
        self.beq = np.zeros(self.nx)
        self.beq[:4] = A @ ref[0]
        rows, rhs = [], []
        if problem.u_max is not None:
            box = sp.hstack([sp.csr_matrix((2 * self.nu, self.nx)), sp.vstack([sp.eye(self.nu), -sp.eye(self.nu)])])
            rows.append(box)
            rhs.append(np.full(2 * self.nu, problem.u_max))
        self.box_rows = sp.vstack(rows, format="csc") if rows else None
        self.box_rhs = np.concatenate(rhs) if rhs else np.zeros(0)

    def solve(self, constraints: dict[int, tuple[np.ndarray, np.ndarray]]) -> QPSolution:
        """Solve with y_t in {G y <= h} for each (t: (G, h)) of `constraints`."""
        # One COO assembly for all rows: per-row scipy blocks would cost more than the solve.
        n_var = self.nx + self.nu
        rows, cols, vals, rhs = [self._eq[0]], [self._eq[1]], [self._eq[2]], [self.beq]
        r0 = self.nx
        for t, (G, h) in sorted(constraints.items()):
            m = len(G)
            r = np.arange(r0, r0 + m)
            rows += [r, r]
            cols += [np.full(m, 4 * (t - 1)), np.full(m, 4 * (t - 1) + 2)]
            vals += [G[:, 0], G[:, 1]]
            rhs.append(h)
            r0 += m
        if self.box_rows is not None:
            box = self.box_rows.tocoo()
            rows.append(box.row + r0)
            cols.append(box.col)
            vals.append(box.data)
            rhs.append(self.box_rhs)
            r0 += box.shape[0]
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, n_var))
        b = np.concatenate(rhs)
        cones = [clarabel.ZeroConeT(self.nx)]
        if r0 > self.nx:
            cones.append(clarabel.NonnegativeConeT(r0 - self.nx))
        solver = clarabel.DefaultSolver(self.P, self.q, A, b, cones, _SETTINGS)
        sol = solver.solve()
        status = str(sol.status)
        if status not in ("Solved", "AlmostSolved"):
            return QPSolution(False, float("inf"), float("inf") if "Infeasible" in status else -float("inf"), None, None, status)
        z = np.asarray(sol.x)
        x = np.vstack([self.problem.reference[0], z[: self.nx].reshape(self.N, 4)])
        u = z[self.nx:].reshape(self.N, 2)
        obj = self.problem.objective(x, u)
        bound = min(float(sol.obj_val_dual) + self.const, obj)
        return QPSolution(True, obj, bound, x, u, status)

    def solve_sequence(self, hulls: dict[int, int]) -> QPSolution:
        p = self.problem
        return self.solve({t: (p.hulls(t)[j].G, p.hulls(t)[j].h) for t, j in hulls.items()})


def brute_force(problem: ProjectionProblem) -> tuple[float, dict[int, int]]:
    """Every hull sequence, one QP each: the reference answer for tests on tiny instances."""
    import itertools

    steps = problem.enforced
    best, arg = float("inf"), {}
    for combo in itertools.product(*[range(len(problem.hulls(t))) for t in steps]):
        seq = dict(zip(steps, combo))
        sol = problem.qp.solve_sequence(seq)
        if sol.ok and sol.objective < best:
            best, arg = sol.objective, seq
    return best, arg

"""The planar double integrator: state [px, vx, py, vy], control [Fx, Fy]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from natproj_core.projection import defaults


@dataclass(frozen=True)
class DoubleIntegrator:
    dt: float = defaults.DT
    mass: float = defaults.MASS

    @property
    def A(self) -> np.ndarray:
        a = np.array([[1.0, self.dt], [0.0, 1.0]])
        return np.kron(np.eye(2), a)

    @property
    def B(self) -> np.ndarray:
        b = np.array([[0.0], [self.dt / self.mass]])
        return np.kron(np.eye(2), b)

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States x_0..x_N for controls u_0..u_{N-1}."""
        x = np.empty((len(u) + 1, 4))
        x[0] = x0
        A, B = self.A, self.B
        for t, ut in enumerate(u):
            x[t + 1] = A @ x[t] + B @ ut
        return x

    def residual(self, x: np.ndarray, u: np.ndarray) -> float:
        """max |x_{t+1} - A x_t - B u_t|: how far a trajectory is from obeying the dynamics."""
        if len(u) == 0:
            return 0.0
        return float(np.abs(x[1:] - x[:-1] @ self.A.T - u @ self.B.T).max())

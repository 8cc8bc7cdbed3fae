"""The UR10e integrated with Pinocchio's ABA from Python.

Like the UR controller in direct-torque mode, the plant adds g(q) to the commanded
torque; it does so at every internal step, from the plant's own state. Integration:
``semi-implicit-euler`` (symplectic: v += h a(q, v); q += h v, the default),
``explicit-euler`` (q += h v; v += h a(q, v), Exudyn's ExplicitEuler) or ``rk4`` (classic
Runge-Kutta 4), with a = aba(q, v, tau + g(q)) and the internal step h dividing the
communication step. ``tau_applied`` is tau + g(q) at the start of the step.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from twin.component import Component, ComponentError
from twin.model import RobotModel

INTEGRATORS = ("semi-implicit-euler", "explicit-euler", "rk4")


class PinocchioPlant(Component):
    name = "pinocchio"

    def __init__(
        self,
        robot: RobotModel,
        q0: np.ndarray,
        v0: np.ndarray | None = None,
        internal_step: float = 0.001,
        integrator: str = "semi-implicit-euler",
    ) -> None:
        super().__init__()
        if integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {integrator!r}; choose one of {INTEGRATORS}")
        self.robot = robot
        self.model = robot.model
        self.data = robot.create_data()
        self.h = internal_step
        self.integrator = integrator
        nv = robot.model.nv
        self.q0 = np.array(q0, dtype=float)
        self.v0 = np.zeros(nv) if v0 is None else np.array(v0, dtype=float)
        self.outputs = {"q": self.q0.copy(), "v": self.v0.copy(), "tau_applied": np.zeros(nv)}
        self.inputs = {"tau": np.zeros(nv)}

    def setup(self, t0_ns: int) -> None:
        self._q = self.outputs["q"]
        self._v = self.outputs["v"]
        self._tau_applied = self.outputs["tau_applied"]
        self._tau = self.inputs["tau"]
        self._q[:] = self.q0
        self._v[:] = self.v0

    def _accel(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        g = pin.computeGeneralizedGravity(self.model, self.data, q)
        return pin.aba(self.model, self.data, q, v, tau + g)

    def step(self, t_ns: int, dt_ns: int) -> None:
        n = max(1, round(dt_ns * 1e-9 / self.h))
        h = dt_ns * 1e-9 / n
        q, v, tau = self._q, self._v, self._tau
        self._tau_applied[:] = tau + pin.computeGeneralizedGravity(self.model, self.data, q)
        if self.integrator == "semi-implicit-euler":
            for _ in range(n):
                v += h * self._accel(q, v, tau)
                q += h * v
        elif self.integrator == "explicit-euler":
            for _ in range(n):
                a = self._accel(q, v, tau)
                q += h * v
                v += h * a
        else:
            for _ in range(n):
                q1, v1 = q.copy(), v.copy()
                a1 = self._accel(q1, v1, tau)
                q2, v2 = q1 + 0.5 * h * v1, v1 + 0.5 * h * a1
                a2 = self._accel(q2, v2, tau)
                q3, v3 = q1 + 0.5 * h * v2, v1 + 0.5 * h * a2
                a3 = self._accel(q3, v3, tau)
                q4, v4 = q1 + h * v3, v1 + h * a3
                a4 = self._accel(q4, v4, tau)
                q[:] = q1 + h / 6.0 * (v1 + 2 * v2 + 2 * v3 + v4)
                v[:] = v1 + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            raise ComponentError(f"{self.name} plant state is not finite", t_ns + dt_ns)

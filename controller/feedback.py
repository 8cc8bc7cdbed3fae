"""The 500 Hz feedback law between MPC updates (the paper's eq. for u~).

    u~ = u*_k + Kd (v*_{k+1} - v) + Kp (q*_{k+1} - q)
         + J^T Kp_c (p(q*_{k+1}) - p(q)) + J^T Kd_c (J_{k+1} v*_{k+1} - J v)
    tau = sat(u~, -tau_max, tau_max) - g(q)

J is tool0's translational Jacobian in the base frame (3 x 6), at the measured q. The
plan is read at s = (t - t_mpc) / dt nodes after the MPC call: in ``interpolate`` mode
u* is the plan's torque linearly interpolated at s and x*_{k+1} its state at s + 1; in
``hold`` mode k = floor(s) and the plan's nodes are used as they are (zero-order hold,
the OCP's own discretisation). The command excludes gravity: the robot (and every
plant) adds g(q) back.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from twin_cosim.controller import native
from twin_cosim.controller.mpc import MpcSolution
from twin_cosim.controller.params import MpcParams
from twin_cosim.twin.model import RobotModel

PLAN_MODES = ("interpolate", "hold")
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# np.clip's ufunc, the same values: np.clip reaches it through two Python wrappers, a
# few microseconds at every 500 Hz tick.
_clip = np._core.umath.clip


@dataclass
class FeedbackTerms:
    """Each term of u~ for one evaluation (for tests and diagnostics)."""

    u_ff: np.ndarray
    joint_p: np.ndarray
    joint_d: np.ndarray
    task_p: np.ndarray
    task_d: np.ndarray
    u_tilde: np.ndarray
    u_sat: np.ndarray
    gravity: np.ndarray
    tau: np.ndarray
    p: np.ndarray
    saturated: bool


class FeedbackLaw:
    """Model (robot, gains) plus its own Pinocchio data buffers."""

    def __init__(self, robot: RobotModel, params: MpcParams, mode: str = "interpolate") -> None:
        if mode not in PLAN_MODES:
            raise ValueError(f"unknown plan mode {mode!r}; choose one of {PLAN_MODES}")
        self.robot = robot
        self.mode = mode
        self.Kp, self.Kd = params.Kp, params.Kd
        self.Kp_c, self.Kd_c = np.array(params.Kp_c), np.array(params.Kd_c)
        self.tau_max = robot.tau_max
        self._neg_tau_max = -self.tau_max
        self._buf = np.zeros((5, robot.nq))
        # Its rows, made once: indexing the buffer at every tick makes new views.
        self._rows = tuple(self._buf)
        self._data = robot.create_data()
        self._data_star = robot.create_data()
        self.nq = robot.nq
        self._model, self._fid = robot.model, robot.tool_id
        # tool0's position in each data: views of the memory that pinocchio updates in
        # place (both data live as long as the law), so no per-tick trip through the
        # binding's oMf proxy.
        self._p_meas = self._data.oMf[self._fid].translation
        self._p_plan = self._data_star.oMf[self._fid].translation
        # The compiled ``command`` (controller/cpp/feedback_law.cpp), or None: its own data,
        # the plan copied in once per MpcSolution it is given (by ``command`` or a binding).
        ext = native.module()
        self._compiled = None
        if ext is not None:
            self._compiled = ext.FeedbackCall(
                self._model, self._fid, float(self.Kp), float(self.Kd), self.Kp_c, self.Kd_c,
                self.tau_max, mode == "hold",
            )  # fmt: skip

    def plan_point(self, sol: MpcSolution, t: float) -> tuple[np.ndarray, np.ndarray]:
        """u*_k and x*_{k+1} at time t from the plan."""
        us, xs = sol.us, sol.xs
        n = len(us)
        s = max(0.0, (t - sol.t0) / sol.dt)
        if self.mode == "hold":
            k = min(int(s + 1e-9), n - 1)
            return us[k], xs[k + 1]
        k = min(int(s), n - 1)
        f = min(s - k, 1.0)
        u0, x0 = us[k], xs[k + 1]
        u = u0 + f * (us[min(k + 1, n - 1)] - u0)
        return u, x0 + f * (xs[min(k + 2, n)] - x0)

    def evaluate(self, sol: MpcSolution, t: float, q: np.ndarray, v: np.ndarray) -> FeedbackTerms:
        """Every term of u~ (fresh arrays, for tests and diagnostics)."""
        u_ff, joint_p, joint_d, task_p, task_d, u_tilde, p = self._terms(sol, t, q, v)
        u_sat = _clip(u_tilde, self._neg_tau_max, self.tau_max)
        g = pin.computeGeneralizedGravity(self._model, self._data, q)
        return FeedbackTerms(
            u_ff=u_ff.copy(),
            joint_p=joint_p.copy(),
            joint_d=joint_d.copy(),
            task_p=task_p.copy(),
            task_d=task_d.copy(),
            u_tilde=u_tilde.copy(),
            u_sat=u_sat,
            gravity=g.copy(),
            tau=u_sat - g,
            p=p.copy(),
            saturated=bool(np.any(u_sat != u_tilde)),
        )

    def command(
        self,
        sol: MpcSolution,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray,
        u_sat: np.ndarray,
        p: np.ndarray,
    ) -> bool:
        """The 500 Hz path: tau = sat(u~) - g(q), sat(u~) and tool0's p written into the
        given buffers; returns whether u~ was saturated. The same terms as ``evaluate``
        (one computation, ``_terms``), without allocating the diagnostics."""
        if self._compiled is not None:
            return self._compiled.command(sol, t, q, v, tau, u_sat, p)
        u_tilde = self._terms(sol, t, q, v)[5]
        _clip(u_tilde, self._neg_tau_max, self.tau_max, out=u_sat)
        g = pin.computeGeneralizedGravity(self._model, self._data, q)
        np.subtract(u_sat, g, out=tau)
        p[:] = self._p_meas
        # np.array_equal's answer (a NaN, unequal to itself, counts as saturated) from
        # two six-float lists: a third of its time.
        return u_sat.tolist() != u_tilde.tolist()

    def bind(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray,
        u_sat: np.ndarray,
        p: np.ndarray,
        saturated: np.ndarray,
    ) -> Callable[[MpcSolution, float], bool]:
        """``command`` over buffers given once: ``step(sol, t)`` reads q and v, writes tau,
        sat(u~), p and ``saturated[0]`` (1.0 when u~ was saturated, else 0.0), and returns
        whether tau is finite. A law has one binding (a new one replaces it). Compiled,
        the step is one call into C++ (the kernel's ``step``)."""
        kernel = self.kernel(q, v, tau, u_sat, p, saturated)
        if kernel is not None:
            return kernel.step

        def step(sol: MpcSolution, t: float) -> bool:
            saturated[0] = 1.0 if self.command(sol, t, q, v, tau, u_sat, p) else 0.0
            return math.isfinite(tau @ tau)

        return step

    def kernel(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray,
        u_sat: np.ndarray,
        p: np.ndarray,
        saturated: np.ndarray,
    ):
        """The compiled ``bind`` as the master's kernel, or None on the Python path: plans
        given by ``publish(sol, t_apply_ns)`` (``PlanHolder``'s rule), ``tick(t_ns)`` the
        step at t: 0, 1 when no plan was published, 2 when tau is not finite."""
        if self._compiled is None:
            return None
        self._compiled.bind(q, v, tau, u_sat, p, saturated)
        return self._compiled

    def _terms(self, sol: MpcSolution, t: float, q: np.ndarray, v: np.ndarray):
        """(u_ff, joint_p, joint_d, task_p, task_d, u~, p) in the law's own buffers
        (valid until the next call)."""
        nq = self.nq
        b0, b1, b2, b3, b4 = self._rows
        u_ff, x_star = self.plan_point(sol, t)
        q_star, v_star = x_star[:nq], x_star[nq:]
        # tool0's translational Jacobian at q and q*; each call also places tool0 in its
        # data, which p and p* view.
        m, fid = self._model, self._fid
        J = pin.computeFrameJacobian(m, self._data, q, fid, LWA)[:3]
        J_star = pin.computeFrameJacobian(m, self._data_star, q_star, fid, LWA)[:3]
        p, p_star = self._p_meas, self._p_plan
        joint_p = np.multiply(self.Kp, np.subtract(q_star, q, out=b0), out=b0)
        joint_d = np.multiply(self.Kd, np.subtract(v_star, v, out=b1), out=b1)
        JT = J.T
        task_p = np.dot(JT, self.Kp_c * (p_star - p), out=b2)
        task_d = np.dot(JT, self.Kd_c * (J_star @ v_star - J @ v), out=b3)
        # The same sum, in the same order, as u_ff + joint_d + joint_p + task_p + task_d.
        u_tilde = np.add(u_ff, joint_d, out=b4)
        u_tilde += joint_p
        u_tilde += task_p
        u_tilde += task_d
        return u_ff, joint_p, joint_d, task_p, task_d, u_tilde, p

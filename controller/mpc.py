"""Torque-level MPC: Crocoddyl FDDP over the full rigid-body dynamics.

Per node (Euler, dt = 2.5 ms, N = 20): w_pos |p - p_des|^2 + w_rot |R - R_des|_F^2
+ w_tau |u|^2 + w_v |v|^2 + w_lim_tau Gamma(u) + w_lim_x Gamma(x); terminal
w_pos |p_N - p_des,N|^2. Crocoddyl's quadratic activation is 1/2 |r|^2 and its Euler
integrator multiplies running costs by dt, so every term carries the same 1/2 and the
minimiser is the formula's; ``cost`` below is reported in the formula's units (twice
Crocoddyl's). The rotation term uses the frame-rotation residual log(R_des^T R), with
weight 2 w_rot: |R - R_des|_F^2 = 4 (1 - cos angle) = 2 angle^2 + O(angle^4).

``TorqueMpc`` owns the problem (built once) and its solver; ``solve(t, x)`` sets the
per-node references and warm-starts from the previous solution shifted by the elapsed
time, without rebuilding anything.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import crocoddyl
import numpy as np

from twin_cosim.controller import native
from twin_cosim.controller.mpc_config import MpcConfig
from twin_cosim.controller.params import MpcParams
from twin_cosim.controller.trajectories import PLANES, Trajectory
from twin_cosim.twin.model import RobotModel

_StdVec = crocoddyl.StdVec_VectorXs


@dataclass
class MpcSolution:
    """A plan: nodes at t0 + i dt. Its arrays are its own (the solver's are copied) and
    are never written to after the solve, so a plan held back (a delay) stays as it was."""

    t0: float
    dt: float
    xs: np.ndarray  # (N+1, 2 nq)
    us: np.ndarray  # (N, nu)
    cost: float = 0.0
    iterations: int = 0
    solve_time: float = 0.0
    converged: bool = False
    # CPU time of the solve on the calling thread [s] (Crocoddyl's default single thread
    # solves there): unlike wall time, not stretched by another process holding the core.
    solve_cpu_time: float = 0.0
    # Whether the cost and every control are finite, as the solve found them; None: not
    # known yet (``is_finite`` finds out).
    finite: bool | None = None

    def is_finite(self) -> bool:
        """The cost and every control finite (a plan that is not: the solver's failure)."""
        if self.finite is None:
            self.finite = math.isfinite(self.cost) and bool(np.isfinite(self.us).all())
        return self.finite


class TorqueMpc:
    def __init__(
        self,
        robot: RobotModel,
        trajectory: Trajectory,
        params: MpcParams | None = None,
        config: MpcConfig | None = None,
    ) -> None:
        self.robot = robot
        self.trajectory = trajectory
        self.params = params = params if params is not None else MpcParams()
        self.config = config = config if config is not None else MpcConfig()
        model = robot.model
        self.state = crocoddyl.StateMultibody(model)
        self.actuation = crocoddyl.ActuationModelFull(self.state)
        nq, nv = model.nq, model.nv
        self._pos_res: list = []
        self._rot_res: list = []
        p0, r0 = trajectory.sample(np.zeros(1))
        running = [self._node(p0[0], r0[0], terminal=False) for _ in range(config.horizon)]
        terminal = self._node(p0[0], r0[0], terminal=True)
        x0 = np.zeros(nq + nv)
        self.problem = crocoddyl.ShootingProblem(x0, running, terminal)
        self.problem.nthreads = config.nthreads
        # The compiled path's FDDP is Crocoddyl's, able to reuse a rollout (mpc_call.cpp).
        ext = native.module()
        fddp = crocoddyl.SolverFDDP if ext is None else ext.RolledOutFddp
        self.solver = fddp(self.problem)
        self.solver.th_stop = config.th_stop
        n = config.horizon
        self._node_offsets = config.dt * np.arange(n + 1)
        self._node_index = np.arange(n + 1, dtype=float)
        self.solution: MpcSolution | None = None
        # The trajectory is frozen: whether it turns is known once.
        self._constant_orientation = trajectory.constant_orientation
        self._rot_set: np.ndarray | None = None
        self._views: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])
        self._shift_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # The compiled per-call path over this problem, solver and path (controller/cpp),
        # or None.
        self._compiled = None
        if ext is not None:
            tr = trajectory
            self._compiled = ext.MpcCall(
                self.problem, self.solver, self._pos_res, tr.vertices, tr.duration,
                tr.center, tr.circle_radius, *PLANES[tr.plane], self._node_offsets,
            )  # fmt: skip

    def _node(self, p: np.ndarray, r: np.ndarray, terminal: bool) -> crocoddyl.ActionModelAbstract:
        s, nu, w, robot = self.state, self.actuation.nu, self.params, self.robot
        costs = crocoddyl.CostModelSum(s, nu)
        pos = crocoddyl.ResidualModelFrameTranslation(s, robot.tool_id, p, nu)
        costs.addCost("pos", crocoddyl.CostModelResidual(s, pos), w.w_pos)
        self._pos_res.append(pos)
        if not terminal:
            rot = crocoddyl.ResidualModelFrameRotation(s, robot.tool_id, r, nu)
            costs.addCost("rot", crocoddyl.CostModelResidual(s, rot), 2.0 * w.w_rot)
            self._rot_res.append(rot)
            ctrl = crocoddyl.ResidualModelControl(s, nu)
            costs.addCost("tau", crocoddyl.CostModelResidual(s, ctrl), w.w_tau)
            nq = s.nq
            vel_act = crocoddyl.ActivationModelWeightedQuad(
                np.concatenate([np.zeros(nq), np.ones(s.nv)])
            )
            xres = crocoddyl.ResidualModelState(s, np.zeros(s.nx), nu)
            costs.addCost("v", crocoddyl.CostModelResidual(s, vel_act, xres), w.w_v)
            tau_max = robot.tau_max
            u_bar = crocoddyl.ActivationModelQuadraticBarrier(
                crocoddyl.ActivationBounds(-tau_max, tau_max)
            )
            costs.addCost("lim_tau", crocoddyl.CostModelResidual(s, u_bar, ctrl), w.w_lim_tau)
            x_lo = np.concatenate([robot.q_min, -robot.v_max])
            x_hi = np.concatenate([robot.q_max, robot.v_max])
            x_bar = crocoddyl.ActivationModelQuadraticBarrier(
                crocoddyl.ActivationBounds(x_lo, x_hi)
            )
            costs.addCost("lim_x", crocoddyl.CostModelResidual(s, x_bar, xres), w.w_lim_x)
        dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(s, self.actuation, costs)
        return crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else self.config.dt)

    def _solver_views(self, resized: bool) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """numpy views of the solver's xs and us, element by element. The binding makes a
        view per element at each access (0.45 us each, 19 us for the 41 of a plan; a
        single access costs ~20 us just after a solve, caches cold), while the solver
        keeps its vectors where they are: it copies each accepted step into them and
        reallocates them only in ``resizeData``, which its ``solve`` calls when the
        problem ``is_updated`` (nodes changed; nothing here does that). So the views are
        made once, and again after a solve that found the problem updated."""
        if resized or not self._views[0]:
            self._views = list(self.solver.xs), list(self.solver.us)
        return self._views

    def _set_references(self, t: float) -> None:
        p = self.trajectory.positions(t + self._node_offsets)
        for res, p_i in zip(self._pos_res, p):
            res.reference = p_i
        # A constant orientation was set when the nodes were built: nothing to do.
        if not self._constant_orientation:
            self._set_rotations(t)

    def _set_rotations(self, t: float) -> None:
        _, r = self.trajectory.sample(t + self._node_offsets)
        if self._rot_set is None or not np.array_equal(self._rot_set, r[: len(self._rot_res)]):
            for res, r_i in zip(self._rot_res, r):
                res.reference = r_i
            self._rot_set = np.array(r[: len(self._rot_res)])

    def _shift_weights(self, shift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i0, i0 + 1, frac) reading node i of the shifted controls between nodes i0 and
        i0 + 1 (the last held). The shift is the MPC's period over dt at every call, up to
        the rounding of t (a dozen distinct floats over a 30 s run), so the weights are
        computed once per distinct value."""
        cached = self._shift_cache.get(shift)
        if cached is None:
            n = self.config.horizon
            s = np.minimum(self._node_index[:n] + shift, n - 1)
            i0 = np.minimum(s.astype(int), n - 2)
            cached = (i0, i0 + 1, (s - i0)[:, None])
            if len(self._shift_cache) < 64:
                self._shift_cache[shift] = cached
        return cached

    def _warm_start(self, t: float, x: np.ndarray) -> tuple[list, list]:
        sol = self.solution
        n = self.config.horizon
        if sol is None:
            # First call: hold the measured state, gravity-compensating torque.
            u0 = self.problem.runningModels[0].quasiStatic(self.problem.runningDatas[0], x)
            return [x.copy() for _ in range(n + 1)], [u0.copy() for _ in range(n)]
        # Shift the previous controls by the elapsed time (linear between nodes, last held),
        # then roll them out from the measured state: a dynamically feasible guess.
        i0, i1, frac = self._shift_weights((t - sol.t0) / sol.dt)
        u0 = sol.us[i0]
        # Converted to Crocoddyl's vector type once: the rollout and the solve would each
        # convert a list again.
        us = _StdVec()
        us.extend(u0 + frac * (sol.us[i1] - u0))
        # (Shifting the states too, without the rollout, measured: ~2x the iterations and a
        # p99 solve of 40-55 ms on a 5 s hexagon.)
        return self.problem.rollout(us), us

    def solve(self, t: float, x: np.ndarray) -> MpcSolution:
        """One MPC call at time t from measured state x = [q; v]."""
        if self._compiled is not None and self.solution is not None:
            return self._solve_compiled(t, x)
        self._set_references(t)
        self.problem.x0 = x
        xs, us = self._warm_start(t, x)
        # Read before the solve, which resizes the solver's vectors if it is set.
        resized = self.problem.is_updated
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        converged = self.solver.solve(xs, us, self.config.max_iter, self.solution is not None)
        elapsed = time.perf_counter() - t_start
        cpu = time.thread_time() - cpu_start
        # Crocoddyl's ``iter`` is the index of the last iteration: on convergence it
        # returns from inside iteration ``iter``, so iter + 1 Newton steps were taken.
        steps = int(self.solver.iter) + (1 if converged else 0)
        xs_views, us_views = self._solver_views(resized)
        sol = MpcSolution(
            t0=t,
            dt=self.config.dt,
            # Copies: the solver's vectors change in place at its next solve.
            xs=np.array(xs_views),
            us=np.array(us_views),
            cost=2.0 * self.solver.cost,
            iterations=steps,
            solve_time=elapsed,
            converged=bool(converged),
            solve_cpu_time=cpu,
        )
        self.solution = sol
        return sol

    def _solve_compiled(self, t: float, x: np.ndarray) -> MpcSolution:
        """``solve``'s warm-started call in C++ (controller/cpp/mpc_call.cpp): references,
        x0, the shifted controls rolled out, FDDP, the plan copied out; the same plans.
        Its ``solve_time`` spans the rollout, whose node evaluations FDDP then reuses
        instead of repeating them (the Python path's solve repeats them inside)."""
        last = self.solution
        if not self._constant_orientation:
            self._set_rotations(t)
        xs, us, cost, it, converged, elapsed, cpu, finite = self._compiled.solve(
            t, x, last.us, (t - last.t0) / last.dt, self.config.max_iter
        )
        self._views = ([], [])  # the solver's vectors were read in C++
        sol = MpcSolution(
            t0=t,
            dt=self.config.dt,
            xs=xs,
            us=us,
            cost=2.0 * cost,
            iterations=int(it) + (1 if converged else 0),
            solve_time=elapsed,
            converged=bool(converged),
            solve_cpu_time=cpu,
            finite=finite,
        )
        self.solution = sol
        return sol

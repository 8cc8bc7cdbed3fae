"""The UR10e as an Exudyn kinematic tree, stepped with Exudyn's explicit solver.

The tree is made with ``exudyn.robotics`` (``Robot``, ``RobotLink``,
``CreateKinematicTree``) from ``RobotModel.kinematic_tree()``: one ``Rz`` link per joint,
the joint placement as the link's ``preHT``, mass, CoM and inertia about the CoM in the
joint frame, the base at the identity (the first placement carries the whole base
transform, so Exudyn's ``CreateKinematicTree`` dropping a base rotation cannot bite).
Each row's ``armature`` (reflected rotor inertia, added to M's diagonal as Pinocchio does)
is an ``ObjectGenericODE2`` with a constant diagonal mass matrix on the tree's node.

Integration (Exudyn's ``MainSolverExplicit``, no step-size control), with a = M(q)^-1
(tau - c(q, v)) computed by Exudyn, the internal step h dividing the communication step:
``explicit-euler`` (Exudyn ``ExplicitEuler``) or ``rk4`` (``RK44``, the default), the
formulas of ``twin.integrators``. Exudyn has no semi-implicit (symplectic) Euler: that
scheme is not offered here.

Gravity. Like the UR controller, the plant adds g(q) to the command at every internal
step, from its own state, and gravity acts on the arm: M a + c + g(q) = tau + g(q), which
is M a + c = tau at every stage of every scheme. So the simulated tree carries zero
gravity and the command alone as its ``jointForceVector``: the compensation holds exactly
at every Runge-Kutta stage, inside Exudyn, with no g(q) computed for the dynamics (as
PinocchioPlant's aba(q, v, tau + g(q)) with gravity does, to rounding). ``tau_applied``
(tau + g(q) at the start of the step) takes g(q) from Exudyn too: from a second copy of
the tree *with* the model's gravity (the "probe", never integrated), g(q) = -(its ODE2
right-hand side at q, v = 0, no torque). The probe also gives the mass matrix
(``mass_matrix``) and the tool0 pose (Exudyn ``SensorKinematicTree``, ``tool_pose``).

Friction (optional, ``twin.friction``). Inside an explicit scheme the smoothed Coulomb
term is unstable: its slope b_c / v_eps (~0.4e3-1e4 N m s/rad) is far beyond the explicit
limit ~2 M_ii / h (~200 N m s/rad with the default armature at h = 1 ms). So the friction
torque of each internal step is computed implicitly and then *held* over Exudyn's
explicit step: from the step's start (q, v), with M(q) and tau - c(q, v) from the
simulated tree, solve the implicit-Euler step M (v* - v) = h (tau - c + tau_f(v*))
(``twin.friction.implicit_velocity``, as the Pinocchio plant does) and apply
tau + tau_f(v*) as the tree's joint torque for the step. Stable for any coefficients; a
stuck joint stays stuck (the held friction balances the load, no creep); with
``explicit-euler`` the velocity update is exactly implicit Euler, with ``rk4`` it agrees
with it to O(h^2). The friction part is first order in h whatever the integrator, and
costs one extra Exudyn evaluation, a 6x6 Newton solve and one ``SolveSteps`` call per
internal step. A non-finite state or command gives a non-finite friction torque.

The plant reports its state as it is, a non-finite one included (Exudyn's explicit
solvers report success on NaN): the run's one ``DivergenceMonitor`` judges divergence
for every plant. An Exudyn error or a failed solve raises ``ComponentError`` naming the
plant and the time.
"""

from __future__ import annotations

import math

import exudyn as exu
import numpy as np
from exudyn.itemInterface import ObjectGenericODE2, SensorKinematicTree
from exudyn.robotics import Robot, RobotBase, RobotLink, RobotTool

from twin_cosim.twin.component import Component, ComponentError
from twin_cosim.twin.friction import FrictionParams, implicit_velocity
from twin_cosim.twin.integrators import DEFAULT_INTEGRATOR, find_integrator
from twin_cosim.twin.model import RobotModel

_CURRENT = exu.ConfigurationType.Current


def _solver_type(integrator: str) -> exu.DynamicSolverType:
    """Exudyn's solver for a ``twin.integrators`` name (ValueError naming the choices)."""
    return getattr(exu.DynamicSolverType, find_integrator(integrator, "exudyn").exudyn_solver)


def _build_tree(mbs: exu.MainSystem, robot: RobotModel, gravity) -> tuple[int, int]:
    """Add the UR10e tree (and its armature) to ``mbs``; return (object, node)."""
    rows = robot.kinematic_tree()
    parents = list(robot.model.parents)[1:]
    if parents != list(range(len(rows))):
        raise ValueError("ExudynPlant supports serial chains only")
    tree = Robot(
        gravity=list(gravity),
        base=RobotBase(HT=np.eye(4)),
        tool=RobotTool(HT=robot.tool_placement()),
    )
    for row in rows:
        tree.AddLink(
            RobotLink(
                mass=row["mass"],
                COM=row["com"],
                inertia=row["inertia"],
                preHT=row["placement"],
                jointType="Rz",
            )
        )
    made = tree.CreateKinematicTree(mbs)
    o_kt, n_kt = made["objectKinematicTree"], made["nodeGeneric"]
    armature = np.array([row.get("armature", 0.0) for row in rows], dtype=float)
    if np.any(armature != 0.0):
        n = len(rows)
        mbs.AddObject(
            ObjectGenericODE2(
                nodeNumbers=[n_kt],
                massMatrix=np.diag(armature),
                stiffnessMatrix=np.zeros((n, n)),
                dampingMatrix=np.zeros((n, n)),
            )
        )
    return o_kt, n_kt


def _settings(solver_type: exu.DynamicSolverType, h: float) -> exu.SimulationSettings:
    ss = exu.SimulationSettings()
    ti = ss.timeIntegration
    ti.solverType = solver_type
    ti.automaticStepSize = False
    ti.adaptiveStep = False  # fixed steps: t = start + k h, no step-size reduction
    ti.numberOfSteps = 1
    ti.startTime = 0.0
    ti.endTime = h
    ti.verboseMode = 0
    ti.stepInformation = 0
    ti.explicit.computeEndOfStepAccelerations = False  # one RHS evaluation saved per step
    ss.solution.file.write = False
    ss.solution.sensors.active = False
    ss.show.computationTime = False
    ss.show.statistics = False
    return ss


class ExudynPlant(Component):
    name = "exudyn"

    def __init__(
        self,
        robot: RobotModel,
        q0: np.ndarray,
        v0: np.ndarray | None = None,
        internal_step: float = 0.001,
        integrator: str = DEFAULT_INTEGRATOR["exudyn"],
        friction: FrictionParams | None = None,
    ) -> None:
        super().__init__()
        solver_type = _solver_type(integrator)
        if not (math.isfinite(internal_step) and internal_step > 0.0):
            raise ValueError(f"internal step must be > 0 s, got {internal_step}")
        self.robot = robot
        self.h = float(internal_step)
        self.integrator = integrator
        self.friction = friction
        nv = robot.model.nv
        self.q0 = np.array(q0, dtype=float)
        self.v0 = np.zeros(nv) if v0 is None else np.array(v0, dtype=float)
        if self.q0.shape != (nv,) or self.v0.shape != (nv,):
            raise ValueError(f"q0 and v0 must have {nv} entries")
        self.outputs = {"q": self.q0.copy(), "v": self.v0.copy(), "tau_applied": np.zeros(nv)}
        self.inputs = {"tau": np.zeros(nv)}

        self._sc = exu.SystemContainer()
        # The simulated tree: no gravity (it cancels against the g(q) the plant adds).
        self._mbs = self._sc.AddSystem()
        self._okt, self._nkt = _build_tree(self._mbs, robot, (0.0, 0.0, 0.0))
        self._mbs.SetNodeParameter(self._nkt, "initialCoordinates", self.q0.tolist())
        self._mbs.SetNodeParameter(self._nkt, "initialCoordinates_t", self.v0.tolist())
        self._mbs.Assemble()
        self._ss = _settings(solver_type, self.h)
        self._solver = exu.MainSolverExplicit()
        if not self._solver.InitializeSolver(self._mbs, self._ss):
            raise RuntimeError("Exudyn could not initialise the explicit solver")
        self._it = self._solver.it
        self._sd = self._mbs.systemData

        # The probe: the same tree with gravity, for g(q), M(q) and the tool0 pose.
        self._probe = self._sc.AddSystem()
        o_p, _ = _build_tree(self._probe, robot, robot.description.gravity)
        tool = robot.tool_placement()
        last = len(robot.kinematic_tree()) - 1
        self._tool_rot = tool[:3, :3].copy()
        self._s_pos, self._s_rot = (
            self._probe.AddSensor(
                SensorKinematicTree(
                    objectNumber=o_p,
                    linkNumber=last,
                    localPosition=tool[:3, 3].tolist(),
                    outputVariableType=ovt,
                    writeToFile=False,
                    storeInternal=False,
                )
            )
            for ovt in (exu.OutputVariableType.Position, exu.OutputVariableType.RotationMatrix)
        )
        self._probe.Assemble()
        self._probe_solver = exu.MainSolverExplicit()
        self._probe_solver.InitializeSolver(self._probe, _settings(_solver_type("rk4"), self.h))
        self._psd = self._probe.systemData
        self._n = nv
        self._dt_ns = -1
        self._n_int, self._h_int = 1, self.h
        self._q, self._v = self.outputs["q"], self.outputs["v"]
        self._tau_applied, self._tau = self.outputs["tau_applied"], self.inputs["tau"]

    # -- Exudyn-side model quantities (from the probe tree) ---------------------------
    def _probe_at(self, q: np.ndarray) -> None:
        self._psd.SetODE2Coordinates(q, _CURRENT)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) [N m] (Pinocchio's sign: the torque that holds the arm), from Exudyn."""
        self._probe_at(q)
        self._probe_solver.ComputeODE2RHS(self._probe)
        return -self._probe_solver.GetSystemResidual()[: self._n]

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) [kg m^2] of the Exudyn model (tree + armature)."""
        self._probe_at(q)
        self._probe_solver.ComputeMassMatrix(self._probe)
        return np.array(self._probe_solver.GetSystemMassMatrix())

    def tool_pose(self, q: np.ndarray) -> np.ndarray:
        """tool0 in the base frame (4x4), from Exudyn's SensorKinematicTree."""
        self._probe_at(q)
        t = np.eye(4)
        t[:3, 3] = self._probe.GetSensorValues(self._s_pos, _CURRENT)
        link = np.asarray(self._probe.GetSensorValues(self._s_rot, _CURRENT)).reshape(3, 3)
        t[:3, :3] = link @ self._tool_rot
        return t

    # -- co-simulation ------------------------------------------------------------------
    def setup(self, t0_ns: int) -> None:
        self._q = self.outputs["q"]
        self._v = self.outputs["v"]
        self._tau_applied = self.outputs["tau_applied"]
        self._tau = self.inputs["tau"]
        self._q[:] = self.q0
        self._v[:] = self.v0
        self._sd.SetODE2Coordinates(self.q0, _CURRENT)
        self._sd.SetODE2Coordinates_t(self.v0, _CURRENT)
        self._sd.SetTime(t0_ns * 1e-9)

    def _advance(self, t0: float, t1: float) -> None:
        """Exudyn's explicit steps of the current internal step from t0 to t1."""
        it = self._it
        it.startTime = t0  # fixed steps: Exudyn's step k ends at startTime + k h
        it.endTime = t1
        if not self._solver.SolveSteps(self._mbs, self._ss):
            raise RuntimeError("Exudyn SolveSteps reported failure")

    def step(self, t_ns: int, dt_ns: int) -> None:
        if dt_ns != self._dt_ns:  # internal step h = dt / round(dt / internal_step)
            dt = dt_ns * 1e-9
            self._n_int = max(1, round(dt / self.h))
            self._h_int = dt / self._n_int
            self._it.maxStepSize = self._h_int
            self._dt_ns = dt_ns
        t0 = t_ns * 1e-9
        t1 = (t_ns + dt_ns) * 1e-9
        q, v, tau = self._q, self._v, self._tau
        sd = self._sd
        try:
            # tau_applied = tau + g(q); g from the probe tree: -(RHS at q, v = 0, no torque)
            self._psd.SetODE2Coordinates(q, _CURRENT)
            self._probe_solver.ComputeODE2RHS(self._probe)
            np.subtract(tau, self._probe_solver.GetSystemResidual(), out=self._tau_applied)
            if self.friction is None:
                self._mbs.SetObjectParameter(self._okt, "jointForceVector", tau)
                self._advance(t0, t1)
            else:
                h = self._h_int
                for k in range(self._n_int):
                    self._friction_torque(tau, h)
                    self._advance(t0 + k * h, t1 if k == self._n_int - 1 else t0 + (k + 1) * h)
            q[:] = sd.GetODE2Coordinates()
            v[:] = sd.GetODE2Coordinates_t()
        except Exception as exc:  # Exudyn raises RuntimeError/ValueError on solver failures
            raise ComponentError(
                f"{self.name} plant failed in the step from t = {t0:.6f} s: {exc}", t_ns + dt_ns
            ) from exc
        # A non-finite state is reported, not judged: the run's DivergenceMonitor stops it.

    # -- friction: implicit-Euler friction torque, held over each internal step --------
    def _friction_torque(self, tau: np.ndarray, h: float) -> None:
        """Set the tree's joint torque to tau + tau_f*, tau_f* the friction torque of an
        implicit Euler step from the current state: M (v* - v) = h (tau - c + tau_f(v*)),
        with M and tau - c (the right-hand side) from the simulated Exudyn tree."""
        mbs, solver = self._mbs, self._solver
        mbs.SetObjectParameter(self._okt, "jointForceVector", tau)
        v = self._sd.GetODE2Coordinates_t()
        solver.ComputeODE2RHS(mbs)
        rhs = solver.GetSystemResidual()
        solver.ComputeMassMatrix(mbs)
        M = solver.GetSystemMassMatrix()
        f = self.friction
        v_new = implicit_velocity(M, rhs, v, h, f)
        mbs.SetObjectParameter(self._okt, "jointForceVector", tau + f.torque(v_new))

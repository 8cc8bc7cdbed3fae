"""The controller as co-simulation components: the MPC at its rate, the feedback at 500 Hz.

Ports: ``MpcComponent`` reads ``q``, ``v`` and outputs ``plan`` (a ``PlanHolder`` whose
``solution`` is replaced at each call); ``FeedbackComponent`` reads ``q``, ``v``, ``plan``
and outputs ``tau`` (the command, gravity excluded), ``u`` (the saturated u~), ``p``
(measured tool0 position) and ``saturated`` (1.0 when u~ hit a torque limit).
"""

from __future__ import annotations

import collections
from typing import Any

import numpy as np

from twin_cosim.controller.feedback import FeedbackLaw
from twin_cosim.controller.mpc import MpcSolution, TorqueMpc
from twin_cosim.twin.component import Component, ComponentError, StopSimulation


class PlanHolder:
    """The plan the feedback uses (``at``). A plan published for a later time is pending
    until then, the previous one acting meanwhile; the first plan acts at once (a robot's
    loop starts once its first plan exists, as deploy's does). A reader that runs the
    compiled feedback (whose queue follows the same rule) is handed each plan instead
    (``attach``); the plans are kept here only while a reader of ``at`` is attached, or
    none is."""

    def __init__(self) -> None:
        self.solution: MpcSolution | None = None
        self._pending: collections.deque = collections.deque()
        self._readers: dict[int, Any] = {}  # id(reader) -> its compiled feedback, or None
        self._sinks: list = []
        self._keeps = True

    def attach(self, reader: object, sink: Any = None) -> None:
        """``reader``'s set-up: the plans of an earlier run are forgotten. ``sink``: the
        compiled feedback it runs, to hand each plan to (its ``publish``); None: it reads
        ``at``. Attaching again replaces the reader's sink."""
        self.solution = None
        self._pending.clear()
        self._readers[id(reader)] = sink
        self._sinks = [k for k in self._readers.values() if k is not None]
        self._keeps = None in self._readers.values()

    def publish(self, sol: MpcSolution, t_apply_ns: int) -> None:
        for sink in self._sinks:
            sink.publish(sol, t_apply_ns)
        if not self._keeps:
            return
        if self.solution is None:
            self.solution = sol
        else:
            self._pending.append((t_apply_ns, sol))

    def at(self, t_ns: int) -> MpcSolution | None:
        pending = self._pending
        while pending and pending[0][0] <= t_ns:
            self.solution = pending.popleft()[1]
        return self.solution


class MpcComponent(Component):
    """``latency`` [s]: the plan computed from x(t) is used from t + latency (the robot's
    MPC takes that long to solve); 0: at once, within the same 2 ms step."""

    name = "mpc"

    def __init__(self, mpc: TorqueMpc, latency: float = 0.0) -> None:
        super().__init__()
        nq = mpc.robot.nq
        self.mpc = mpc
        self.latency_ns = round(latency * 1e9)
        self.inputs = {"q": np.zeros(nq), "v": np.zeros(mpc.robot.model.nv)}
        self.outputs = {"plan": PlanHolder()}
        # Per-call log: t, solve time, iterations, cost (L in the formula's units), the
        # solve's CPU time on its thread.
        self.calls: list[tuple[float, float, int, float, float]] = []
        self._x = np.zeros(nq + mpc.robot.model.nv)

    def setup(self, t0_ns: int) -> None:
        self._q, self._v = self.inputs["q"], self.inputs["v"]
        self._plan = self.outputs["plan"]

    def step(self, t_ns: int, dt_ns: int) -> None:
        np.concatenate((self._q, self._v), out=self._x)
        t = t_ns * 1e-9
        sol = self.mpc.solve(t, self._x)
        if not sol.is_finite():
            # The state it was given is finite (the monitor stops a run on the first
            # non-finite state): a non-finite plan is the solver's failure.
            raise ComponentError(f"mpc returned a non-finite solution at t = {t:.3f} s", t_ns)
        self.calls.append((t, sol.solve_time, sol.iterations, sol.cost, sol.solve_cpu_time))
        self._plan.publish(sol, t_ns + self.latency_ns)


class FeedbackComponent(Component):
    """Compiled, its ``kernel`` is the law's (plans handed to it by the plan's holder);
    its codes: 1 no plan yet, 2 a non-finite torque."""

    name = "feedback"

    def __init__(self, law: FeedbackLaw) -> None:
        super().__init__()
        nq = law.nq
        self.law = law
        self.inputs = {"q": np.zeros(nq), "v": np.zeros(nq), "plan": PlanHolder()}
        self.outputs = {
            "tau": np.zeros(nq),
            "u": np.zeros(nq),
            "p": np.zeros(3),
            "saturated": np.zeros(1),
        }

    def setup(self, t0_ns: int) -> None:
        self._q, self._v, self._plan = self.inputs["q"], self.inputs["v"], self.inputs["plan"]
        out = self.outputs
        buffers = (self._q, self._v, out["tau"], out["u"], out["p"], out["saturated"])
        self.kernel = self.law.kernel(*buffers)
        self._plan.attach(self, self.kernel)
        if self.kernel is None:
            self._command = self.law.bind(*buffers)

    def step(self, t_ns: int, dt_ns: int) -> None:
        if self.kernel is not None:
            code = self.kernel.tick(t_ns)
        else:
            sol = self._plan.at(t_ns)
            code = 1 if sol is None else 0 if self._command(sol, t_ns * 1e-9) else 2
        if code:
            self.kernel_said(code, t_ns)

    def kernel_said(self, code: int, t_ns: int) -> None:
        if code == 1:
            raise StopSimulation("feedback ran before the first MPC solution", t_ns, "error")
        raise ComponentError(
            f"feedback computed a non-finite torque at t = {t_ns * 1e-9:.3f} s", t_ns
        )

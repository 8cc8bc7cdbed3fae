"""The twin in real time: one wiring of plant, actuation delay and sensor noise stepped a
control period at a time (``RealtimeTwin``), and one pacer that holds those periods to
the monotonic clock (``Pacer``). ``serve`` (the twin behind the robot's RTDE interface)
and deploy's dry run (``controller.twin_io.TwinIO``) both run the twin through them, so
the two see the same twin with the same timing: real time is a configuration of the one
execution, as in libcosim, not a second simulator.

Within one period k: the torque goes through the delay into the plant, the plant steps
from k to k + 1, and the noise block samples what is measured at k + 1 (the blocks'
semantics are ``twin.blocks``', as in ``run``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from twin_cosim.twin.blocks import DelayBlock, NoiseBlock
from twin_cosim.twin.component import Component
from twin_cosim.twin.timebase import to_ns
from twin_cosim.twin.twin_config import TwinConfig
from twin_cosim.twin.ur10e_params import CONTROL_PERIOD

PERIOD_NS = to_ns(CONTROL_PERIOD)
# Sleep to this much before a deadline, then spin: a sleep's wake-up comes late by
# 0.05-2 ms on this (virtual) machine, a spin keeps the period at the cost of that much
# of a core (bench/README.md: 1 ms halved the periods started late).
SPIN_S = 0.001


class RealtimeTwin:
    """A plant component with the twin file's delay and noise. ``q`` / ``v``: what is
    measured (noisy when the twin has noise); ``step(k, tau)``: period k with the
    controller's torque (gravity excluded) through the delay."""

    def __init__(self, plant: Component, twin: TwinConfig, seed: int) -> None:
        n = len(plant.outputs["q"])
        self.plant = plant
        self.delay = DelayBlock(n, twin.delay, CONTROL_PERIOD)
        self.noise = None
        if twin.noise is not None:
            self.noise = NoiseBlock(n, twin.noise.q_std, twin.noise.v_std, seed)
            self.noise.inputs = {"q": plant.outputs["q"], "v": plant.outputs["v"]}

    def setup(self) -> None:
        self.plant.setup(0)
        self.plant.inputs["tau"][:] = 0.0
        self.delay.setup(0)
        src = self.plant.outputs
        if self.noise is not None:
            self.noise.setup(0)
            self.noise.step(0, PERIOD_NS)
            src = self.noise.outputs
        self.q, self.v = src["q"], src["v"]
        self.tau_applied = self.plant.outputs.get("tau_applied", self.plant.inputs["tau"])

    def step(self, k: int, tau: np.ndarray) -> None:
        t_ns = k * PERIOD_NS
        self.delay.inputs["u"][:] = tau
        self.delay.step(t_ns, PERIOD_NS)
        self.plant.inputs["tau"][:] = self.delay.outputs["y"]
        self.plant.step(t_ns, PERIOD_NS)
        if self.noise is not None:
            self.noise.step(t_ns + PERIOD_NS, PERIOD_NS)

    def teardown(self) -> None:
        self.plant.teardown()


class Pacer:
    """Periods of ``period`` s on the monotonic clock from the first ``start``: ``wait(k)``
    returns at the end of period k. ``idle(seconds)`` is called instead of sleeping while
    the deadline is more than ``spin`` s away (serve polls its sockets there)."""

    def __init__(
        self,
        period: float = CONTROL_PERIOD,
        spin: float = SPIN_S,
        idle: Callable[[float], object] = time.sleep,
    ) -> None:
        self.period, self.spin, self.idle = period, spin, idle
        self.t0: float | None = None
        self.k = 0

    def start(self) -> int:
        if self.t0 is None:
            self.t0 = time.monotonic()
        return self.k

    def deadline(self, k: int) -> float:
        return self.t0 + (k + 1) * self.period

    def wait(self, k: int) -> None:
        deadline = self.deadline(k)
        # idle() may return early (serve's poll returns on socket traffic): idle again
        while (rest := deadline - time.monotonic() - self.spin) > 0:
            self.idle(rest)
        while time.monotonic() < deadline:
            pass
        self.k = k + 1

    def resync(self, k: int, now: float) -> None:
        """Period k ends one period after ``now``: after a stall, catch up no more."""
        self.t0 = now - k * self.period

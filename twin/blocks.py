"""Blocks between controller and plant: actuation delay and sensor noise.

This docstring is the one definition of both; fmus/ur10e's own ``delay`` and ``noise``
parameters (for FMI tools other than our master, which always uses these blocks with the
FMU's set off) implement the same, checked by tests/test_blocks.py.

Delay (``DelayBlock``; FMU ``delay``): a delay of d seconds shifts the command by
round(d / period) periods (Python's round, half to even), the period being the block's
(the FMU's: its communication step); before the first delayed command arrives the
output is zero, the command that the gravity-compensating robot holds still on. A
command holds over its whole period (the FMU does not switch it between its internal
steps).

Noise (``NoiseBlock``; FMU ``noise``, ``noise_q_std``, ``noise_v_std``, ``seed``): the
measured q and v only, plus independent Gaussian noise N(0, q_std^2) and N(0, v_std^2)
drawn afresh every period from a seeded generator (runs stay reproducible; the FMU's
generator is its own, so the draws differ, not their law). The true state, the applied
torque and everything the dynamics use stay noise-free. Off unless asked for; the
default standard deviations are ``twin.twin_config.NoiseParams``'.

Either block may be given a factory of a compiled kernel (``controller.native``) that
does its step with the same values; this module is the reference it is tested against.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from twin_cosim.twin.component import Component

# Rows of standard normal draws the noise kernel is given at a time (1 s at 500 Hz):
# drawn in one call, the same values as one draw a step.
NOISE_ROWS = 500


class DelayBlock(Component):
    name = "delay"

    def __init__(
        self, n: int, delay: float, period: float, line: Callable[..., Any] | None = None
    ) -> None:
        """line(u, y, steps): a kernel that does ``step``'s work, or None."""
        super().__init__()
        self._line = line
        self.delay = delay
        self.steps = round(delay / period)
        self.inputs = {"u": np.zeros(n)}
        self.outputs = {"y": np.zeros(n)}
        self._ring = np.zeros((max(1, self.steps), n))
        self._k = 0

    def setup(self, t0_ns: int) -> None:
        self._u, self._y = self.inputs["u"], self.outputs["y"]
        self._ring[:] = 0.0
        self._k = 0
        self.kernel = None if self._line is None else self._line(self._u, self._y, self.steps)

    def step(self, t_ns: int, dt_ns: int) -> None:
        if self.kernel is not None:
            self.kernel.tick(t_ns)
            return
        if self.steps == 0:
            self._y[:] = self._u
            return
        slot = self._k % self.steps
        self._y[:] = self._ring[slot]  # what came in `steps` periods ago
        self._ring[slot] = self._u
        self._k += 1


class NoiseBlock(Component):
    name = "noise"

    def __init__(
        self,
        n: int,
        q_std: float,
        v_std: float,
        seed: int,
        adder: Callable[..., Any] | None = None,
    ) -> None:
        """adder(q_in, v_in, q_out, v_out, q_std, v_std, draws): a kernel that adds the
        noise from rows of standard normal draws (its code 1: the rows are used up, draw
        the next ones and ``rewind``), or None."""
        super().__init__()
        self._adder = adder
        self.q_std, self.v_std = q_std, v_std
        self.seed = seed
        self.inputs = {"q": np.zeros(n), "v": np.zeros(n)}
        self.outputs = {"q": np.zeros(n), "v": np.zeros(n)}

    def setup(self, t0_ns: int) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._qi, self._vi = self.inputs["q"], self.inputs["v"]
        self._qo, self._vo = self.outputs["q"], self.outputs["v"]
        self.kernel = None
        if self._adder is not None:
            self._draws = np.empty((NOISE_ROWS, 2 * len(self._qi)))
            args = (self._qi, self._vi, self._qo, self._vo, self.q_std, self.v_std)
            self.kernel = self._adder(*args, self._draws)

    def step(self, t_ns: int, dt_ns: int) -> None:
        if self.kernel is not None:
            if self.kernel.tick(t_ns):
                self.kernel_said(1, t_ns)
            return
        n = len(self._qi)
        noise = self._rng.standard_normal(2 * n)
        self._qo[:] = self._qi + self.q_std * noise[:n]
        self._vo[:] = self._vi + self.v_std * noise[n:]

    def kernel_said(self, code: int, t_ns: int) -> None:
        # 1: the draws are used up; this step is done once the next ones are in.
        self._rng.standard_normal(out=self._draws)
        self.kernel.rewind()
        self.kernel.tick(t_ns)

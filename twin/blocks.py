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
"""

from __future__ import annotations

import numpy as np

from twin_cosim.twin.component import Component


class DelayBlock(Component):
    name = "delay"

    def __init__(self, n: int, delay: float, period: float) -> None:
        super().__init__()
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

    def step(self, t_ns: int, dt_ns: int) -> None:
        if self.steps == 0:
            self._y[:] = self._u
            return
        slot = self._k % self.steps
        self._y[:] = self._ring[slot]  # what came in `steps` periods ago
        self._ring[slot] = self._u
        self._k += 1


class NoiseBlock(Component):
    name = "noise"

    def __init__(self, n: int, q_std: float, v_std: float, seed: int) -> None:
        super().__init__()
        self.q_std, self.v_std = q_std, v_std
        self.seed = seed
        self.inputs = {"q": np.zeros(n), "v": np.zeros(n)}
        self.outputs = {"q": np.zeros(n), "v": np.zeros(n)}

    def setup(self, t0_ns: int) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._qi, self._vi = self.inputs["q"], self.inputs["v"]
        self._qo, self._vo = self.outputs["q"], self.outputs["v"]

    def step(self, t_ns: int, dt_ns: int) -> None:
        n = len(self._qi)
        noise = self._rng.standard_normal(2 * n)
        self._qo[:] = self._qi + self.q_std * noise[:n]
        self._vo[:] = self._vi + self.v_std * noise[n:]

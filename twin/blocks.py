"""Blocks between controller and plant: actuation delay and sensor noise.

``DelayBlock``: its output is its input of ``delay`` seconds ago, on the block's own
period (a delay of d shifts the command by round(d / period) periods); before that it
outputs zeros — zero command, which the gravity-compensating robot holds still on.
``NoiseBlock``: q and v plus independent Gaussian noise, from a seeded generator, so
that runs stay reproducible.
"""

from __future__ import annotations

import numpy as np

from twin.component import Component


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

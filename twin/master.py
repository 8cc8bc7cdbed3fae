"""The fixed-step co-simulation master: an execution (time, components, connections),
an algorithm that advances it, and observers beside the loop.

Time is an integer count of nanoseconds; each component runs every ``period`` base
steps. Within one base step, due components step in the order they were added
(Gauss-Seidel: sensors and controllers before the plant they drive), then the due
observers record.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from twin.component import Component, StopSimulation
from twin.timebase import period_steps, to_ns


class Observer:
    """Records or checks values after a base step. ``period`` in base steps."""

    period: int = 1

    def setup(self, t0_ns: int) -> None: ...

    def observe(self, t_ns: int) -> None: ...

    def teardown(self) -> None: ...


@dataclass
class RunOutcome:
    t_end_ns: int
    steps: int
    wall_time: float
    stopped: StopSimulation | None = None
    interrupted: bool = False
    # Wall time spent in each component's step and in all observers [s].
    component_time: dict[str, float] | None = None


class Execution:
    def __init__(self, base_step: float = 0.002) -> None:
        self.base_step_ns = to_ns(base_step)
        self.components: list[Component] = []
        self.observers: list[Observer] = []

    def add(self, component: Component, rate_hz: float) -> Component:
        component.period = period_steps(rate_hz, self.base_step_ns)
        self.components.append(component)
        return component

    def observe(self, observer: Observer, rate_hz: float) -> Observer:
        observer.period = period_steps(rate_hz, self.base_step_ns)
        self.observers.append(observer)
        return observer

    @staticmethod
    def connect(src: Component, output: str, dst: Component, input: str) -> None:
        """dst.inputs[input] becomes the very buffer src.outputs[output]."""
        if output not in src.outputs:
            raise KeyError(f"{src.name} has no output {output!r}; it has {sorted(src.outputs)}")
        if input not in dst.inputs:
            raise KeyError(f"{dst.name} has no input {input!r}; it has {sorted(dst.inputs)}")
        dst.inputs[input] = src.outputs[output]

    def run(
        self,
        stop_time: float,
        progress: Callable[[int], None] | None = None,
        progress_every: int = 250,
    ) -> RunOutcome:
        """Fixed-step algorithm: step to ``stop_time``. A ``StopSimulation`` raised by a
        component or observer ends the run cleanly; Ctrl-C too. Teardown always runs."""
        n_steps = round(to_ns(stop_time) / self.base_step_ns)
        base = self.base_step_ns
        schedule = [(i, c, c.period, c.period * base) for i, c in enumerate(self.components)]
        observers = [(o, o.period) for o in self.observers]
        outcome = RunOutcome(t_end_ns=0, steps=0, wall_time=0.0)
        spent = [0.0] * (len(self.components) + 1)
        clock = time.perf_counter
        wall0 = clock()
        k = 0
        try:
            for c in self.components:
                c.setup(0)
            for o in self.observers:
                o.setup(0)
            for k in range(n_steps):
                t = k * base
                for i, c, period, dt in schedule:
                    if k % period == 0:
                        t0 = clock()
                        c.step(t, dt)
                        spent[i] += clock() - t0
                t0 = clock()
                for o, period in observers:
                    if k % period == 0:
                        o.observe(t)
                spent[-1] += clock() - t0
                if progress is not None and k % progress_every == 0:
                    progress(k)
            k = n_steps
        except StopSimulation as stop:
            outcome.stopped = stop
        except KeyboardInterrupt:
            outcome.interrupted = True
        finally:
            outcome.wall_time = clock() - wall0
            names = [c.name for c in self.components] + ["observers"]
            outcome.component_time = dict(zip(names, spent))
            outcome.t_end_ns = k * base
            outcome.steps = k
            for o in self.observers:
                o.teardown()
            for c in self.components:
                c.teardown()
        return outcome

"""The fixed-step co-simulation master: an execution (time, components, connections),
advanced by one fixed-step algorithm (``Execution.run``), and observers beside the loop.

Time is an integer count of nanoseconds; each component runs every ``period`` base
steps. Within one base step, due components step in the order they were added
(Gauss-Seidel: sensors and controllers before the plant they drive), then the due
observers record. An observer added with ``before=component`` records just before that
component steps instead: a recorder placed before the plant logs, in the row of time t,
the state at t beside the command computed from it.

A component or observer may also offer a ``kernel``: a compiled step (a ``_native``
``Kernel``) that does what its ``step`` or ``observe`` does. Given a ``chain`` factory,
the algorithm runs each run of consecutive kernels in one call (``_native.KernelChain``),
timing each part as the Python loop does; a kernel's non-zero code goes to its owner's
``kernel_said``, which raises or does the Python half of the work (a recorder's write).

Failures: a component or observer that raises ``StopSimulation`` ends the run with its
reason; any other exception it raises is wrapped into ``ComponentError`` naming it and
the time (the exception is chained), so that no failure inside a run escapes
unclassified. Ctrl-C and SIGTERM (``twin.outcome.Terminated``) end the run as
interrupted. Teardown always runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from twin_cosim.twin.component import Component, ComponentError, StopSimulation
from twin_cosim.twin.outcome import interrupt_code, one_line
from twin_cosim.twin.timebase import period_steps, to_ns


class Observer:
    """Records or checks values after a base step (or just before a component steps:
    ``Execution.observe(..., before=component)``). ``period`` in base steps."""

    period: int = 1
    # The compiled ``observe`` the master may run instead (set by the time ``setup``
    # returns), or None.
    kernel: Any = None

    def setup(self, t0_ns: int) -> None: ...

    def observe(self, t_ns: int) -> None: ...

    def kernel_said(self, code: int, t_ns: int) -> None:
        """Act on a non-zero code of ``kernel.tick`` (raise, or finish the work)."""
        raise RuntimeError(f"{type(self).__name__}'s kernel returned {code}")

    def teardown(self) -> None: ...


@dataclass
class RunOutcome:
    t_end_ns: int
    steps: int
    wall_time: float
    stopped: StopSimulation | None = None
    interrupted: bool = False
    # 130 (Ctrl-C) or 143 (SIGTERM) when interrupted.
    interrupt_code: int = 0
    # Wall time spent in each component's step and in all observers [s].
    component_time: dict[str, float] | None = None


# chain(kernels, spent) -> a chain whose run(t_ns, start) ticks kernels[start:] and
# returns the index of the first that returned a code (its ``code``) or -1; each tick's
# wall time is added to spent[i] [s] (``_native.KernelChain``).
ChainFactory = Callable[[list, np.ndarray], Any]


class Execution:
    def __init__(self, base_step: float = 0.002, chain: ChainFactory | None = None) -> None:
        """chain: runs consecutive kernels in one call; None steps every part from Python."""
        self.base_step_ns = to_ns(base_step)
        self.chain = chain
        self.components: list[Component] = []
        self.observers: list[Observer] = []
        self._before: dict[int, list[Observer]] = {}
        self._initialized = False

    def add(self, component: Component, rate_hz: float) -> Component:
        component.period = period_steps(rate_hz, self.base_step_ns)
        self.components.append(component)
        return component

    def observe(
        self, observer: Observer, rate_hz: float, before: Component | None = None
    ) -> Observer:
        """Record at ``rate_hz``: after each due base step, or just before ``before``
        steps."""
        observer.period = period_steps(rate_hz, self.base_step_ns)
        self.observers.append(observer)
        if before is not None:
            if before not in self.components:
                raise KeyError(f"observe(before={before.name}): add the component first")
            self._before.setdefault(id(before), []).append(observer)
        return observer

    def initialize(self, t0_ns: int = 0) -> None:
        """Set up every component (an FMU is loaded and instantiated here), so that a
        caller can find out that a component cannot start before it writes anything. An
        exception other than ``StopSimulation`` or a ``ValueError`` (bad input: a broken
        FMU file) becomes a ``ComponentError`` naming the component."""
        for c in self.components:
            try:
                c.setup(t0_ns)
            except (StopSimulation, ValueError):
                self._teardown_components()
                raise
            except Exception as e:
                self._teardown_components()
                raise ComponentError(
                    f"{c.name} failed to start: {type(e).__name__}: {one_line(e)}", t0_ns
                ) from e
        self._initialized = True

    def _teardown_components(self) -> None:
        failed = _teardown_all(self.components)
        if failed is not None:
            raise failed[1]

    def close(self) -> None:
        """Release what ``initialize`` set up, when the run will not happen."""
        if self._initialized:
            self._teardown_components()
            self._initialized = False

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
        outcome = RunOutcome(t_end_ns=0, steps=0, wall_time=0.0)
        spent = [0.0] * (len(self.components) + 1)
        chained: list[tuple[np.ndarray, list[int]]] = []  # each chain's times, its parts' slots
        clock = time.perf_counter
        wall0 = clock()
        k = 0
        try:
            if not self._initialized:
                self.initialize(0)
            for o in self.observers:
                try:
                    o.setup(0)
                except Exception as e:
                    raise _wrap(type(o).__name__, e, 0) from e
            schedule = _Schedule(self, spent, chained)
            slots, n_slots = schedule.slots, schedule.n_slots
            base = self.base_step_ns
            for k in range(n_steps):
                t = k * base
                for part in slots[k % n_slots]:
                    part(t)
                if progress is not None and k % progress_every == 0:
                    progress(k)
            k = n_steps
        except StopSimulation as stop:
            outcome.stopped = stop
        except KeyboardInterrupt as e:
            outcome.interrupted = True
            outcome.interrupt_code = int(interrupt_code(e))
        finally:
            outcome.wall_time = clock() - wall0
            for times, where in chained:
                for j, i in enumerate(where):
                    spent[i] += float(times[j])
            names = [c.name for c in self.components] + ["observers"]
            outcome.component_time = dict(zip(names, spent))
            outcome.t_end_ns = k * self.base_step_ns
            outcome.steps = k
            # Every observer and component is torn down (files closed, FMU instances
            # freed) even if one of them fails; a failure to close is the run's outcome
            # when nothing else stopped it (the recorder's file may be incomplete).
            self._initialized = False
            failed = _teardown_all([*self.observers, *self.components])
            if failed is not None and outcome.stopped is None and not outcome.interrupted:
                outcome.stopped = _wrap(failed[0], failed[1], outcome.t_end_ns)
        return outcome


# Periods whose least common multiple is larger get their slots built as they come.
_MAX_TABLE = 4096


class _Schedule:
    """What each base step runs, in order, for k modulo the periods' least common
    multiple: a callable per Python part, one per run of consecutive kernels."""

    def __init__(self, ex: Execution, spent: list[float], chained: list) -> None:
        self.ex, self.spent, self.chained = ex, spent, chained
        self._chains: dict[tuple[int, ...], Callable[[int], None]] = {}
        # observers placed before a component, not after the step
        self._pre = {id(o) for obs in ex._before.values() for o in obs}
        periods = {p.period for p in [*ex.components, *ex.observers]}
        self.n_slots = math.lcm(*periods) if periods else 1
        if self.n_slots <= _MAX_TABLE:
            self.slots: Any = [self._slot(s) for s in range(self.n_slots)]
        else:
            self.slots = _SlotsByPattern(sorted(periods), self._slot)

    def _slot(self, s: int) -> list[Callable[[int], None]]:
        ex, obs_slot, pre = self.ex, len(self.ex.components), self._pre
        due: list[tuple[Any, int, int]] = []  # (part, its time slot, dt or -1: an observer)
        for i, c in enumerate(ex.components):
            due += [(o, obs_slot, -1) for o in ex._before.get(id(c), ()) if s % o.period == 0]
            if s % c.period == 0:
                due.append((c, i, c.period * ex.base_step_ns))
        due += [(o, obs_slot, -1) for o in ex.observers if id(o) not in pre and s % o.period == 0]
        steps: list[Callable[[int], None]] = []
        run: list[tuple[Any, int, int]] = []
        for part in due:
            if ex.chain is not None and part[0].kernel is not None:
                run.append(part)
                continue
            if run:
                steps.append(self._chain(run))
                run = []
            steps.append(self._python(*part))
        if run:
            steps.append(self._chain(run))
        return steps

    def _python(self, part: Any, i: int, dt: int) -> Callable[[int], None]:
        spent, clock = self.spent, time.perf_counter
        if dt < 0:

            def observe(t: int) -> None:
                t0 = clock()
                _observe(part, t)
                spent[i] += clock() - t0

            return observe
        name, step_part = part.name, part.step

        def step(t: int) -> None:
            t0 = clock()
            try:
                step_part(t, dt)
            except StopSimulation:
                raise
            except Exception as e:
                raise _wrap(name, e, t) from e
            spent[i] += clock() - t0

        return step

    def _chain(self, run: list[tuple[Any, int, int]]) -> Callable[[int], None]:
        key = tuple(id(p) for p, _, _ in run)
        if key in self._chains:
            return self._chains[key]
        times = np.zeros(len(run))
        chain = self.ex.chain([p.kernel for p, _, _ in run], times)
        self.chained.append((times, [i for _, i, _ in run]))
        owners = [(p, _name(p), i) for p, i, _ in run]
        spent, clock = self.spent, time.perf_counter
        run_chain = chain.run

        def step(t: int) -> None:
            try:
                j = run_chain(t, 0)
                while j >= 0:
                    owner, _, i = owners[j]
                    t0 = clock()
                    owner.kernel_said(chain.code, t)
                    spent[i] += clock() - t0
                    j = run_chain(t, j + 1)
            except StopSimulation:
                raise
            except Exception as e:
                raise _wrap(owners[chain.index][1], e, t) from e

        self._chains[key] = step
        return step


class _SlotsByPattern:
    """A schedule's slots by which periods are due: a slot depends on s only through
    s % period == 0 for each period, so each pattern is built once, when first met."""

    def __init__(self, periods: list[int], build: Callable[[int], list]) -> None:
        self.periods, self.build = periods, build
        self._by_pattern: dict[tuple[bool, ...], list] = {}

    def __getitem__(self, s: int) -> list:
        pattern = tuple(s % p == 0 for p in self.periods)
        slot = self._by_pattern.get(pattern)
        if slot is None:
            slot = self._by_pattern[pattern] = self.build(s)
        return slot


def _name(part: Any) -> str:
    return part.name if isinstance(part, Component) else type(part).__name__


def _teardown_all(parts: list) -> tuple[str, Exception] | None:
    """Tear every part down; (name, exception) of the first that failed, or None."""
    first = None
    for part in parts:
        try:
            part.teardown()
        except Exception as e:
            first = first or (getattr(part, "name", type(part).__name__), e)
    return first


def _wrap(name: str, e: Exception, t_ns: int) -> ComponentError:
    return ComponentError(
        f"{name} failed at t = {t_ns * 1e-9:.3f} s: {type(e).__name__}: {one_line(e)}", t_ns
    )


def _observe(o: Observer, t: int) -> None:
    try:
        o.observe(t)
    except StopSimulation:
        raise
    except Exception as e:
        raise _wrap(type(o).__name__, e, t) from e


__all__ = ["Execution", "Observer", "RunOutcome"]

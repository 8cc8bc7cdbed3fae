"""The one interface every co-simulation component implements (libcosim's *slave*).

A component advances from t to t + dt when the master calls ``step``; it exchanges
values through ``outputs`` and ``inputs``, dictionaries of preallocated numpy arrays
(or small mutable objects). ``Execution.connect`` makes an input *the same buffer* as an
upstream output, so no copying happens in the loop: components step in the order they
were added, and each sees the latest outputs of those before it.
"""

from __future__ import annotations

from typing import Any


class Component:
    """Base class. ``period`` is set by the execution: base steps between two calls."""

    name: str = "component"
    # The compiled ``step`` the master may run instead (``twin.master``; set by the time
    # ``setup`` returns), or None.
    kernel: Any = None

    def __init__(self) -> None:
        self.inputs: dict[str, Any] = {}
        self.outputs: dict[str, Any] = {}
        self.period: int = 1

    def setup(self, t0_ns: int) -> None:
        """Called once, after all connections are made and before the first step."""

    def step(self, t_ns: int, dt_ns: int) -> None:
        """Advance from t to t + dt (nanoseconds)."""
        raise NotImplementedError

    def kernel_said(self, code: int, t_ns: int) -> None:
        """Act on a non-zero code of ``kernel.tick`` (raise, or finish the work)."""
        raise ComponentError(f"{self.name}'s kernel returned {code}", t_ns)

    def teardown(self) -> None:
        """Release resources (also after an error)."""


class StopSimulation(Exception):  # noqa: N818 - a control-flow signal, like StopIteration
    """Raised by a component or observer to end a run early; carries a reason."""

    def __init__(self, reason: str, t_ns: int, code: str = "stopped") -> None:
        super().__init__(reason)
        self.reason = reason
        self.t_ns = t_ns
        self.code = code


class ComponentError(StopSimulation):
    """A component failed (an FMU returned fmi2Error, a solver returned NaN, ...)."""

    def __init__(self, reason: str, t_ns: int) -> None:
        super().__init__(reason, t_ns, code="error")

"""How a command ended: one exit-code table and one classifier, for every command.

Exit codes (the README lists the same table):

====  =====================  ==========================================================
 0    ``OK``                 done
 1    ``PROBLEMS``           a check ran and found problems (``fmu validate``), or an
                             internal error (a bug: the message says so)
 2    ``BAD_INPUT``          bad input: one line on stderr, nothing written
 3    ``DIVERGED``           the simulated robot diverged (non-finite state, a joint
                             beyond its limits, torque saturated too long); log kept
 4    ``COMPONENT_FAILED``   a component failed (an FMU returned fmi2Error, a solver
                             raised); the message names the component; log kept
 5    ``OUTSIDE_THRESHOLDS`` ``validate``: the twin is outside the thresholds against the
                             log (the report is written and says which); ``tune``: no
                             trial held the study's constraints (no best_params.toml)
 6    ``STOPPED``            ``deploy``: a watchdog stopped the robot or the twin
                             (summary.json says which and why); everything kept
130   ``INTERRUPTED``        Ctrl-C (SIGINT); partial results kept
143   ``TERMINATED``         SIGTERM, handled like Ctrl-C; partial results kept
====  =====================  ==========================================================

``InputError`` is the one exception type that means "bad input"; everything a user
gives is checked, and raises it, before the first byte is written. A ``ValueError`` from
deep inside a run is *not* bad input: the master wraps every exception a component raises
into ``ComponentError`` (exit 4) naming the component.
"""

from __future__ import annotations

import contextlib
import enum
import os
import signal
import threading
from collections.abc import Iterator


class ExitCode(enum.IntEnum):
    OK = 0
    PROBLEMS = 1
    BAD_INPUT = 2
    DIVERGED = 3
    COMPONENT_FAILED = 4
    OUTSIDE_THRESHOLDS = 5
    STOPPED = 6
    INTERRUPTED = 130
    TERMINATED = 143


# How a run ended, as its summary.json says it (``run``'s status, ``deploy``'s stop code),
# and the exit code that says it to the shell; any other stop of deploy is a watchdog's.
STATUS_CODES = {
    "ok": ExitCode.OK,
    "completed": ExitCode.OK,
    "diverged": ExitCode.DIVERGED,
    "error": ExitCode.COMPONENT_FAILED,
    "interrupted": ExitCode.INTERRUPTED,
    "terminated": ExitCode.TERMINATED,
}


def status_code(status: str) -> ExitCode:
    """The exit code of a run's end (``STATUS_CODES``; a watchdog's stop: ``STOPPED``)."""
    return STATUS_CODES.get(status, ExitCode.STOPPED)


class InputError(ValueError):
    """Bad input (a flag, a file, a value): printed as one line, exit code 2. ``names``:
    the parameters the message speaks of by their API names, which the CLI says as its
    flags (``n_init`` as ``--init``)."""

    def __init__(self, message: str = "", names: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.names = names


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would raise KeyboardInterrupt, so that every path
    that keeps partial results on Ctrl-C keeps them on SIGTERM too."""


STOPPING_NOTE = b"twin-cosim: stopping, writing what finished (a third signal abandons it)\n"


_INTERRUPTS = (signal.SIGINT, signal.SIGTERM)
# The first interrupt ``stop_on_first_interrupt`` raised, while it is in force.
_raised: list[int] = []


@contextlib.contextmanager
def _handling_interrupts(handler) -> Iterator[dict]:
    """Ctrl-C and SIGTERM go to ``handler`` inside; yields the handlers they had, which
    come back on exit. Main thread only (Python's rule): elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield {}
        return
    old = {s: signal.signal(s, handler) for s in _INTERRUPTS}
    try:
        yield old
    finally:
        for s, previous in old.items():
            signal.signal(s, previous)


@contextlib.contextmanager
def stop_on_first_interrupt() -> Iterator[None]:
    """Inside it, the first Ctrl-C or SIGTERM raises ``KeyboardInterrupt`` / ``Terminated``
    where the job runs, and the job writes what finished. A second one (a double Ctrl-C;
    ``timeout`` signals the process and then its group) is ignored, said once on stderr:
    raised too, it cut that writing short or landed inside a worker pool's shutdown,
    where a robustness check hung. A third abandons the job at once (exit 130 / 143 by the
    first signal; a staging folder is left, as after ``kill -9``). Main thread only
    (elsewhere nothing changes); the previous handlers come back on exit."""
    seen: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        seen.append(signum)
        if len(seen) == 1:
            _raised[:] = [signum]
            raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()
        if len(seen) == 2:
            os.write(2, STOPPING_NOTE)
            return
        os._exit(ExitCode.TERMINATED if seen[0] == signal.SIGTERM else ExitCode.INTERRUPTED)

    try:
        with _handling_interrupts(on_signal):
            yield
    finally:
        _raised.clear()


def raise_if_interrupted() -> None:
    """Raise again the interrupt ``stop_on_first_interrupt`` raised, if the job goes on as
    if it had not: a library that runs Python code in a callback whose exceptions it
    ignores (JAX's garbage-collection hook: "Exception ignored in _xla_gc_callback ...
    KeyboardInterrupt") swallows it, and a study ran to its end with exit 0. Call it at
    the job's safe points, where an interrupt that was not swallowed has already left."""
    if _raised:
        raise Terminated() if _raised[0] == signal.SIGTERM else KeyboardInterrupt()


def interrupt_code(exc: BaseException | None) -> ExitCode:
    """The exit code of an interruption: 143 for SIGTERM, 130 for Ctrl-C."""
    return ExitCode.TERMINATED if isinstance(exc, Terminated) else ExitCode.INTERRUPTED


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message, or its type's name."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def classify(exc: BaseException) -> tuple[ExitCode, str]:
    """(exit code, one-line message) for an exception that reached a command's top."""
    from twin_cosim.twin.component import StopSimulation

    if isinstance(exc, KeyboardInterrupt):
        return interrupt_code(exc), "interrupted" + (
            " (SIGTERM)" if isinstance(exc, Terminated) else ""
        )
    if isinstance(exc, InputError):
        return ExitCode.BAD_INPUT, one_line(exc)
    if isinstance(exc, StopSimulation):
        code = ExitCode.DIVERGED if exc.code == "diverged" else ExitCode.COMPONENT_FAILED
        return code, one_line(exc)
    if isinstance(exc, OSError) and exc.filename is not None:
        # A file the user named that cannot be read or written (checked paths raise
        # InputError; this is the net for the rest).
        return ExitCode.BAD_INPUT, f"{exc.filename}: {exc.strerror or one_line(exc)}"
    return ExitCode.PROBLEMS, (
        f"internal error: {type(exc).__name__}: {one_line(exc)} "
        "(a bug: please report it with the command line; TWIN_COSIM_DEBUG=1 shows the traceback)"
    )


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM while a result is written (a result folder, with its
    plots: about a second), then deliver the first to the handler it was held from (which
    ignores it if the job is stopping already: ``stop_on_first_interrupt``): a result is
    never cut in half by an interrupt."""
    pending: list[int] = []

    def hold(signum: int, frame: object) -> None:
        pending.append(signum)

    with _handling_interrupts(hold) as old:
        yield
    if pending:
        handler = old[pending[0]]
        if callable(handler):
            handler(pending[0], None)
        elif handler == signal.SIG_DFL:
            raise Terminated() if pending[0] == signal.SIGTERM else KeyboardInterrupt()

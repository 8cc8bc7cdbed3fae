"""The compiled MPC path (controller/cpp, built by ``native_build``), if it was built.

``module()`` is the extension or None; without it the Python path runs, and the first
caller says so once on stderr. ``TWIN_COSIM_COMPILED=0`` chooses the Python path (the
reference the compiled one is tested against) even where the module exists.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np

from twin_cosim.twin.master import ChainFactory
from twin_cosim.twin.observers import (
    BoundsTest,
    RowGatherer,
    RowWriter,
    StateCheck,
    StateChecker,
    within_bounds,
)
from twin_cosim.twin.outcome import InputError

_loaded: list[ModuleType | None] = []


def wanted() -> bool:
    value = os.environ.get("TWIN_COSIM_COMPILED", "1")
    if value not in ("0", "1"):
        raise InputError(f"TWIN_COSIM_COMPILED={value!r}: set it to 1 (compiled) or 0 (Python)")
    return value == "1"


def module() -> ModuleType | None:
    """The extension, or None where it is not built or not wanted."""
    if not wanted():
        return None
    if not _loaded:
        try:
            # Crocoddyl's and Pinocchio's bindings first: loading them loads the shared
            # libraries (and those they need) that the module links against.
            import crocoddyl  # noqa: F401
            import pinocchio  # noqa: F401

            _native = importlib.import_module("twin_cosim.controller._native")
        except ImportError as e:
            print(
                f"twin-cosim: the compiled MPC path is not available ({e}); the Python path "
                "runs (make builds it: python -m twin_cosim.controller.native_build)",
                file=sys.stderr,
            )
            _native = None
        _loaded.append(_native)
    return _loaded[0]


def kernel_chain() -> ChainFactory | None:
    """The master's chain of compiled kernels (``Execution(chain=...)``), or None."""
    ext = module()
    return None if ext is None else ext.KernelChain


def delay_line() -> Callable[..., Any] | None:
    """The delay block's kernel factory (``DelayBlock(line=...)``), or None."""
    ext = module()
    return None if ext is None else ext.DelayLine


def noise_adder() -> Callable[..., Any] | None:
    """The noise block's kernel factory (``NoiseBlock(adder=...)``), or None."""
    ext = module()
    if ext is None:
        return None
    return lambda qi, vi, qo, vo, q_std, v_std, draws: ext.NoiseAdder(
        qi, vi, qo, vo, q_std, v_std, draws, len(draws)
    )


def row_gatherer() -> RowGatherer:
    """The recorder's rows (``TimeSeriesRecorder(gather=...)``): compiled, or numpy's
    ``RowWriter``."""
    ext = module()
    if ext is None:
        return RowWriter
    return lambda signals, chunk: ext.RowGather(list(signals), chunk, len(chunk))


def bounds_test() -> BoundsTest:
    """The per-sample bounds test of deploy's guard: compiled, or Python's
    ``within_bounds``."""
    ext = module()
    if ext is None:
        return within_bounds

    def bounds(q, v, lo, hi, v_hi=None):
        return ext.StateBounds(q, v, *_own_bounds(q, lo, hi, v_hi)).within

    return bounds


def state_check() -> StateChecker:
    """The divergence monitor's per-sample judgement (``DivergenceMonitor(check=...)``):
    compiled, or Python's ``StateCheck``."""
    ext = module()
    if ext is None:
        return StateCheck

    def check(q, v, lo, hi, v_hi, saturated, max_samples):
        return ext.StateCheck(q, v, *_own_bounds(q, lo, hi, v_hi), saturated, int(max_samples))

    return check


def _own_bounds(q, lo, hi, v_hi):
    """The bounds as the compiled tests read them: floats of their own, one per joint (as
    ``within_bounds`` takes them: a copy when the test is made)."""
    n = np.shape(q)
    lo, hi = (np.array(np.broadcast_to(b, n), dtype=float) for b in (lo, hi))
    if v_hi is not None:
        v_hi = np.array(np.broadcast_to(v_hi, n), dtype=float)
    return lo, hi, v_hi

"""Integer time: the master counts nanoseconds, never accumulates floats."""

from __future__ import annotations

MAX_STOP_TIME = 1e6  # s: a typo guard on a run's simulated time (11.6 days)

NS_PER_S = 1_000_000_000


def to_ns(seconds: float) -> int:
    """Seconds to integer nanoseconds (rounded to the nearest ns)."""
    return round(seconds * NS_PER_S)


def to_s(ns: int) -> float:
    return ns / NS_PER_S


def period_steps(rate_hz: float, base_step_ns: int) -> int:
    """How many base steps one period of ``rate_hz`` spans; it must divide exactly."""
    period_ns = NS_PER_S / rate_hz
    steps = round(period_ns / base_step_ns)
    if steps < 1 or abs(steps * base_step_ns - period_ns) > 1e-6:
        raise ValueError(
            f"{rate_hz:g} Hz is not a whole multiple of the {base_step_ns / 1e6:g} ms base step"
        )
    return steps

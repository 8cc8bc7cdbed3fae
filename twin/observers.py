"""Observers: recording and checking beside the loop, never inside a component.

``TimeSeriesRecorder`` copies chosen signals into preallocated chunks and writes each
full chunk out (Parquet row groups or CSV rows), so a run that stops early still leaves
everything recorded up to its last step. ``DivergenceMonitor`` stops a run whose state
is not finite, leaves the joint limits, or saturates the torque for too long.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from operator import le
from pathlib import Path
from typing import Any

import numpy as np

from twin_cosim.twin.component import StopSimulation
from twin_cosim.twin.limits import JointLimits, joint_label
from twin_cosim.twin.master import Observer
from twin_cosim.twin.outcome import deferred_signals
from twin_cosim.twin.ur10e_params import CONTROL_PERIOD

Derived = tuple[list[str], Callable[[np.ndarray], np.ndarray]]
# gather(signals, chunk) -> rows as RowWriter's (RowWriter, or a compiled one).
RowGatherer = Callable[[tuple[np.ndarray, ...], np.ndarray], Any]
# bounds(q, v, lo, hi, v_hi or None) -> within(): q, v finite, lo <= q <= hi, |v| <= v_hi
# (the bounds: anything that broadcasts to q's shape).
BoundsTest = Callable[..., Callable[[], bool]]
# check(q, v, lo, hi, v_hi or None, saturated or None, max_samples) -> a check as
# StateCheck's (StateCheck, or a compiled one).
StateChecker = Callable[..., Any]


class RowWriter:
    """The recorder's rows in numpy (the reference a compiled one is tested against):
    ``tick(t_ns)`` writes t and the signals into the chunk's next row and returns 1 when
    the chunk is full (0 before); ``rows`` counts the rows written since ``clear()``."""

    kernel = None  # run from Python

    def __init__(self, signals: tuple[np.ndarray, ...], chunk: np.ndarray) -> None:
        self.signals, self.chunk = signals, chunk
        self.rows = 0

    def tick(self, t_ns: int) -> int:
        n = self.rows
        if n >= len(self.chunk):
            raise IndexError("RowWriter.tick: the chunk is full (clear it)")
        row = self.chunk[n]
        row[0] = t_ns * 1e-9
        # One np.concatenate, not a slice assignment per signal.
        np.concatenate(self.signals, out=row[1:])
        self.rows = n + 1
        return 1 if self.rows == len(self.chunk) else 0

    def clear(self) -> None:
        self.rows = 0


def within_bounds(
    q: np.ndarray,
    v: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    v_hi: np.ndarray | None = None,
) -> Callable[[], bool]:
    """The monitor's per-sample test in Python (the reference a compiled one is tested
    against): on Python floats, a quarter of the time of numpy's comparisons and
    reductions on six-element arrays, the same IEEE comparisons."""
    n = np.shape(q)
    lo_, hi_ = np.broadcast_to(lo, n).tolist(), np.broadcast_to(hi, n).tolist()
    v_hi_ = None if v_hi is None else np.broadcast_to(v_hi, n).tolist()
    # Finite bounds on q and v reject a non-finite state by themselves (every comparison
    # with NaN is false, an inf is beyond them): no separate test needed.
    test_finite = not all(map(math.isfinite, [*lo_, *hi_, *(v_hi_ or [math.inf])]))

    def within() -> bool:
        qs = q.tolist()
        ok = all(map(le, lo_, qs)) and all(map(le, qs, hi_))
        if ok and v_hi_ is not None:
            ok = all(map(le, map(abs, v.tolist()), v_hi_))
        if ok and test_finite:
            # A NaN or inf anywhere makes the sum non-finite.
            ok = math.isfinite(q @ q + v @ v)
        return ok

    return within


class StateCheck:
    """The divergence monitor's per-sample judgement in Python (the reference a compiled
    one is tested against): ``tick(t_ns)`` is 1 when the state fails ``within_bounds``,
    2 when ``saturated[0]`` has been non-zero for ``max_samples`` samples in a row
    (``saturated_run`` of them so far), else 0."""

    kernel = None  # run from Python

    def __init__(
        self,
        q: np.ndarray,
        v: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        v_hi: np.ndarray | None,
        saturated: np.ndarray | None,
        max_samples: int,
    ) -> None:
        self._within = within_bounds(q, v, lo, hi, v_hi)
        self._saturated = saturated
        self.max_samples = max_samples
        self.saturated_run = 0

    def tick(self, t_ns: int) -> int:
        if not self._within():
            return 1
        if self._saturated is not None:
            self.saturated_run = self.saturated_run + 1 if self._saturated[0] else 0
            if self.saturated_run >= self.max_samples:
                return 2
        return 0


class TimeSeriesRecorder(Observer):
    def __init__(
        self,
        signals: dict[str, tuple[np.ndarray, list[str]]],
        path: str | Path | None = None,
        chunk_rows: int = 5000,
        derived: dict[str, Derived] | None = None,
        gather: RowGatherer = RowWriter,
    ) -> None:
        """signals: name -> (buffer, column names); the buffer is read at each sample.
        derived: name -> (column names, f), columns computed from a whole chunk of the
        raw columns at once (f(rows) -> (len(rows), len(names))), so that values that
        cost a Python loop per sample (a reference, a forward kinematics) are vectorised
        and never computed in the loop. path: .parquet or .csv; None keeps the samples in
        memory only (it may be set until the run starts). gather: what copies a sample
        into the chunk (``RowWriter``, or a compiled one with its contract: then the
        recorder's ``kernel``)."""
        self.signals = list(signals.values())
        self.derived = list((derived or {}).values())
        raw = ["t"] + [c for _, cols in self.signals for c in cols]
        self.raw_columns = raw
        self.columns = raw + [c for cols, _ in self.derived for c in cols]
        self.path = Path(path) if path is not None else None
        self.chunk_rows = chunk_rows
        self._buf = np.empty((chunk_rows, len(raw)))
        self._chunks: list[np.ndarray] = []
        self._writer = None
        arrays = tuple(np.ravel(arr) if np.ndim(arr) != 1 else arr for arr, _ in self.signals)
        for a, (arr, cols) in zip(arrays, self.signals):
            if a.size != len(cols) or not np.shares_memory(a, arr):
                raise ValueError(
                    f"recorded signal {cols}: an array of {len(cols)} the recorder can read "
                    f"in place is needed, got shape {np.shape(arr)}"
                )
        self._rows = gather(arrays, self._buf)
        self.kernel = self._rows.kernel

    def setup(self, t0_ns: int) -> None:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self.path.exists():
                self.path.unlink()

    def observe(self, t_ns: int) -> None:
        if self._rows.tick(t_ns):
            self._flush()

    def kernel_said(self, code: int, t_ns: int) -> None:
        self._flush()  # 1: the chunk is full

    def _complete(self, raw: np.ndarray) -> np.ndarray:
        """Raw rows plus the derived columns."""
        if not self.derived or len(raw) == 0:
            return raw if not self.derived else np.empty((0, len(self.columns)))
        return np.hstack([raw, *(f(raw) for _, f in self.derived)])

    def _flush(self) -> None:
        if self._rows.rows == 0:
            return
        # A Ctrl-C inside the write (pyarrow's import and first write take ~0.1 s) would
        # leave the rows neither buffered nor written: it is delivered after it.
        with deferred_signals():
            self._write_chunk()

    def _write_chunk(self) -> None:
        chunk = self._complete(self._buf[: self._rows.rows].copy())
        self._chunks.append(chunk)
        self._rows.clear()
        if self.path is None:
            return
        if self.path.suffix == ".csv":
            header = not self.path.exists()
            with open(self.path, "a") as f:
                if header:
                    f.write(",".join(self.columns) + "\n")
                np.savetxt(f, chunk, delimiter=",", fmt="%.17g")
        else:
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.table({c: chunk[:, j] for j, c in enumerate(self.columns)})
            if self._writer is None:
                self._writer = pq.ParquetWriter(self.path, table.schema)
            self._writer.write_table(table)

    def teardown(self) -> None:
        self._flush()
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def array(self) -> np.ndarray:
        """Everything recorded so far, (rows, columns)."""
        parts = [*self._chunks, self._complete(self._buf[: self._rows.rows])]
        return np.concatenate(parts) if parts else np.empty((0, len(self.columns)))


class DivergenceMonitor(Observer):
    """Stops the run (code ``diverged``) on a non-finite state, a joint beyond its position
    limits (plus ``limit_margin``) or far beyond its velocity limit (``v_max``, e.g. twice
    the robot's: a blow-up that is still finite; the default task's start-up transient
    reaches 1.19 times the wrist limit, so the limit itself would be too tight for a
    divergence judge — the robot's own protective stop is the deploy watchdog's job), or
    torque saturation lasting ``max_saturation`` seconds. The one judge of divergence for
    every plant: plants report their state, whatever it is."""

    def __init__(
        self,
        q: np.ndarray,
        v: np.ndarray,
        q_min: np.ndarray,
        q_max: np.ndarray,
        saturated: np.ndarray | None = None,
        max_saturation: float = 0.2,
        limit_margin: float = 0.0,
        sample_period: float = CONTROL_PERIOD,
        v_max: np.ndarray | None = None,
        check: StateChecker = StateCheck,
    ) -> None:
        """check: the per-sample judgement (``StateCheck``, or a compiled one with its
        contract: then the monitor's ``kernel``)."""
        self.q, self.v, self.saturated = q, v, saturated
        self.v_max = None if v_max is None else np.asarray(v_max, dtype=float)
        self.q_lo, self.q_hi = q_min - limit_margin, q_max + limit_margin
        self.max_sat_samples = max(1, round(max_saturation / sample_period))
        self._check = check(q, v, self.q_lo, self.q_hi, self.v_max, saturated, self.max_sat_samples)
        self.kernel = self._check.kernel

    def observe(self, t_ns: int) -> None:
        # One cheap test per sample (500 Hz); the diagnosis only when it fails.
        code = self._check.tick(t_ns)
        if code:
            self.kernel_said(code, t_ns)

    def kernel_said(self, code: int, t_ns: int) -> None:
        if code == 1:
            self._diagnose(t_ns)
        raise StopSimulation(
            f"torque saturated for {self._check.saturated_run} consecutive samples up to "
            f"t = {t_ns * 1e-9:.3f} s",
            t_ns,
            "diverged",
        )

    def _diagnose(self, t_ns: int) -> None:
        """Raise the StopSimulation that says what is wrong with the state."""
        q, v = self.q, self.v
        t = t_ns * 1e-9
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            raise StopSimulation(f"state is not finite at t = {t:.3f} s", t_ns, "diverged")
        limits = JointLimits(self.q_lo, self.q_hi, self.v_max, np.full(len(q), np.inf))
        j = limits.position_violation(q)
        if j is not None:
            raise StopSimulation(
                f"{joint_label(j)} left its position limits at t = {t:.3f} s (q = {q[j]:.3f} rad)",
                t_ns,
                "diverged",
            )
        j = limits.velocity_violation(v)
        raise StopSimulation(
            f"{joint_label(j)} is far beyond its velocity limit at t = {t:.3f} s "
            f"(|v| = {abs(v[j]):.3g} rad/s > the bound {self.v_max[j]:.3g} rad/s)",
            t_ns,
            "diverged",
        )

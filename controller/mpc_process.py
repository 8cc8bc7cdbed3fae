"""The MPC in a process of its own, talking to the 500 Hz loop through shared memory.

Crocoddyl's Python binding holds the GIL for the whole ``solve`` (bench/README.md): an
MPC thread would stall the 500 Hz loop for a millisecond or more at every call. So the
MPC runs in its own process (``MpcProcess``), and the two exchange the state and the
plan through one block of shared memory (a ``multiprocessing`` RawArray: an mmap both
processes map, handed to the child once at its start) of fixed layout: no pickling per
call, no queue, no lock the loop could wait on.

Each record (the state, the plan) is guarded by a sequence counter (a seqlock): the
writer makes it odd, writes, makes it even; a reader copies and keeps the copy only if
the counter was even and unchanged across the copy. The loop never waits for the MPC: it
uses the latest whole plan it finds. The MPC process is the same ``TorqueMpc`` as
``run``'s, built from the same ``RunConfig``; it solves at its rate (``mpc_rate``) from
the state of the tick it is due at, as ``run``'s MpcComponent does, and records each
call (t, solve time, iterations, cost) in the block for the summary.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback

import numpy as np

from twin_cosim.controller.mpc import MpcSolution

# flags: what the two processes tell each other, one float64 each.
STOP, READY, FAILED, CALLS = range(4)
N_FLAGS = 8
POLL_S = 0.0001  # the MPC process's poll for a new state (it sleeps in between)


class SharedBlock:
    """Views into one shared block: flags, the state record, the plan record, the log of
    MPC calls. ``create`` makes it (the loop's side); the child builds its views over
    the same RawArray."""

    def __init__(self, raw, nq: int, horizon: int, calls: int):
        self.raw, self.nq, self.horizon, self.max_calls = raw, nq, horizon, calls
        buf = np.frombuffer(raw, dtype=np.float64)
        self.views: dict[str, np.ndarray] = {}
        k = 0
        for name, n in self.sizes(nq, horizon, calls).items():
            self.views[name] = buf[k : k + n]
            k += n
        self.flags = self.views["flags"]
        # The records' parts, as views made once (the loop writes and reads them at 500 Hz).
        state, plan, nx = self.views["state"], self.views["plan"], 2 * nq
        self._state, self._state_q, self._state_v = state, state[2 : 2 + nq], state[2 + nq :]
        self._plan, self._plan_body = plan, plan[1:]
        self._xs_end = 6 + (horizon + 1) * nx

    @staticmethod
    def sizes(nq: int, horizon: int, calls: int) -> dict[str, int]:
        nx = 2 * nq
        return {
            "flags": N_FLAGS,
            "state": 2 + nx,  # seq, t, q, v
            # seq, t0, dt, cost, iterations, solve_time, converged, xs, us
            "plan": 7 + (horizon + 1) * nx + horizon * nq,
            "calls": 4 * calls,  # t, solve time, iterations, cost per call
        }

    @classmethod
    def create(cls, ctx, nq: int, horizon: int, calls: int) -> SharedBlock:
        raw = ctx.RawArray("d", sum(cls.sizes(nq, horizon, calls).values()))  # zeroed
        return cls(raw, nq, horizon, calls)

    # -- the state: written by the loop every period, read by the MPC -----------------
    def write_state(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        s = self._state
        seq = float(s[0])
        s[0] = seq + 1.0  # odd: being written
        s[1] = t
        self._state_q[:] = q
        self._state_v[:] = v
        s[0] = seq + 2.0  # even: whole

    def read_state(self, x: np.ndarray) -> tuple[float, float] | None:
        """(seq, t) with x = [q; v] copied; None while being written or never written."""
        s = self.views["state"]
        seq = s[0]
        if seq == 0.0 or seq % 2.0:
            return None
        t = float(s[1])
        x[:] = s[2:]
        return (seq, t) if s[0] == seq else None

    # -- the plan: written by the MPC at each call, read by the loop -------------------
    def write_plan(self, sol: MpcSolution) -> None:
        p, nx, h = self.views["plan"], 2 * self.nq, self.horizon
        p[0] += 1.0
        p[1:7] = (sol.t0, sol.dt, sol.cost, sol.iterations, sol.solve_time, sol.converged)
        p[7 : 7 + (h + 1) * nx] = sol.xs.ravel()
        p[7 + (h + 1) * nx :] = sol.us.ravel()
        p[0] += 1.0

    def plan_seq(self) -> float:
        return float(self._plan[0])

    def read_plan(self) -> tuple[float, MpcSolution] | None:
        """(seq, a copy of the latest whole plan); None while one is being written."""
        seq = float(self._plan[0])
        if seq == 0.0 or seq % 2.0:
            return None
        body = self._plan_body.copy()  # one copy; the plan's arrays are views of it
        if self._plan[0] != seq:
            return None
        t0, dt, cost, iterations, solve_time, converged = body[:6].tolist()
        sol = MpcSolution(
            t0, dt, body[6 : self._xs_end].reshape(self.horizon + 1, 2 * self.nq),
            body[self._xs_end :].reshape(self.horizon, self.nq), cost, int(iterations),
            solve_time, bool(converged),
        )  # fmt: skip
        return seq, sol

    def record_call(self, sol: MpcSolution) -> None:
        k = int(self.flags[CALLS])
        if k < self.max_calls:
            self.views["calls"][4 * k : 4 * k + 4] = (
                sol.t0, sol.solve_time, sol.iterations, sol.cost,
            )  # fmt: skip
            self.flags[CALLS] = k + 1

    def calls(self) -> np.ndarray:
        k = min(int(self.flags[CALLS]), self.max_calls)
        return self.views["calls"][: 4 * k].reshape(k, 4).copy()


def _serve(raw, config_dict: dict, nq: int, horizon: int, calls: int) -> None:
    """The MPC process: the same TorqueMpc as ``run`` on the same RunConfig, called at
    each MPC tick from the loop's state at that tick (or the first one after it)."""
    from twin_cosim.controller.closed_loop import validate
    from twin_cosim.controller.mpc import TorqueMpc
    from twin_cosim.controller.run_config import RunConfig

    block = SharedBlock(raw, nq, horizon, calls)
    try:
        config = RunConfig.from_dict(config_dict)
        trajectory = validate(config)
        mpc = TorqueMpc(config.robot_description().build(), trajectory, config.params, config.mpc)
        period = 1.0 / config.mpc_rate
        x = np.zeros(2 * nq)
        due, last = 0.0, 0.0
        block.flags[READY] = 1.0
        parent = os.getppid()
        while not block.flags[STOP]:
            state = block.read_state(x)
            if state is None or state[0] == last or state[1] < due - 1e-9:
                if os.getppid() != parent:  # the loop's process is gone (killed): so are we
                    return
                time.sleep(POLL_S)
                continue
            last, t = state
            sol = mpc.solve(t, x)
            if not sol.is_finite():
                raise FloatingPointError(f"the MPC returned a non-finite plan at t = {t:.3f} s")
            block.write_plan(sol)
            block.record_call(sol)
            # The next tick; a solve that overran its slot skips to the next one due.
            due = (np.floor(t / period + 1e-9) + 1.0) * period
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: the loop stops us
        pass
    except BaseException:
        traceback.print_exc()
        block.flags[FAILED] = 1.0


class MpcProcess:
    """Start the MPC process on ``config`` (a RunConfig); ``block`` is the shared block.
    A context manager: leaving it stops the process and frees the block."""

    def __init__(self, config, horizon: int, duration: float) -> None:
        nq = 6
        calls = int(duration * config.mpc_rate) + 16
        # spawn: a clean interpreter (no inherited threads, BLAS pools or signal state).
        ctx = mp.get_context("spawn")
        self.block = SharedBlock.create(ctx, nq, horizon, calls)
        self.process = ctx.Process(
            target=_serve,
            args=(self.block.raw, config.to_dict(), nq, horizon, calls),
            name="twin-cosim-mpc",
            daemon=True,
        )

    def __enter__(self) -> MpcProcess:
        self.process.start()
        return self

    def wait_ready(self, timeout: float) -> str | None:
        """None once the MPC is built and waiting; else why not."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.block.flags[FAILED]:
                return "the MPC process failed while starting (its traceback is above)"
            if self.block.flags[READY]:
                return None
            if not self.process.is_alive():
                return f"the MPC process exited while starting (exit code {self.process.exitcode})"
            time.sleep(0.01)
        return f"the MPC process was not ready after {timeout:g} s"

    def problem(self) -> str | None:
        if self.block.flags[FAILED]:
            return "the MPC process failed (its traceback is above)"
        if not self.process.is_alive():
            return f"the MPC process died (exit code {self.process.exitcode})"
        return None

    def __exit__(self, *exc) -> None:
        self.block.flags[STOP] = 1.0
        self.process.join(timeout=5.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=2.0)

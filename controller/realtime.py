"""The real-time controller: ``run``'s MPC and feedback law, paced by the clock.

    result = run_realtime(config, io)      # io: TwinIO (the dry run) or UrRtdeIO (the arm)

One loop for the twin and the robot; what differs is only ``io`` (``controller.robot_io``).
Each 2 ms period: read the state, publish it to the MPC process, take the latest whole
plan, compute the feedback law (``FeedbackLaw.command``, the very function ``run`` uses)
at the period's time, check the watchdogs, send the torque, record, wait for the period's
end. The MPC runs in its own process at its rate (``controller.mpc_process``) and never
blocks the loop: the loop interpolates whatever plan is newest at the time it applies
it, and records the plan's age.

Task time is the tick count times 2 ms (as in ``run``); the loop measures how late each
period started (its jitter) and how long its own work took.

Watchdogs (``Watchdogs``), checked every period; the first that trips stops the robot
(``io.stop()``), ends the loop, and is the result's ``stop`` (its code and reason):
deadline misses (more than ``max_misses`` periods started over ``miss_tolerance_s``
late within ``miss_window_s``), a plan older than ``max_plan_age_s`` (the MPC stalled:
past its 50 ms horizon the plan has nothing left to say), a tracking error above
``max_tracking_error_m``, the torque saturated longer than ``max_saturated_s``, a joint
within ``joint_margin_rad`` of its limit or over ``velocity_fraction`` of its speed
limit (``twin.limits.JointLimits``, the judgement serve's protective stop makes, and the
joint named as it names it), a non-finite state or torque, the robot's own ``problem()``
(lost connection, program stopped, protective stop; also asked why when the robot does
not take a torque), the MPC process failing. Ctrl-C and SIGTERM stop the robot the same
way. In every case the log up to the stop is kept. Each bound has a range that makes
sense (``Watchdogs``; ``Watchdogs.load`` reads them from a file).
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from twin_cosim.controller import native
from twin_cosim.controller.closed_loop import start_configuration, validate
from twin_cosim.controller.feedback import FeedbackLaw
from twin_cosim.controller.mpc_process import MpcProcess
from twin_cosim.controller.robot_io import PERIOD, RobotIO
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.twin.limits import JointLimits, joint_label
from twin_cosim.twin.outcome import Terminated, deferred_signals
from twin_cosim.twin.ur10e_params import JOINTS

FIRST_PLAN_TIMEOUT_S = 60.0  # the MPC process starts (imports, model) and solves once
PROBLEM_EVERY = 25  # periods between two calls of io.problem() (50 ms): it costs RTDE reads

# Columns of the loop's own record (loop.parquet), one row per period.
COLUMNS = (
    ["t", "late_s", "work_s", "plan_age_s", "saturated"]
    + [f"q_{j}" for j in JOINTS]
    + [f"v_{j}" for j in JOINTS]
    + [f"u_{j}" for j in JOINTS]
    + [f"tau_{j}" for j in JOINTS]
    + ["p_x", "p_y", "p_z", "p_des_x", "p_des_y", "p_des_z"]
)


@dataclass
class Stop:
    code: str  # "completed", "deadline", "plan_age", "tracking", "saturation", "limits",
    # "non_finite", "robot", "mpc", "interrupted", "terminated"
    reason: str
    t: float


@dataclass
class RealtimeResult:
    stop: Stop
    columns: list[str]
    rows: np.ndarray  # (periods run, len(columns))
    calls: np.ndarray  # (MPC calls, 4): t, solve time, iterations, cost
    watchdogs: Watchdogs = field(default_factory=Watchdogs)
    # The robot's timestamp of the task's first state (the RTDE log's clock; 0 on the twin).
    log_time_at_start: float = float("nan")

    @property
    def completed(self) -> bool:
        return self.stop.code == "completed"


class _Guard:
    """The watchdogs' running state (counters over the periods), over the loop's q, v and
    tau, bound once."""

    def __init__(self, w: Watchdogs, robot, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> None:
        self.w = w
        self.q, self.v, self.tau = q, v, tau
        self.misses: list[float] = []
        self.saturated_since: float | None = None
        # the one judgement of the limits (twin.limits), with the watchdogs' margins
        self.limits = lim = JointLimits.of(robot).scaled(
            position_margin=w.joint_margin_rad, velocity_fraction=w.velocity_fraction
        )
        # One test a period that a state inside every bound passes (finite, within the
        # position range, |v| <= the speed bound, which implies |v| / bound <= 1): only
        # when it fails are the limits judged one by one (their verdict, their joint).
        self._inside = native.bounds_test()(q, v, lim.q_min, lim.q_max, lim.v_max)

    def check(self, t, late, age, error, sat, tau_finite: bool) -> Stop | None:
        w, q, v = self.w, self.q, self.v
        inside = tau_finite and self._inside()
        if not inside and not (
            np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(self.tau).all()
        ):
            return Stop("non_finite", "a non-finite state or torque", t)
        if late > w.miss_tolerance_s:
            self.misses.append(t)
            self.misses = [m for m in self.misses if m > t - w.miss_window_s]
            if len(self.misses) > w.max_misses:
                return Stop(
                    "deadline",
                    f"{len(self.misses)} periods started over {w.miss_tolerance_s * 1e3:g} ms "
                    f"late within {w.miss_window_s:g} s (this one {late * 1e3:.2f} ms)",
                    t,
                )
        if age > w.max_plan_age_s:
            return Stop("plan_age", f"the MPC's plan is {age * 1e3:.1f} ms old (stalled)", t)
        if error > w.max_tracking_error_m:
            return Stop("tracking", f"tracking error {error * 1e3:.1f} mm", t)
        if sat:
            if self.saturated_since is None:
                self.saturated_since = t
            held = t - self.saturated_since
            if held > w.max_saturated_s:
                return Stop("saturation", f"torque saturated for {held:.3f} s", t)
        else:
            self.saturated_since = None
        if inside:
            return None
        j = self.limits.position_violation(q)
        if j is not None:
            return Stop("limits", f"{joint_label(j)} at {q[j]:.3f} rad, near its limit", t)
        j = self.limits.velocity_violation(v)
        if j is not None:
            return Stop("limits", f"{joint_label(j)} at {v[j]:.2f} rad/s, near its speed limit", t)
        return None


def prepare(config):
    """The trajectory and robot of ``config`` (checked like a run), and its start pose."""
    trajectory = validate(config)
    robot = config.robot_description().build()
    return trajectory, robot, start_configuration(robot, trajectory)


def run_realtime(
    config,
    io: RobotIO,
    watchdogs: Watchdogs | None = None,
    progress=None,
    duration: float | None = None,
    hold: contextlib.ExitStack | None = None,
) -> RealtimeResult:
    """Run ``config``'s task on ``io`` in real time; ``io`` is connected, at the start
    pose, and recording. ``progress(t)``: called about every 0.1 s of task time. The robot
    is stopped on every path out (``io.stop()``). ``hold``: from the loop's end on, Ctrl-C
    and SIGTERM are held on it (``twin.outcome.deferred_signals``) until the caller, having
    written the result, closes it: the stop sequence and the record are never cut short,
    and a signal that lands then is delivered when it is closed."""
    w = watchdogs or Watchdogs()
    trajectory, robot, _ = prepare(config)
    law = FeedbackLaw(robot, config.params, config.plan_mode)
    duration = duration if duration is not None else config.end_time
    n_periods = round(duration / PERIOD)
    rows = np.full((n_periods, len(COLUMNS)), np.nan)
    nq = robot.nq
    q, v = np.zeros(nq), np.zeros(nq)
    tau, u, p, saturated = np.zeros(nq), np.zeros(nq), np.zeros(3), np.zeros(1)
    command = law.bind(q, v, tau, u, p, saturated)  # q, v read in place by io.read
    guard = _Guard(w, robot, q, v, tau)
    # The reference at every period's time, computed once (the same values one by one).
    p_des_all = trajectory.positions(np.arange(n_periods) * PERIOD)
    p_des_rows = p_des_all.tolist()
    k = 0
    previous = 0.0  # when the period before began (monotonic clock)
    log_start = float("nan")
    stop: Stop | None = None
    with MpcProcess(config, config.mpc.horizon, duration) as mpc, _no_gc():
        block = mpc.block
        try:
            problem = mpc.wait_ready(FIRST_PLAN_TIMEOUT_S)
            io.read(q, v)
            block.write_state(0.0, q, v)
            plan = _first_plan(mpc, problem)
            if isinstance(plan, Stop):
                stop, plan = plan, None
            seq, sol = plan if plan is not None else (0.0, None)
            while stop is None and k < n_periods:
                token = io.start_period()
                started = time.monotonic()
                t = k * PERIOD
                # How late this period began after the one before: ur_rtde's waitPeriod
                # keeps the period from each start (no absolute schedule to fall behind).
                late = 0.0 if k == 0 else started - (previous + PERIOD)
                previous = started
                stamp = io.read(q, v)
                if k == 0:
                    log_start = stamp
                block.write_state(t, q, v)
                if block.plan_seq() != seq:
                    newer = block.read_plan()
                    if newer is not None:
                        seq, sol = newer
                finite = command(sol, t)
                sat = saturated[0] == 1.0
                error = math.dist(p.tolist(), p_des_rows[k])
                age = t - sol.t0
                stop = guard.check(t, late, age, error, sat, finite)
                if stop is None and k % PROBLEM_EVERY == 0:
                    stop = _problem(io, mpc, t)
                if stop is None and not io.command(tau):
                    # the robot's own state says why (a protective stop, a lost connection)
                    why = io.problem() or "the robot did not take the torque command"
                    stop = Stop("robot", why, t)
                row = rows[k]
                row[0:5] = (t, late, time.monotonic() - started, age, float(sat))
                row[5:11], row[11:17], row[17:23], row[23:29] = q, v, u, tau
                row[29:32] = p
                k += 1
                if progress is not None and k % 50 == 0:
                    progress(t)
                if stop is None:
                    io.wait_period(token)
            if stop is None:
                stop = Stop("completed", "the task ran to its end", k * PERIOD)
        except Terminated:
            stop = Stop("terminated", "SIGTERM", k * PERIOD)
        except KeyboardInterrupt:
            stop = Stop("interrupted", "Ctrl-C", k * PERIOD)
        finally:
            if hold is not None:
                hold.enter_context(deferred_signals())
            io.stop()
        calls = block.calls()
    rows[:k, 32:35] = p_des_all[:k]
    return RealtimeResult(stop, list(COLUMNS), rows[:k], calls, w, log_start)


@contextlib.contextmanager
def _no_gc():
    """No garbage collection inside the loop: a full collection with Pinocchio, Crocoddyl
    and pyarrow loaded takes milliseconds, a missed period. The loop allocates little (a
    few small arrays a period); what it leaves is collected after."""
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _problem(io: RobotIO, mpc: MpcProcess, t: float) -> Stop | None:
    why = io.problem()
    if why is not None:
        return Stop("robot", why, t)
    why = mpc.problem()
    return Stop("mpc", why, t) if why is not None else None


def _first_plan(mpc: MpcProcess, problem: str | None):
    """(seq, plan) of the first solve, from the state at t = 0; a Stop if none comes."""
    if problem is not None:
        return Stop("mpc", problem, 0.0)
    end = time.monotonic() + FIRST_PLAN_TIMEOUT_S
    while time.monotonic() < end:
        plan = mpc.block.read_plan()
        if plan is not None:
            return plan
        why = mpc.problem()
        if why is not None:
            return Stop("mpc", why, 0.0)
        time.sleep(0.001)
    return Stop("mpc", f"no MPC plan within {FIRST_PLAN_TIMEOUT_S:g} s", 0.0)

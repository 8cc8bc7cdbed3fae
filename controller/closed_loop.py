"""One closed-loop run on the twin: the Python function behind ``twin-cosim run``.

``assemble`` checks the configuration (``controller.run_config.validate``), solves the
start pose (``controller.preflight``) and wires the execution (base step 2 ms): optional
sensor noise, the MPC at its rate, the feedback at 500 Hz, optional actuation delay, the
plant at 500 Hz (its own internal step inside); a recorder just before the plant steps
(row t holds the state at t and the command computed from it) and a divergence monitor
after it. ``simulate`` runs it and writes the result folder whole (``twin.outputs``):
every input, the FMU's loading included, is checked before the first byte is written.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin_cosim.controller import native
from twin_cosim.controller.components import FeedbackComponent, MpcComponent
from twin_cosim.controller.feedback import FeedbackLaw
from twin_cosim.controller.metrics import summarize, tool_positions, tool_rotation, tracking_error
from twin_cosim.controller.mpc import TorqueMpc
from twin_cosim.controller.preflight import start_configuration
from twin_cosim.controller.run_config import (
    BASE_STEP,
    FEEDBACK_RATE,
    MAX_MPC_LATENCY,
    MPC_RATES,
    RunConfig,
    validate,
)
from twin_cosim.controller.trajectories import Trajectory
from twin_cosim.twin.blocks import DelayBlock, NoiseBlock
from twin_cosim.twin.component import Component, StopSimulation
from twin_cosim.twin.limits import JointLimits
from twin_cosim.twin.master import Execution
from twin_cosim.twin.model import RobotModel
from twin_cosim.twin.observers import DivergenceMonitor, TimeSeriesRecorder
from twin_cosim.twin.outcome import InputError, deferred_signals
from twin_cosim.twin.outputs import ResultFolder
from twin_cosim.twin.plants.factory import make_plant
from twin_cosim.twin.ur10e_params import JOINTS
from twin_cosim.twin.versions import versions

__all__ = [
    "BASE_STEP",
    "FEEDBACK_RATE",
    "MPC_RATES",
    "ClosedLoop",
    "RunConfig",
    "RunResult",
    "assemble",
    "simulate",
    "validate",
    "versions",
]


@dataclass
class RunResult:
    summary: dict
    timeseries: np.ndarray
    columns: list[str]
    calls: np.ndarray  # (n_calls, 5): t, solve_time, iterations, cost, solve_cpu_time
    exit_code: int
    error: np.ndarray  # tracking error [m] at each recorded sample


@dataclass
class ClosedLoop:
    """A run assembled and checked, not started: the execution and the parts a caller
    reads after it."""

    config: RunConfig
    trajectory: Trajectory
    robot: RobotModel
    execution: Execution
    plant: Component
    mpc: MpcComponent
    recorder: TimeSeriesRecorder


def assemble(config: RunConfig) -> ClosedLoop:
    """Check the configuration and wire the execution; raises ``InputError``."""
    traj = validate(config)
    robot = config.robot_description().build()
    q0 = start_configuration(robot, traj)
    plant = make_plant(
        config.plant,
        robot,
        q0,
        config.plant_step,
        config.integrator,
        dict(config.start_values),
        config.twin.friction,
    )
    mpc_c = MpcComponent(TorqueMpc(robot, traj, config.params, config.mpc), config.mpc_latency)
    fb_c = FeedbackComponent(FeedbackLaw(robot, config.params, config.plan_mode))

    # Order within a base step: measure, plan, feed back, delay, then advance the plant.
    ex = Execution(BASE_STEP, chain=native.kernel_chain())
    sensor = plant
    if config.twin.noise is not None:
        n = config.twin.noise
        noise = NoiseBlock(robot.nq, n.q_std, n.v_std, config.seed, native.noise_adder())
        sensor = ex.add(noise, FEEDBACK_RATE)
        for port in ("q", "v"):
            ex.connect(plant, port, sensor, port)
    ex.add(mpc_c, config.mpc_rate)
    ex.add(fb_c, FEEDBACK_RATE)
    actuator = fb_c, "tau"
    if config.twin.delay > 0.0:
        block = DelayBlock(robot.nq, config.twin.delay, 1.0 / FEEDBACK_RATE, native.delay_line())
        delay = ex.add(block, FEEDBACK_RATE)
        ex.connect(fb_c, "tau", delay, "u")
        actuator = delay, "y"
    ex.add(plant, FEEDBACK_RATE)
    for port in ("q", "v"):
        ex.connect(sensor, port, mpc_c, port)
        ex.connect(sensor, port, fb_c, port)
    ex.connect(mpc_c, "plan", fb_c, "plan")
    ex.connect(*actuator, plant, "tau")

    recorder = _recorder(robot, traj, plant, fb_c, measured_is_true=config.twin.noise is None)
    ex.observe(recorder, FEEDBACK_RATE, before=plant)
    ex.observe(
        DivergenceMonitor(
            plant.outputs["q"],
            plant.outputs["v"],
            robot.q_min,
            robot.q_max,
            fb_c.outputs["saturated"],
            sample_period=1.0 / FEEDBACK_RATE,
            # Twice UR's joint speed limits: beyond them the simulation has blown up.
            v_max=2.0 * robot.v_max,
            check=native.state_check(),
        ),
        FEEDBACK_RATE,
    )
    return ClosedLoop(config, traj, robot, ex, plant, mpc_c, recorder)


def _recorder(
    robot: RobotModel,
    traj: Trajectory,
    plant: Component,
    fb_c: FeedbackComponent,
    measured_is_true: bool,
) -> TimeSeriesRecorder:
    """Columns: t, the true q and v at t, u and tau computed from them (or from their
    noisy measurement), the true tool0 position p and the reference p_des at t."""
    signals = {
        "q": (plant.outputs["q"], [f"q_{n}" for n in JOINTS]),
        "v": (plant.outputs["v"], [f"v_{n}" for n in JOINTS]),
        "u": (fb_c.outputs["u"], [f"u_{n}" for n in JOINTS]),
        "tau": (fb_c.outputs["tau"], [f"tau_{n}" for n in JOINTS]),
    }
    p_cols = ["p_x", "p_y", "p_z"]
    derived = {}
    if measured_is_true:
        # The feedback measured the true state: its tool0 position is the true one.
        signals["p"] = (fb_c.outputs["p"], p_cols)
    else:
        derived["p"] = (p_cols, lambda rows: tool_positions(robot, rows[:, 1 : 1 + robot.nq]))
    signals["sat"] = (fb_c.outputs["saturated"], ["saturated"])
    derived["p_des"] = (["p_des_x", "p_des_y", "p_des_z"], lambda rows: traj.sample(rows[:, 0])[0])
    derived["tool_rotation"] = (["tool_rotation"], tool_rotation(robot))
    return TimeSeriesRecorder(signals, derived=derived, gather=native.row_gatherer())


def simulate(
    config: RunConfig,
    out_dir: str | Path | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> RunResult:
    """Run ``config``; with ``out_dir``, write its result folder whole (an earlier run
    there is replaced only with ``overwrite``). Bad input raises ``InputError`` before
    anything is written; a run that diverges, fails or is interrupted returns normally
    with its status, exit code and everything recorded up to its end."""
    loop = assemble(config)
    folder = ResultFolder(out_dir, overwrite) if out_dir is not None else None
    try:
        loop.execution.initialize()  # an FMU is loaded here, before anything is written
    except StopSimulation as e:
        raise InputError(f"the plant cannot start: {e}") from None
    try:
        staging = folder.open() if folder is not None else None
        if staging is not None:
            _write_inputs(staging, config)
            loop.recorder.path = staging / "timeseries.parquet"
        bar = _ProgressBar(config) if progress else None
        outcome = loop.execution.run(config.end_time, progress=bar)
        # From here on, Ctrl-C and SIGTERM wait until the results are written (the plots
        # take about a second): what the run recorded is never thrown away.
        # (Only for a result folder: a tuning worker has no folder and ignores Ctrl-C.)
        with deferred_signals() if folder is not None else contextlib.nullcontext():
            if bar is not None:
                bar.close(outcome.t_end_ns)
            result = _results(loop, outcome, staging)
            if folder is not None:
                folder.commit()
        return result
    except BaseException:
        loop.execution.close()
        if folder is not None:
            folder.discard()
        raise


def resolve_mpc_latency(config: RunConfig, value: str, say=print, where="mpc_latency") -> float:
    """The MPC latency [s] that ``value`` asks for: seconds, or 'measured' (the median of
    100 solves of ``config``'s MPC on this machine, said with ``say`` unless it is None).
    ``where`` names the value in the error (the CLI: its flag)."""
    if value.strip().lower() == "measured":
        validate(config)  # a bad task is reported as such, not as a failed measurement
        latency = measure_mpc_latency(config)
        if say is not None:
            ms = latency * 1e3
            say(f"MPC latency measured on this machine: {ms:.3f} ms (median of 100 solves)")
        return latency
    try:
        latency = float(value)
    except ValueError:
        latency = math.nan
    if not (math.isfinite(latency) and 0.0 <= latency <= MAX_MPC_LATENCY):
        raise InputError(
            f"{where} must be 'measured' or seconds in [0, {MAX_MPC_LATENCY:g}], "
            f"got {value!r}; e.g. 0.0005"
        )
    return latency


def measure_mpc_latency(config: RunConfig, calls: int = 100) -> float:
    """This machine's MPC latency for ``config`` [s]: the median wall time of ``calls``
    warm-started solves at the MPC's rate along the start of the path, from the start
    state (the transient, where solves take longest, included)."""
    traj = validate(config)
    robot = config.robot_description().build()
    mpc = TorqueMpc(robot, traj, config.params, config.mpc)
    x = np.concatenate([start_configuration(robot, traj), np.zeros(robot.model.nv)])
    times = [mpc.solve(k / config.mpc_rate, x).solve_time for k in range(calls)]
    return float(np.median(times))


def _write_inputs(folder: Path, config: RunConfig) -> None:
    (folder / "config.json").write_text(
        json.dumps({"config": config.to_dict(), "versions": versions()}, indent=2) + "\n"
    )
    config.params.save(folder / "params.toml")


class _ProgressBar:
    """The master's progress callback (base steps) as a bar of simulated seconds."""

    def __init__(self, config: RunConfig) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=round(config.end_time, 3),
            unit="sim s",
            desc=f"run {config.task.trajectory}",
            file=sys.stderr,
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]",
        )

    def __call__(self, k: int) -> None:
        self.bar.n = round(k * BASE_STEP, 3)
        self.bar.refresh()

    def close(self, t_end_ns: int) -> None:
        self.bar.n = round(t_end_ns * 1e-9, 3)
        self.bar.close()


def _results(loop: ClosedLoop, outcome, folder: Path | None) -> RunResult:
    ts = loop.recorder.array()
    cols = loop.recorder.columns
    calls = np.array(loop.mpc.calls) if loop.mpc.calls else np.empty((0, 5))
    limits = JointLimits.of(loop.robot)
    summary = summarize(loop.config, loop.trajectory, ts, cols, calls, outcome, limits)
    err = tracking_error(ts, cols)
    if folder is not None:
        write_calls(folder / "mpc_calls.parquet", calls)
        (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if len(ts) > 1:
            from twin_cosim.controller.plots import plot_run

            i = cols.index("p_x")
            plot_run(folder, loop.trajectory, ts[:, 0], ts[:, i : i + 3], err, calls)
    return RunResult(summary, ts, cols, calls, summary["exit_code"], err)


def write_calls(path: Path, calls: np.ndarray) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = ["t", "solve_time", "iterations", "cost", "solve_cpu_time"]
    pq.write_table(pa.table({c: calls[:, i] for i, c in enumerate(cols)}), path)

"""One closed-loop run on the twin: the Python function behind ``twin-cosim run``.

Assembles the execution (base step 2 ms): MPC at its rate, feedback at 500 Hz, the plant
at 500 Hz (its own internal step inside), a recorder at 500 Hz and a divergence monitor;
runs it; computes the metrics; writes the artefacts. ``simulate`` validates every input
before anything is created on disk.
"""

from __future__ import annotations

import json
import platform
import sys
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

from controller.components import FeedbackComponent, MpcComponent
from controller.feedback import FeedbackLaw
from controller.ik import solve_ik
from controller.mpc import MpcConfig, TorqueMpc
from controller.params import MpcParams
from controller.trajectories import DEFAULT_CENTER, Trajectory, make_trajectory
from twin.blocks import DelayBlock, NoiseBlock
from twin.master import Execution, RunOutcome
from twin.model import RobotModel, Ur10eDescription
from twin.observers import DivergenceMonitor, TimeSeriesRecorder
from twin.plants.factory import check_plant_spec, describe_plant, make_plant
from twin.timebase import period_steps, to_ns
from twin.twin_config import TwinConfig

MPC_RATES = (125.0, 250.0, 500.0)
FEEDBACK_RATE = 500.0
BASE_STEP = 0.002

# Exit codes of a run (the CLI returns them; bad input, 2, never reaches a run).
EXIT_OK, EXIT_DIVERGED, EXIT_ERROR, EXIT_INTERRUPTED = 0, 3, 4, 130


@dataclass(frozen=True)
class RunConfig:
    plant: str = "pinocchio"
    trajectory: str = "hexagon"
    size: float = 0.10
    center: tuple[float, float, float] = DEFAULT_CENTER
    duration: float = 30.0
    # Simulated time [s]; None: the whole trajectory (= duration).
    stop_time: float | None = None
    plane: str = "xy"
    tilt_deg: float = 0.0
    mpc_rate: float = 250.0
    plan_mode: str = "interpolate"
    params: MpcParams = field(default_factory=MpcParams)
    mpc: MpcConfig = field(default_factory=MpcConfig)
    plant_step: float = 0.001
    integrator: str | None = None  # None: the plant's default
    start_values: tuple[tuple[str, float], ...] = ()
    payload_mass: float = 0.0
    twin: TwinConfig = field(default_factory=TwinConfig)
    seed: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["params"] = self.params.to_dict()
        d["center"] = list(self.center)
        d["start_values"] = dict(self.start_values)
        d["twin"] = self.twin.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        """Inverse of ``to_dict`` (for resuming a study from its study.json)."""
        d = dict(d)
        if "params" in d:
            d["params"] = MpcParams.from_dict(d["params"])
        if "mpc" in d:
            d["mpc"] = MpcConfig(**d["mpc"])
        if "center" in d:
            d["center"] = tuple(d["center"])
        if "start_values" in d:
            d["start_values"] = tuple(d["start_values"].items())
        if "twin" in d:
            d["twin"] = TwinConfig.from_dict(d["twin"])
        return cls(**d)


@dataclass
class RunResult:
    summary: dict
    timeseries: np.ndarray
    columns: list[str]
    calls: np.ndarray  # (n_calls, 4): t, solve_time, iterations, cost
    exit_code: int
    error: np.ndarray  # tracking error [m] at each recorded sample


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("twin-cosim", "pin", "crocoddyl", "numpy", "fmpy", "exudyn"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def validate(config: RunConfig) -> Trajectory:
    """Check everything a run needs; raise ValueError with a one-line reason."""
    if config.mpc_rate not in MPC_RATES:
        raise ValueError(
            f"MPC rate {config.mpc_rate:g} Hz is not supported; choose 125, 250 or 500"
        )
    check_plant_spec(config.plant)
    traj = make_trajectory(
        config.trajectory,
        config.size,
        config.center,
        config.duration,
        config.plane,
        config.tilt_deg,
    )
    period_steps(config.mpc_rate, to_ns(BASE_STEP))
    steps = config.twin.delay * FEEDBACK_RATE
    if abs(steps - round(steps)) > 1e-9:
        raise ValueError(
            f"delay {config.twin.delay:g} s is not a whole number of 2 ms control periods"
        )
    if config.stop_time is not None and not (0.0 < config.stop_time < 1e6):
        raise ValueError(f"stop time must be > 0 s, got {config.stop_time}")
    if not (0.0 < config.plant_step <= BASE_STEP):
        raise ValueError(f"plant step must be in (0, {BASE_STEP}] s, got {config.plant_step}")
    return traj


def start_configuration(robot: RobotModel, traj: Trajectory) -> np.ndarray:
    """IK at the path's start, then along it: every point must be reachable."""
    n_check = 12 if traj.circle_radius > 0 else len(traj.vertices) - 1
    ts = np.linspace(0.0, traj.duration, n_check, endpoint=False)
    p, r = traj.sample(ts)
    q0 = solve_ik(robot, p[0], r[0])
    q = q0
    for i in range(1, n_check):
        q = solve_ik(robot, p[i], r[i], q_seed=q)
    return q0


def simulate(
    config: RunConfig,
    out_dir: str | Path | None = None,
    progress: bool = True,
) -> RunResult:
    traj = validate(config)
    robot = Ur10eDescription(payload_mass=config.payload_mass).build()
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
    mpc = TorqueMpc(robot, traj, config.params, config.mpc)
    law = FeedbackLaw(robot, config.params, config.plan_mode)
    mpc_c = MpcComponent(mpc)
    fb_c = FeedbackComponent(law)

    # Order within a base step: measure, plan, feed back, delay, then advance the plant.
    ex = Execution(BASE_STEP)
    sensor = plant
    if config.twin.noise is not None:
        n = config.twin.noise
        sensor = ex.add(NoiseBlock(robot.nq, n.q_std, n.v_std, config.seed), FEEDBACK_RATE)
        for port in ("q", "v"):
            ex.connect(plant, port, sensor, port)
    ex.add(mpc_c, config.mpc_rate)
    ex.add(fb_c, FEEDBACK_RATE)
    actuator = fb_c, "tau"
    if config.twin.delay > 0.0:
        delay = ex.add(DelayBlock(robot.nq, config.twin.delay, 1.0 / FEEDBACK_RATE), FEEDBACK_RATE)
        ex.connect(fb_c, "tau", delay, "u")
        actuator = delay, "y"
    ex.add(plant, FEEDBACK_RATE)
    for port in ("q", "v"):
        ex.connect(sensor, port, mpc_c, port)
        ex.connect(sensor, port, fb_c, port)
    ex.connect(mpc_c, "plan", fb_c, "plan")
    ex.connect(*actuator, plant, "tau")

    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(
            json.dumps({"config": config.to_dict(), "versions": versions()}, indent=2) + "\n"
        )
        config.params.save(out / "params.toml")
    names = [n.replace("_joint", "") for n in robot.joint_names]
    signals = {
        "q": (plant.outputs["q"], [f"q_{n}" for n in names]),
        "v": (plant.outputs["v"], [f"v_{n}" for n in names]),
        "u": (fb_c.outputs["u"], [f"u_{n}" for n in names]),
        "tau": (fb_c.outputs["tau"], [f"tau_{n}" for n in names]),
        "p": (fb_c.outputs["p"], ["p_x", "p_y", "p_z"]),
        "sat": (fb_c.outputs["saturated"], ["saturated"]),
    }
    recorder = TimeSeriesRecorder(signals, out / "timeseries.parquet" if out else None)
    ex.observe(recorder, FEEDBACK_RATE)
    ex.observe(
        DivergenceMonitor(
            plant.outputs["q"],
            plant.outputs["v"],
            robot.q_min,
            robot.q_max,
            fb_c.outputs["saturated"],
            sample_period=1.0 / FEEDBACK_RATE,
        ),
        FEEDBACK_RATE,
    )

    stop_time = config.stop_time if config.stop_time is not None else config.duration
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=round(stop_time, 3),
            unit="sim s",
            desc=f"run {config.trajectory}",
            file=sys.stderr,
            bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]",
        )

    def tick(k: int) -> None:
        bar.n = round(k * BASE_STEP, 3)
        bar.refresh()

    outcome = ex.run(stop_time, progress=tick if bar else None)
    if bar is not None:
        bar.n = round(outcome.t_end_ns * 1e-9, 3)
        bar.close()

    ts = recorder.array()
    calls = np.array(mpc_c.calls) if mpc_c.calls else np.empty((0, 4))
    t = ts[:, 0]
    p = true_tool_positions(robot, ts, recorder.columns, measured=config.twin.noise is None)
    err = tracking_error(traj, t, p)
    summary = summarize(config, traj, ts, recorder.columns, calls, outcome, err)
    if out is not None:
        write_calls(out / "mpc_calls.parquet", calls)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if len(ts) > 1:
            from controller.plots import plot_run

            plot_run(out, traj, t, p, err, calls)
    return RunResult(summary, ts, recorder.columns, calls, summary["exit_code"], err)


def write_calls(path: Path, calls: np.ndarray) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = ["t", "solve_time", "iterations", "cost"]
    pq.write_table(pa.table({c: calls[:, i] for i, c in enumerate(cols)}), path)


def true_tool_positions(
    robot: RobotModel, ts: np.ndarray, columns: list[str], measured: bool
) -> np.ndarray:
    """tool0 positions of the true state. Without sensor noise they are the ones the
    feedback measured (recorded as p_*); with noise, forward kinematics of the true q."""
    i = columns.index("p_x")
    if measured or len(ts) == 0:
        return ts[:, i : i + 3]
    j = columns.index("q_shoulder_pan")
    data = robot.create_data()
    out = np.empty((len(ts), 3))
    for k, q in enumerate(ts[:, j : j + robot.nq]):
        pin.framesForwardKinematics(robot.model, data, q)
        out[k] = data.oMf[robot.tool_id].translation
    return out


def tracking_error(traj: Trajectory, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """|p(q(t)) - p_des(t)| [m] at every recorded sample."""
    if len(t) == 0:
        return np.zeros(0)
    p_des, _ = traj.sample(t)
    return np.linalg.norm(p - p_des, axis=1)


def summarize(
    config: RunConfig,
    traj: Trajectory,
    ts: np.ndarray,
    columns: list[str],
    calls: np.ndarray,
    outcome: RunOutcome,
    error: np.ndarray,
) -> dict:
    err = error * 1e3
    solve = calls[:, 1] * 1e3 if len(calls) else np.zeros(0)
    t_end = outcome.t_end_ns * 1e-9
    if outcome.interrupted:
        status, code = "interrupted", EXIT_INTERRUPTED
    elif outcome.stopped is not None:
        status = "diverged" if outcome.stopped.code == "diverged" else "error"
        code = EXIT_DIVERGED if status == "diverged" else EXIT_ERROR
    else:
        status, code = "ok", EXIT_OK

    def stat(x: np.ndarray, f) -> float | None:
        return float(f(x)) if len(x) else None

    return {
        "status": status,
        "exit_code": code,
        "reason": outcome.stopped.reason if outcome.stopped else None,
        "stopped_at": t_end if status != "ok" else None,
        "simulated_time": t_end,
        "wall_time": outcome.wall_time,
        "real_time_factor": t_end / outcome.wall_time if outcome.wall_time > 0 else None,
        "wall_time_by_component": outcome.component_time,
        "tracking_error_mm": {
            "mean": stat(err, np.mean),
            "std": stat(err, np.std),
            "max": stat(err, np.max),
            "samples": len(err),
            "rate_hz": FEEDBACK_RATE,
        },
        "cost_L": float(calls[:, 3].sum()) if len(calls) else None,
        # Integral of the squared tracking error [m^2 s] (the tuner's default L).
        "tracking_ise": float(np.sum(error**2) / FEEDBACK_RATE) if len(error) else None,
        "mpc": {
            "calls": len(calls),
            "solve_time_ms": {
                "mean": stat(solve, np.mean),
                "median": stat(solve, np.median),
                "p99": stat(solve, lambda x: np.percentile(x, 99)),
                "max": stat(solve, np.max),
            },
            "iterations_mean": stat(calls[:, 2], np.mean) if len(calls) else None,
            "rate_hz": config.mpc_rate,
        },
        "saturated_fraction": stat(ts[:, columns.index("saturated")], np.mean) if len(ts) else None,
        "plant": describe_plant(config.plant),
        "twin": config.twin.to_dict(),
        "trajectory": {
            "kind": traj.name,
            "size": config.size,
            "center": list(config.center),
            "duration": config.duration,
            "plane": config.plane,
            "length": traj.closed_length,
        },
        "params": config.params.to_dict(),
        "seed": config.seed,
        "versions": versions(),
        "pinocchio_compiled_with": pin.__version__,
    }

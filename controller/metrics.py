"""What a closed-loop run measured: tracking error, costs, solve times, and its status.

Every number of ``summary.json`` comes from here, computed from the recorded time series
(row t: the true state at t, the command computed from it, the true tool0 position and
the reference) and the MPC's per-call log.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from twin_cosim.controller import native
from twin_cosim.controller.run_config import FEEDBACK_RATE, RunConfig
from twin_cosim.controller.trajectories import Trajectory
from twin_cosim.twin.limits import JointLimits
from twin_cosim.twin.master import RunOutcome
from twin_cosim.twin.model import RobotModel
from twin_cosim.twin.outcome import ExitCode, classify
from twin_cosim.twin.plants import describe_plant
from twin_cosim.twin.ur10e_params import JOINTS
from twin_cosim.twin.versions import versions


def run_status(outcome: RunOutcome) -> tuple[str, ExitCode]:
    """(status, exit code) of a run; the code of a stop is ``twin.outcome.classify``'s."""
    if outcome.interrupted:
        return "interrupted", ExitCode(outcome.interrupt_code or ExitCode.INTERRUPTED)
    if outcome.stopped is not None:
        code = classify(outcome.stopped)[0]
        return ("diverged" if code == ExitCode.DIVERGED else "error"), code
    return "ok", ExitCode.OK


def tool_placements(robot: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tool0's positions (n, 3) and rotations (n, 3, 3) at joint configurations q (n, nq):
    one forward kinematics a row, compiled where the module is (``_native``), else
    through Pinocchio's binding (the reference, the same arithmetic)."""
    q = np.ascontiguousarray(q, dtype=float)
    ext = native.module()
    if ext is not None:
        positions, rotations = ext.frame_placements(robot.model, robot.tool_id, q)
        return positions, rotations.reshape(-1, 3, 3)
    data = robot.create_data()
    positions, rotations = np.empty((len(q), 3)), np.empty((len(q), 3, 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(robot.model, data, qk)
        placement = pin.updateFramePlacement(robot.model, data, robot.tool_id)
        positions[k], rotations[k] = placement.translation, placement.rotation
    return positions, rotations


def tool_positions(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """tool0 positions (n, 3) of joint configurations q (n, nq)."""
    return tool_placements(robot, q)[0]


def tool_rotation(robot: RobotModel) -> callable:
    """A derived column's function (``TimeSeriesRecorder``): the angle [rad] between
    tool0's orientation at each row and at the first row the recorder saw (the start),
    for rows of chunks given in order. A gripper, a cable or a camera on the flange
    turns with it; the paper's task holds the orientation, so this is what the MPC's
    orientation weight lets go."""
    start: list[np.ndarray] = []

    def angles(rows: np.ndarray) -> np.ndarray:
        rotations = tool_placements(robot, rows[:, 1 : 1 + robot.nq])[1]
        if not start and len(rows):
            start.append(rotations[0].copy())
        # the angle of each R0^T R, as atan2(|sin|, cos): exact near 0 and near pi, where
        # arccos of the trace alone loses digits; vectorised over the chunk
        a = np.einsum("ji,njk->nik", start[0], rotations) if start else rotations
        cos = (np.trace(a, axis1=1, axis2=2) - 1.0) / 2.0
        sin = np.linalg.norm(a[:, [2, 0, 1], [1, 2, 0]] - a[:, [1, 2, 0], [2, 0, 1]], axis=1) / 2
        return np.arctan2(sin, cos)[:, None]

    return angles


def margins(ts: np.ndarray, columns: list[str], limits: JointLimits) -> dict:
    """What the robot's limits and deploy's watchdogs judge, as this run came to them:
    per joint the peak speed over its limit and the least distance to its position
    range's nearer end [rad]; the longest time the torque stayed saturated [s] (the
    watchdog stops on a streak, not on the total); the tool's largest turn from its
    start orientation [rad] and where it ended. None for a run without samples."""
    if len(ts) == 0:
        return {"joint_speed_fraction": None, "joint_position_margin_rad": None,
                "saturated_longest_s": None, "tool_rotation_rad": None}  # fmt: skip
    q = ts[:, [columns.index(f"q_{n}") for n in JOINTS]]
    v = ts[:, [columns.index(f"v_{n}") for n in JOINTS]]
    speed = np.max(np.abs(v), axis=0) / limits.v_max
    room = np.min(np.minimum(q - limits.q_min, limits.q_max - q), axis=0)
    turn = ts[:, columns.index("tool_rotation")]
    return {
        "joint_speed_fraction": dict(zip(JOINTS, map(float, speed), strict=True)),
        "joint_position_margin_rad": dict(zip(JOINTS, map(float, room), strict=True)),
        "saturated_longest_s": _longest_streak(ts[:, columns.index("saturated")] > 0.5)
        / FEEDBACK_RATE,
        "tool_rotation_rad": {"max": float(np.max(turn)), "end": float(turn[-1])},
    }


def _longest_streak(flags: np.ndarray) -> int:
    """The most consecutive True values."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int(np.max(ends - starts)) if len(starts) else 0


def tracking_error(ts: np.ndarray, columns: list[str]) -> np.ndarray:
    """|p(q(t)) - p_des(t)| [m] at every recorded sample."""
    if len(ts) == 0:
        return np.zeros(0)
    i, j = columns.index("p_x"), columns.index("p_des_x")
    return np.linalg.norm(ts[:, i : i + 3] - ts[:, j : j + 3], axis=1)


def summarize(
    config: RunConfig,
    traj: Trajectory,
    ts: np.ndarray,
    columns: list[str],
    calls: np.ndarray,
    outcome: RunOutcome,
    limits: JointLimits,
) -> dict:
    error = tracking_error(ts, columns)
    err = error * 1e3
    solve = calls[:, 1] * 1e3 if len(calls) else np.zeros(0)
    t_end = outcome.t_end_ns / 1e9  # exact for whole ns: 12.292, not 12.292000000000002
    status, code = run_status(outcome)

    def stat(x: np.ndarray, f) -> float | None:
        return float(f(x)) if len(x) else None

    return {
        "status": status,
        "exit_code": int(code),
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
            "solve_cpu_ms_mean": stat(calls[:, 4] * 1e3, np.mean) if len(calls) else None,
            "rate_hz": config.mpc_rate,
        },
        "saturated_fraction": stat(ts[:, columns.index("saturated")], np.mean) if len(ts) else None,
        "margins": margins(ts, columns, limits),
        "plant": describe_plant(config.plant),
        "twin": config.twin.to_dict(),
        "trajectory": {
            "kind": traj.name,
            "size": config.task.size,
            "center": list(config.task.center),
            "duration": config.task.duration,
            "plane": config.task.plane,
            "length": traj.closed_length,
        },
        "params": config.params.to_dict(),
        "seed": config.seed,
        "versions": versions(),
        "pinocchio_compiled_with": pin.__version__,
    }

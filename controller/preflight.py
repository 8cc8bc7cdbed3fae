"""Checks made on the robot model before a run starts: the start pose and the path's
reachability (inverse kinematics)."""

from __future__ import annotations

import numpy as np

from twin_cosim.controller.ik import UnreachableError, solve_ik
from twin_cosim.controller.trajectories import Trajectory
from twin_cosim.twin.model import RobotModel
from twin_cosim.twin.outcome import InputError


def start_configuration(robot: RobotModel, traj: Trajectory) -> np.ndarray:
    """IK at the path's start, then along it: every point must be reachable (else
    ``InputError``: the task the user gave cannot be run)."""
    try:
        return _start_configuration(robot, traj)
    except UnreachableError as e:
        raise InputError(str(e)) from None


def _start_configuration(robot: RobotModel, traj: Trajectory) -> np.ndarray:
    n_check = 12 if traj.circle_radius > 0 else len(traj.vertices) - 1
    ts = np.linspace(0.0, traj.duration, n_check, endpoint=False)
    p, r = traj.sample(ts)
    q0 = solve_ik(robot, p[0], r[0])
    q = q0
    for i in range(1, n_check):
        q = solve_ik(robot, p[i], r[i], q_seed=q)
    return q0

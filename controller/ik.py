"""Inverse kinematics for start poses and reachability checks (damped least squares)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from twin_cosim.twin.model import RobotModel

# Elbow up, tool down: the UR10e's usual working posture.
Q_SEED = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


class UnreachableError(ValueError):
    pass


def solve_ik(
    robot: RobotModel,
    position: np.ndarray,
    rotation: np.ndarray,
    q_seed: np.ndarray = Q_SEED,
    tol: float = 1e-10,
    max_iter: int = 200,
) -> np.ndarray:
    """Joint angles putting tool0 at (position, rotation), within the joint limits."""
    model, fid = robot.model, robot.tool_id
    data = robot.create_data()
    target = pin.SE3(np.asarray(rotation), np.asarray(position))
    q = np.array(q_seed, dtype=float)
    err = np.inf
    for _ in range(max_iter):
        pin.framesForwardKinematics(model, data, q)
        e = pin.log6(target.actInv(data.oMf[fid])).vector
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        step = np.linalg.solve(J.T @ J + 1e-8 * np.eye(model.nv), J.T @ e)
        q = q - np.clip(step, -0.5, 0.5)
    if err > 1e-6 or np.any(q < robot.q_min) or np.any(q > robot.q_max):
        raise UnreachableError(
            f"tool0 pose at {np.round(position, 4).tolist()} m is out of reach of the UR10e "
            f"(IK residual {err:.1e}); choose a centre nearer the base"
        )
    return q

"""The arm's joint limits and the one judgement of them.

The divergence monitor (``twin.observers``), deploy's watchdogs (``controller.realtime``)
and serve's protective stops (``twin.rtde.control``) each stop on a joint outside its
position range or over its speed; they differ only in the margins they allow (a
``JointLimits`` of their own: ``scaled``) and in whether a joint exactly at a bound
counts (serve's safety stop: ``at_limit``). Joints are named in
messages by ``joint_label`` (UR's names), never by a number that one reader counts from
0 and another from 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin_cosim.twin.ur10e_params import JOINTS


def joint_label(j: int) -> str:
    """``joint wrist_2`` for index 4: UR's name, so no reader has to guess the counting."""
    return f"joint {JOINTS[j]}"


@dataclass(frozen=True)
class JointLimits:
    """Position range, speed and torque bounds per joint (rad, rad/s, N m)."""

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    tau_max: np.ndarray

    @classmethod
    def of(cls, robot) -> JointLimits:
        """The limits of a built robot (``twin.model.Ur10e``: its URDF's)."""
        return cls(
            np.asarray(robot.q_min, dtype=float).copy(),
            np.asarray(robot.q_max, dtype=float).copy(),
            np.asarray(robot.v_max, dtype=float).copy(),
            np.asarray(robot.tau_max, dtype=float).copy(),
        )

    def scaled(self, position_margin: float = 0.0, velocity_fraction: float = 1.0) -> JointLimits:
        """The range shrunk by ``position_margin`` rad at both ends (negative: widened)
        and the speed bound times ``velocity_fraction``."""
        return JointLimits(
            self.q_min + position_margin,
            self.q_max - position_margin,
            self.v_max * velocity_fraction,
            self.tau_max,
        )

    def position_violation(self, q: np.ndarray, at_limit: bool = False) -> int | None:
        """The joint farthest outside its position range, or None when all are inside
        (a NaN is outside). ``at_limit``: a joint exactly at a bound counts too (the
        robot's safety system stops the arm there)."""
        excess = np.maximum(self.q_min - q, q - self.q_max)
        bad = ~(excess < 0.0) if at_limit else ~(excess <= 0.0)
        if not bad.any():
            return None
        return int(np.argmax(np.where(np.isnan(excess), np.inf, excess)))

    def velocity_violation(self, v: np.ndarray) -> int | None:
        """The joint most over its speed bound (by ratio), or None (a NaN is over)."""
        return _most_over(np.abs(v) / self.v_max)

    def torque_violation(self, tau: np.ndarray) -> int | None:
        """The joint most over its torque bound (by ratio), or None (a NaN is over)."""
        return _most_over(np.abs(tau) / self.tau_max)


def _most_over(ratio: np.ndarray) -> int | None:
    """The index of the largest ratio over 1 (a NaN counts as the largest), or None."""
    if (ratio <= 1.0).all():
        return None
    return int(np.argmax(np.where(np.isnan(ratio), np.inf, ratio)))

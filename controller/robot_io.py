"""The one interface between the real-time controller and a robot: the twin or a UR10e.

``controller.realtime`` runs the same 500 Hz loop against either; only the adapter
differs. ``controller.ur_rtde_io.UrRtdeIO`` speaks ur_rtde to the arm (the only module
that imports ``rtde_control`` / ``rtde_receive``); ``controller.twin_io.TwinIO`` steps a
plant of the twin in real time behind the same calls.

The command convention, as ur_rtde's ``directTorque`` takes it: ``tau`` excludes gravity
(the UR controller adds g(q), and cancels ``viscous_scale`` / ``coulomb_scale`` of the
joint friction, which the twin's friction block models the same way).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from twin_cosim.twin.ur10e_params import CONTROL_PERIOD

PERIOD = CONTROL_PERIOD  # s: the UR10e's control period (500 Hz), the loop's


class RobotIO(Protocol):
    """What the real-time loop needs of a robot. Every call returns promptly (well under
    a period), except ``move_to`` (a slow approach, before the loop) and ``wait_period``
    (the pacing itself)."""

    def connect(self) -> None:
        """Open the connection (the robot) or start the plant (the twin); raises
        ``twin.outcome.InputError`` with a one-line reason when it cannot."""

    def start_period(self) -> object:
        """The start of one control period (``RTDEControlInterface.initPeriod``); its
        token goes to ``wait_period``."""

    def wait_period(self, token: object) -> None:
        """Sleep until the period that began at ``token`` is over (``waitPeriod``)."""

    def read(self, q: np.ndarray, v: np.ndarray) -> float:
        """The latest joint positions [rad] and velocities [rad/s], written into ``q``
        and ``v``; returns the robot's own timestamp of that state [s]."""

    def command(self, tau: np.ndarray) -> bool:
        """Send this period's joint torque [N m], gravity excluded (``directTorque``);
        False when the robot did not take it."""

    def problem(self) -> str | None:
        """None while the robot can be commanded; else why not (connection lost, the
        control program stopped, a protective or emergency stop), in a few words."""

    def move_to(self, q: np.ndarray, speed: float, acceleration: float) -> None:
        """A joint-space move to ``q`` (``moveJ``) at rad/s and rad/s^2, blocking."""

    def stop(self) -> None:
        """Stop the robot the documented way for torque control and leave it holding
        still; safe to call more than once, and after a lost connection."""

    def start_log(self, path: Path) -> None:
        """Record the robot's RTDE log to ``path`` (ur_rtde's ``startFileRecording``
        CSV, the format ``twin-cosim validate`` reads)."""

    def stop_log(self) -> None:
        """End the recording (the file is complete after this)."""

    def close(self) -> None:
        """Release the connection (or the plant)."""

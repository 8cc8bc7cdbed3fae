"""The twin behind ``RobotIO``: a plant of the twin stepped in real time.

The dry run of ``deploy`` and every test of the real-time loop use it. Each period the
loop reads the plant's state (through the twin's sensor noise, when it has any) and sends
a torque; the plant integrates one 2 ms period with it (through the twin's actuation
delay) when the loop waits for the period's end, before the pacer sleeps to it on the
monotonic clock. The twin moves in real time, as the arm would, and while the controller
waits, as the arm does: the loop's own work per period is the controller's, not the
twin's physics. The controller's computing time is real. The twin and the pacer are
``twin.realtime``'s, the very ones ``serve`` runs.

The log (``start_log``) is the ur_rtde CSV that ``RTDEReceiveInterface.
startFileRecording`` writes on the robot, with the columns the twin has (timestamp,
actual_q, actual_qd, target_moment, actual_TCP_pose), so ``twin-cosim validate`` reads
a dry run like a robot's log.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from twin_cosim.controller.robot_io import PERIOD
from twin_cosim.twin.model import RobotModel
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.plants.factory import make_plant
from twin_cosim.twin.realtime import Pacer, RealtimeTwin


class TwinIO:
    """``RobotIO`` over a plant (``make_plant``: pinocchio, exudyn, an FMU) with the
    twin's friction (in the plant), delay and noise (the blocks ``run`` uses)."""

    def __init__(self, config, robot: RobotModel, q0: np.ndarray) -> None:
        """``config``: the RunConfig whose plant, twin, plant step, integrator and start
        values describe the twin; ``q0``: where the twin's arm stands at the start."""
        self.config, self.robot = config, robot
        self.q0 = np.array(q0, dtype=float)
        self.pacer = Pacer()
        self.twin: RealtimeTwin | None = None
        self._log: list[np.ndarray] | None = None
        self._log_path: Path | None = None
        self._stopped = False
        self._data = robot.create_data()

    def connect(self) -> None:
        c = self.config
        plant = make_plant(
            c.plant, self.robot, self.q0, c.plant_step, c.integrator, dict(c.start_values),
            c.twin.friction,
        )  # fmt: skip
        self.twin = RealtimeTwin(plant, c.twin, c.seed)
        self.twin.setup()
        self._k = 0
        self._sent = np.zeros(len(self.q0))
        self._pending = False  # a torque sent that the twin has not integrated yet

    def start_period(self) -> object:
        return self.pacer.start()

    def wait_period(self, token: object) -> None:
        self._integrate()
        self.pacer.wait(int(token))

    def _integrate(self) -> None:
        """The period of the torque last sent, integrated (once)."""
        if self._pending:
            self._pending = False
            self.twin.step(self._k, self._sent)
            self._k += 1

    def read(self, q: np.ndarray, v: np.ndarray) -> float:
        self._integrate()  # a read after a command without a wait sees the period's end
        q[:] = self.twin.q  # measured: with the twin's noise
        v[:] = self.twin.v
        return self._k * PERIOD

    def command(self, tau: np.ndarray) -> bool:
        if self._stopped:
            return False
        if not all(map(math.isfinite, tau.tolist())):  # a fifth of numpy's isfinite().all()
            raise ValueError("a non-finite torque is never sent")
        self._integrate()  # two commands without a wait: two periods
        if self._log is not None:
            self._record(tau)
        self._sent[:] = tau
        self._pending = True
        return True

    def _record(self, tau: np.ndarray) -> None:
        # The state the command was computed for, and the command; the torque's gravity
        # and the TCP pose are added when the file is written (not in the 2 ms loop).
        q, v = self.twin.plant.outputs["q"], self.twin.plant.outputs["v"]
        self._log.append(np.concatenate(([self._k * PERIOD], q, v, tau)))

    def problem(self) -> str | None:
        return "the twin was stopped" if self._stopped else None

    def move_to(self, q: np.ndarray, speed: float, acceleration: float) -> None:
        raise InputError(
            "the twin starts where the task starts; a joint-space approach is the robot's"
        )

    def stop(self) -> None:
        self._stopped = True

    def start_log(self, path: Path) -> None:
        self._log_path, self._log = Path(path), []

    def stop_log(self) -> None:
        if self._log is None:
            return
        header = ["timestamp"]
        for name in ("actual_q", "actual_qd", "target_moment", "actual_TCP_pose"):
            header += [f"{name}_{j}" for j in range(6)]
        rows = np.array(self._log).reshape(-1, 19)
        m, d, n = self.robot.model, self._data, self.robot.nq
        table = np.empty((len(rows), 25))
        table[:, :13] = rows[:, :13]
        for i, row in enumerate(rows):
            q = row[1 : 1 + n]
            # target_moment: the command with the gravity the UR controller adds to it.
            table[i, 13:19] = row[13:19] + pin.computeGeneralizedGravity(m, d, q)
            pin.framesForwardKinematics(m, d, q)
            tool = d.oMf[self.robot.tool_id]
            table[i, 19:22] = tool.translation
            table[i, 22:25] = Rotation.from_matrix(tool.rotation).as_rotvec()
        # ur_rtde's own file: comma-separated, a header row, 6 decimals.
        np.savetxt(self._log_path, table, fmt="%.6f", delimiter=",", header=",".join(header),
                   comments="")  # fmt: skip
        self._log = None

    def close(self) -> None:
        if self.twin is not None:
            self.twin.teardown()
            self.twin = None

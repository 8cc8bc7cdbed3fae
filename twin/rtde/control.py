"""ur_rtde's control script, emulated: the register protocol of the URScript program that
ur_rtde 1.6.5's ``RTDEControlInterface`` uploads (``rtde_control.script``, embedded in
``librtde.so``; read there and in ur_rtde's public sources, not copied).

The protocol (register offset 0, the client's default):

- ``input_int_register_0``: the command id; the arguments in ``input_double_register_*``
  and ``input_int_register_1..``; the client writes 0 ("clear") after each command.
- ``output_int_register_0``: the script's state: 1 ready for a command, 2 done with it.
  ``output_int_register_2``: async progress (bits 16-23 a write count, 24-30 an operation
  id, bit 15 running); ``runtime_state`` 2 (PLAYING) while the program runs: that is what
  ``isProgramRunning()`` reads.
- The script's main loop, once per 2 ms cycle: a realtime command (direct torque 66,
  servoJ 11, speedJ 9, ... the ids below) is applied and the state set to 1, so the
  client does not wait; command 0 sets 1; any other command is processed once and, when
  it is finished (a synchronous move: at its end), the state set to 2; 255 ends the
  program.

What the twin does with each (``ControlScript.step`` gives the plant's torque input:
the plant compensates gravity itself, so that input excludes g(q), as ``directTorque``'s
torque does):

=====  ==================  ============================================================
66     direct_torque       torque = input doubles 0-5, from the next 2 ms step. The
                           script reads the viscous / Coulomb scales (doubles 6-11,
                           12-17) into variables it never passes: it calls
                           ``direct_torque(torque, viscous_scale=[0]*6,
                           coulomb_scale=[0]*6)``, so the robot compensates no friction
                           whatever the client sends; the twin does the same (the
                           plant's friction, if the twin file has one, acts in full).
                           ``honour_scales=True`` applies the client's scales instead.
                           ur_rtde keeps the call only for PolyScope >= 5.26 (the
                           version the twin reports); a script without it: a no-op.
1      movej               a joint move to doubles 0-5 at speed 6, acceleration 7
                           (a synchronised trapezoid), tracked by the hold controller;
                           int 1 = 1: asynchronous (done at once)
11     servoj              (realtime) the reference follows the latest target (doubles
                           0-5) through a first-order lag of ``lookahead_time`` (double
                           9, 0.03-0.2 s), at most each joint's speed limit, tracked by
                           the hold controller with stiffness ``gain`` (double 10,
                           1/s^2) and critical damping; speed / acceleration (6, 7) are
                           unused, as UR documents for servoj
9      speedj              (realtime) the reference speed goes to doubles 0-5 at
                           acceleration double 6 (the leading joint's; the others in
                           proportion), integrated to a reference position
34     stopj               decelerate at double 0 rad/s^2, then hold
15     speed_stop          the same
16     servo_stop          the same (the script calls ``stopl(a)``; the twin decelerates
                           the joints at a rad/s^2)
38     get_joint_torques   (realtime) output doubles 0-5: the joint torques less what
                           moving the arm itself takes (``rnea`` at the last step's
                           acceleration, and the twin file's friction): what an
                           external force would show; the twin has none, so ~0
67     get_mass_matrix     (realtime) M(q) with the payload, column-major in output
                           doubles 0-23 and 36-47
68     get_coriolis_...    (realtime) C(q, v) v, output doubles 0-5
69     get_target_joint_   (realtime) the reference's acceleration, output doubles 0-5
       accelerations
70     get_jacobian        (realtime) tool0's 6x6 Jacobian in base (v then omega),
                           column-major in output doubles 0-23 and 36-47
71     get_jacobian_time_  (realtime) its time derivative, the same layout
       derivative
26     get_steptime        (realtime) 0.002 in output double 0
27     get_actual_joint_   (realtime) q from int 1 cycles ago (the twin keeps 2 s),
       positions_history   output doubles 0-5
28     get_target_waypoint tool0's pose (x, y, z, rotation vector) at the end of the
                           active move, or the target pose outside one; doubles 0-5
3      movel               the TCP to the pose in doubles 0-5 on a straight line: a
                           trapezoid in path length at speed 6 (m/s), acceleration 7
                           (m/s^2), the rotation in proportion (``cartesian``); int 1 =
                           1: asynchronous. 4 movel_fk: to FK(doubles 0-5); 2 movej_ik:
                           a moveJ to IK(doubles 0-5)
33     stopl               decelerate at double 0 along moveL's line; int 1 = 1:
                           asynchronous. Synchronous, the script calls stopj until an
                           asynchronous stop has set its ``stop_type``: the twin too
29     set_tcp             the TCP offset (doubles 0-5): RTDE's tcp_offset, which
                           actual_TCP_pose and the kinematic answers use
17/65  set_payload /       the twin's payload (mass double 0, CoM 1-3; 65 also the
       set_target_payload  inertia 4-9, UR's order) from then on, in the plant's dynamics
                           and RTDE's payload fields: the program says what the arm
                           carries (a plant that cannot change stops the program)
59     set_gravity         the mounting likewise: gravity is minus doubles 0-2
18/19  teach_mode / end    zero torque (the plant holds gravity: the arm stays, no hand
                           moves it) / hold again
40, 43, 44, 58, 39     the TCP offset, FK (the arm's; of doubles 0-5 with the offset in
                       6-11, which the script reads whatever the client sent), the
                       flange pose (realtime), pose_trans: output doubles 0-5
46, 30, 60, 61         IK (nearest the arm's joints, or qnear in doubles 6-11): output
                       doubles 0-5; none: the program stops, as the script's
                       get_inverse_kin raises; has-solution: output int 1
36, 37, 47             pose / joints within the safety limits, is_steady: output int 1
35     set_watchdog        double 0 = the minimum frequency of writes to int register 0;
                           slower: the program stops ("stop" action)
99     watchdog kick       nothing (the write itself feeds the watchdog)
255    stop script         the program ends (runtime_state 1); the arm decelerates and
                           holds
=====  ==================  ============================================================

Any other command: the twin says so on its output and stops the program, so the client
sees the script not running (``sendCommand`` returns False, as when a robot's script
fails) instead of a command that did nothing.

Hold: a joint PD with inverse-dynamics feed-forward (``tau = rnea(q, v, a_ref + Kp e +
Kd de) - g(q)``), the UR controller's position hold in spirit, not its gains. The
reference (q, v, a) is what the RTDE target_q / target_qd / target_qdd fields carry
while the arm tracks one (``target``).

Protective stop: a joint at its position limit, one over its speed limit, or a joint
torque the command asks for (``tau + g(q)``) beyond the model's ``tau_max`` stops the
program, sets safety mode PROTECTIVE_STOP (3) and the protective-stop bit of
``safety_status_bits``, and the arm decelerates and holds. The dashboard's ``unlock
protective stop`` clears it. The judgement is ``twin.limits.JointLimits``'s (the
divergence monitor's and deploy's watchdogs'), the joint named by ``joint_label``.
"""

from __future__ import annotations

import collections
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any, TextIO

import numpy as np
import pinocchio as pin

from twin_cosim.twin.kinematics import inverse_kinematics, within_limits
from twin_cosim.twin.limits import JointLimits, joint_label
from twin_cosim.twin.rtde.cartesian import (
    BlendedLines,
    CartesianMove,
    CartesianSpeed,
    ForceModeSpeed,
    ServoCircular,
    Trapezoid,
    UnreachableLineError,
    Waypoint,
    decelerating,
    pose_se3,
    script_path,
    se3_pose,
    time_to,
)
from twin_cosim.twin.rtde.io import apply_io_inputs
from twin_cosim.twin.rtde.urscript import (
    FUNCTIONS,
    Interpreter,
    Pose,
    Program,
    UrScriptError,
    as_text,
    is_number,
    pure,
)
from twin_cosim.twin.ur10e_params import CONTROL_PERIOD

READY, DONE = 1, 2
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
STATUS_BIT_NORMAL, STATUS_BIT_PROTECTIVE = 1 << 0, 1 << 2
ROBOT_POWER_ON, ROBOT_PROGRAM_RUNNING = 1 << 0, 1 << 1
# RTDE's robot_mode: powered off; powered with the brakes on; running (brakes released)
MODE_POWER_OFF, MODE_IDLE, MODE_RUNNING = 3, 5, 7
MODE_NAMES = {MODE_POWER_OFF: "POWER_OFF", MODE_IDLE: "IDLE", MODE_RUNNING: "RUNNING"}

# The script's realtime commands (processed every cycle, no "done"): as its main loop lists them.
REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
CMD_MOVEJ, CMD_SPEED_STOP, CMD_STOPJ, CMD_SET_WATCHDOG = 1, 15, 34, 35
CMD_SPEEDJ, CMD_SERVOJ, CMD_SERVOC, CMD_SERVO_STOP = 9, 11, 12, 16
CMD_SPEEDL, CMD_SERVOL, CMD_MOVE_PATH = 10, 24, 45
CMD_TOOL_CONTACT, CMD_JOG_START, CMD_JOG_STOP, CMD_UNTIL_CONTACT = 25, 41, 42, 51
CMD_START_CONTACT, CMD_STOP_CONTACT, CMD_READ_CONTACT = 62, 63, 64
CMD_FORCE_MODE, CMD_FORCE_STOP, CMD_ZERO_FT, CMD_PROTECTIVE_STOP = 6, 7, 8, 31
CMD_FREEDRIVE, CMD_END_FREEDRIVE, CMD_FREEDRIVE_STATUS = 52, 53, 54
FORCE_ACC = 1.0  # m/s^2 (rad/s^2): a compliant axis in free air, towards its speed limit
CMD_DIRECT_TORQUE, CMD_WATCHDOG, CMD_STOP_SCRIPT = 66, 99, 255
CMD_STEP_TIME, CMD_Q_HISTORY, CMD_TARGET_WAYPOINT, CMD_JOINT_TORQUES = 26, 27, 28, 38
CMD_MASS_MATRIX, CMD_CORIOLIS, CMD_TARGET_QDD, CMD_JACOBIAN, CMD_JACOBIAN_DOT = 67, 68, 69, 70, 71
CMD_MOVEJ_IK, CMD_MOVEL, CMD_MOVEL_FK, CMD_STOPL = 2, 3, 4, 33
CMD_SET_PAYLOAD, CMD_SET_TCP, CMD_SET_GRAVITY, CMD_SET_TARGET_PAYLOAD = 17, 29, 59, 65
CMD_TEACH, CMD_END_TEACH = 18, 19
CMD_IK_NEAR, CMD_IK, CMD_IK_HAS, CMD_IK_HAS_NEAR = 30, 46, 60, 61
CMD_SAFE_POSE, CMD_SAFE_JOINTS, CMD_POSE_TRANS, CMD_TCP_OFFSET = 36, 37, 39, 40
CMD_FK, CMD_FK_Q, CMD_STEADY, CMD_FLANGE_POSE = 43, 44, 47, 58
STEADY_RAD_S = 1e-3  # isSteady: every joint slower than this, and no move running
HISTORY_STEPS = 1000  # getActualJointPositionsHistory reaches back 2 s
CONTROL_OWNER_FIELD = "input_int_register_0"  # the command register
NAMES = {
    1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 6: "forceMode",
    7: "forceModeStop", 8: "zeroFtSensor", 9: "speedJ", 10: "speedL", 11: "servoJ",
    12: "servoC", 15: "speedStop", 16: "servoStop", 17: "setPayload", 18: "teachMode",
    19: "endTeachMode", 24: "servoL", 25: "toolContact", 26: "getStepTime",
    27: "getActualJointPositionsHistory", 28: "getTargetWaypoint", 29: "setTcp",
    30: "getInverseKinematics",
    31: "triggerProtectiveStop", 33: "stopL", 34: "stopJ", 35: "setWatchdog",
    41: "jogStart", 42: "jogStop", 51: "moveUntilContact",
    36: "isPoseWithinSafetyLimits", 37: "isJointsWithinSafetyLimits", 39: "poseTrans",
    40: "getTCPOffset", 43: "getForwardKinematics", 44: "getForwardKinematics(q, tcp)",
    46: "getInverseKinematics", 47: "isSteady", 52: "freedriveMode",
    53: "endFreedriveMode", 54: "getFreedriveStatus", 58: "getActualToolFlangePose",
    59: "setGravity", 60: "getInverseKinematicsHasSolution",
    61: "getInverseKinematicsHasSolution(qnear)", 62: "startContactDetection",
    63: "stopContactDetection", 64: "readContactDetection", 65: "setTargetPayload",
    38: "getJointTorques", 45: "movePath", 66: "directTorque", 67: "getMassMatrix",
    68: "getCoriolisAndCentrifugalTorques", 69: "getTargetJointAccelerations",
    70: "getJacobian", 71: "getJacobianTimeDerivative", 99: "kickWatchdog",
    255: "stopScript",
}  # fmt: skip
STOP_DECELERATION = 4.0  # rad/s^2 when the program stops or a protective stop occurs
KP, KD = 400.0, 40.0  # hold: 1/s^2, 1/s (20 rad/s, critically damped)


class ControlScript:
    """The control program's state and the plant's torque input, one step at a time.

    ``state``: the RTDE server's state dict (input registers written by clients appear
    there; this writes the output registers, runtime_state and the safety fields).
    ``component``: the plant; its ``friction`` (if it has one) is swapped while direct
    torque runs. ``period``: the controller cycle [s]."""

    def __init__(
        self,
        robot,
        state: dict,
        component=None,
        friction=None,
        period: float = CONTROL_PERIOD,
        out: TextIO | None = None,
        honour_scales: bool = False,
        on_robot: Callable[[Any], None] | None = None,
    ) -> None:
        self.model = robot.model
        self.data = robot.create_data()
        self.tool_id = robot.tool_id
        self.tau_max = np.asarray(robot.tau_max, dtype=float)
        self.v_max = np.asarray(robot.v_max, dtype=float)
        self.limits = JointLimits.of(robot)
        self.state = state
        self.component = component
        self.friction = friction
        self.period = period
        self.out = out if out is not None else sys.stdout
        self.honour_scales = honour_scales
        self.running = False
        self.protective_stopped = False
        self.executing = False
        self.mode = "idle"  # idle | torque | track | empty66 (a no-op direct torque)
        self.tau = np.zeros(6)
        self.ref: _Trajectory | None = None
        self.pending_done = False
        self.watchdog_hz = 0.0
        self.last_cmd_write = 0.0
        self.write_count = 0  # the server counts int register 0 writes here
        self._seen_writes = 0
        self.notes: list[str] = []
        self.owner = None  # the RTDE client (fd) holding the command register at start
        self.direct_torque_in_script = True
        self._friction_now = friction
        self._q = self._v = np.zeros(6)
        self.target: tuple | None = None  # the tracked reference (q, v, a), or None
        self._history: collections.deque = collections.deque(maxlen=HISTORY_STEPS + 1)
        self._last = None  # (q, v, tau + g) of the step before, for getJointTorques
        self.robot = robot
        self.on_robot = on_robot  # told of a payload or mounting the program sets
        self.async_running = False  # an asynchronous move (moveJ, moveL, ...) under way
        self._op_id = self._wr_count = 0  # the async progress register's counters
        self._stop_type = 0  # the script's: a synchronous stopL runs stopj until an async stop
        self.state.setdefault("tcp_offset", (0.0,) * 6)
        self.robot_mode = MODE_RUNNING
        self._clock: float | None = None  # the motion clock (``_advance_clock``)
        self._t_real = 0.0
        self.path: list[Waypoint] = []  # the uploaded script's exec_move_path()
        self._path_left: list[tuple[int, list[Waypoint]]] = []  # movePath's moves to come
        self._line_starts: list[tuple[float, int]] = []  # a blended run's lines to come
        self._urscript: Iterator[None] | None = None  # a URScript program running
        self._urscript_name = ""
        self._set_outputs()
        self._write_async_finished()

    # -- what the ports call -------------------------------------------------------
    @property
    def safety_name(self) -> str:
        return "PROTECTIVE_STOP" if self.protective_stopped else "NORMAL"

    @property
    def robot_mode_name(self) -> str:
        return MODE_NAMES[self.robot_mode]

    def power(self, what: str) -> bool:
        """The dashboard's ``power off`` (the program stops, the brakes hold the arm),
        ``power on`` (powered, brakes on) and ``brake release`` (running again: motion
        allowed); False for a brake release while powered off."""
        if what == "off":
            self.stop_program("the robot was powered off from the dashboard server")
            self.robot_mode = MODE_POWER_OFF
        elif what == "on":
            if self.robot_mode == MODE_POWER_OFF:
                self.robot_mode = MODE_IDLE
        elif self.robot_mode == MODE_POWER_OFF:
            return False
        else:
            self.robot_mode = MODE_RUNNING
        self._set_outputs()
        return True

    def start_program(self, direct_torque: bool = True, text: str = "") -> None:
        """ur_rtde's control script was received: it runs from the next cycle.
        ``direct_torque``: whether its command 66 calls ``direct_torque`` (ur_rtde strips
        that call for a controller older than 5.26); if not, the command does nothing."""
        self.direct_torque_in_script = direct_torque
        self.path = script_path(text)
        if self.protective_stopped:
            self.say("a program was sent during a protective stop: not started")
            return
        if self.robot_mode != MODE_RUNNING:
            self.say(
                f"a program was sent while the robot is {self.robot_mode_name}: not started "
                "(dashboard: power on, then brake release)"
            )
            return
        self._urscript = None  # ur_rtde's script replaces a URScript program running
        self.running = True
        self.executing = False
        self.watchdog_hz = 0.0
        self.state["output_int_register_0"] = READY
        self._write_async_finished()
        self._set_outputs()

    @property
    def program_name(self) -> str:
        """What the dashboard's ``programState`` names: the URScript program running, or
        ur_rtde's control script."""
        return self._urscript_name if self._urscript is not None else "rtde_control"

    def run_urscript(self, program: Program) -> None:
        """A URScript program of the subset the twin runs (``urscript``): it runs from the
        next cycle instead of ur_rtde's control script, one cycle at a time, and stops
        the program when it ends."""
        if self.protective_stopped or self.robot_mode != MODE_RUNNING:
            self.say(
                f"URScript program {program.name!r} was sent while the robot cannot move "
                "(a protective stop, powered off): not started"
            )
            return
        self.stop_program(f"URScript program {program.name!r} sent")
        self._urscript = Interpreter(program, _ScriptRobot(self)).cycles()
        self._urscript_name = program.name
        self.running = True
        self.say(f"URScript program {program.name!r} runs")
        self._set_outputs()

    def stop_program(self, why: str, q=None, v=None) -> None:
        if self.running:
            self.say(f"control program stopped: {why}")
        self._urscript = None
        self.running = False
        self.executing = False
        self.pending_done = False
        self._path_left, self._line_starts = [], []
        if self.async_running:
            self._write_async_finished()
        if self.mode != "idle" or q is not None:
            self._decelerate(q, v, STOP_DECELERATION)
        self._set_outputs()

    def unlock_protective_stop(self) -> None:
        self.protective_stopped = False
        self._set_outputs()

    def say(self, message: str) -> None:
        self.notes.append(message)
        print(f"twin-cosim serve: {message}", file=self.out, flush=True)

    # -- once per cycle, before the plant steps ---------------------------------------
    def step(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The plant's torque input for the step from t (gravity excluded)."""
        tau = self._step(t, q, v)
        self._history.append(q.copy())
        self._last = (q.copy(), v.copy(), tau + self._gravity(q))
        return tau

    def _advance_clock(self, t: float) -> float:
        """The motion clock: the twin's time slowed by the speed slider (RTDE's
        target_speed_fraction times speed_scaling), which every reference runs on."""
        scale = self.speed_scale
        if self._clock is None:
            self._clock = t
        else:
            self._clock += (t - self._t_real) * scale
        self._t_real = t
        return self._clock

    @property
    def speed_scale(self) -> float:
        s = self.state
        return float(s.get("target_speed_fraction", 1.0)) * float(s.get("speed_scaling", 1.0))

    def _step(self, t_real: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        t = self._advance_clock(t_real)
        self._q, self._v = q, v
        if self.running and self._urscript is not None:
            self._urscript_cycle(q, v)
        elif self.running:
            self._script_cycle(t_real, t, q, v)
        if self.running and (j := self.limits.position_violation(q, at_limit=True)) is not None:
            # The controller's safety system: a joint at its position limit stops the arm.
            self.protective_stop(
                f"{joint_label(j)} at {q[j]:+.3f} rad, at its position limit", q, v
            )
        elif self.running and (j := self.limits.velocity_violation(v)) is not None:
            # ... and so does one over its speed limit (120 / 180 deg/s).
            self.protective_stop(
                f"{joint_label(j)} at {v[j]:+.2f} rad/s, over its speed limit {self.v_max[j]:.2f}",
                q,
                v,
            )
        if self.mode == "torque":
            tau = self.tau
            if (j := self.limits.torque_violation(tau + self._gravity(q))) is not None:
                self.protective_stop(
                    f"{joint_label(j)} torque {tau[j]:+.1f} N m (+ gravity) is beyond its "
                    f"limit {self.tau_max[j]:.0f} N m",
                    q,
                    v,
                )
            else:
                self.target = None
                return tau
        if self.mode == "track":
            return self._track(t, q, v)  # sets target
        self.target = None
        return np.zeros(6)

    def protective_stop(self, why: str, q, v) -> None:
        self.say(f"PROTECTIVE STOP: {why}")
        self.protective_stopped = True
        self.stop_program("protective stop", q, v)

    def _urscript_cycle(self, q, v) -> None:
        try:
            next(self._urscript)
        except StopIteration:
            # its last move's end held, as a program that ends leaves the arm
            self.say(f"URScript program {self._urscript_name!r} ended")
            self._urscript, self.running = None, False
            self._set_outputs()
        except UrScriptError as e:
            self.stop_program(f"{self._urscript_name}: {e}", q, v)
        except Exception as e:  # the twin's own fault: the program stops, serve serves on
            self.stop_program(
                f"{self._urscript_name}: the twin failed to run it ({type(e).__name__}: {e})",
                q,
                v,
            )

    # -- the script's main loop --------------------------------------------------------
    def _script_cycle(self, t_real: float, t: float, q, v) -> None:
        """``t_real``: the twin's time (the watchdog's); ``t``: the motion clock."""
        s = self.state
        cmd = self._int(0)
        if self.write_count != self._seen_writes:
            self._seen_writes = self.write_count
            self.last_cmd_write = t_real
        if self.watchdog_hz > 0 and t_real - self.last_cmd_write > 1.0 / self.watchdog_hz:
            self.stop_program(
                f"RTDE watchdog: no write to input_int_register_0 for "
                f"{t_real - self.last_cmd_write:.3f} s (minimum {self.watchdog_hz:g} Hz)",
                q,
                v,
            )
            return
        while self._line_starts and t >= self._line_starts[0][0]:
            self._write_async(self._line_starts.pop(0)[1])  # signal_async_progress(i)
        ended = self.ref is None or t >= self.ref.t_end
        if ended and self._path_left and self.mode == "track":
            ended = not self._next_waypoint(t, q)
        if self.pending_done and self.ref is not None and ended:
            self.pending_done = False
            s["output_int_register_0"] = DONE
        if self.async_running and ended:
            self._write_async_finished()
        if cmd in REALTIME:
            self._process(cmd, t, q, v)
            if self.running:
                s["output_int_register_0"] = READY
        elif cmd == 0:
            self.executing = False
            if not self.pending_done:
                s["output_int_register_0"] = READY
        elif not self.executing:
            self.executing = True
            if self._process(cmd, t, q, v) and self.running and not self.pending_done:
                s["output_int_register_0"] = DONE

    def _reg(self, i: int) -> float:
        return float(self.state.get(f"input_double_register_{i}", 0.0))

    def _regs(self, i: int) -> np.ndarray:
        return np.array([self._reg(i + k) for k in range(6)])

    def _process(self, cmd: int, t: float, q, v) -> bool:
        """One command; False if it ended the program."""
        if cmd == CMD_DIRECT_TORQUE:
            if not self.direct_torque_in_script:
                if self.mode != "empty66":
                    self.say(
                        "directTorque: the uploaded script's direct-torque branch is empty "
                        "(ur_rtde strips it below PolyScope 5.26): nothing happens, as on "
                        "the robot"
                    )
                    self.mode = "empty66"
                return True
            tau = self._regs(0)
            if not np.all(np.isfinite(tau)):
                self.protective_stop("a direct torque that is not finite", q, v)
                return False
            self.tau = tau
            if self.mode != "torque":
                self.mode = "torque"
            self._use_scales(self._regs(6), self._regs(12))
            return True
        if cmd in (CMD_STOPJ, CMD_SPEED_STOP, CMD_SERVO_STOP, CMD_STOPL):
            a = self._reg(0)
            a = a if a > 0 else STOP_DECELERATION
            asynchronous = cmd in (CMD_STOPJ, CMD_STOPL) and self._int(1) == 1
            if asynchronous:
                self._stop_type = 1
            # stopl in tool space: along moveL's line; the script's synchronous stopL runs
            # stopj until an asynchronous stop has set its stop_type (its own quirk)
            self._stop(t, q, v, a, cmd == CMD_STOPL and (asynchronous or self._stop_type == 1))
            if asynchronous:
                self._start_async()
            self.pending_done = not asynchronous
            return True
        if cmd in CARTESIAN:
            return CARTESIAN[cmd](self, t, q, v)
        if cmd == CMD_MOVE_PATH:
            return self._move_path(t, q)
        if cmd == CMD_FORCE_MODE:
            return self._force_mode(t, q, v)
        if cmd == CMD_SERVOC:
            return self._servo_c(t, q, v)
        if cmd == CMD_FORCE_STOP:
            self._decelerate(q, v, STOP_DECELERATION, t)  # the script: stopl(10)
            return True
        if cmd == CMD_ZERO_FT:
            return True  # the twin's force reading is zero already: nothing to zero
        if cmd == CMD_PROTECTIVE_STOP:
            self.protective_stop("triggered by the client (triggerProtectiveStop)", q, v)
            return False
        if cmd in (CMD_FREEDRIVE, CMD_END_FREEDRIVE, CMD_FREEDRIVE_STATUS):
            if cmd == CMD_FREEDRIVE_STATUS:
                self.state["output_int_register_1"] = int(self.mode == "freedrive")
                return True
            if cmd == CMD_FREEDRIVE:  # no hand on the twin: gravity compensated, it stays
                self.tau, self.ref = np.zeros(6), None
                self.mode = "freedrive"
            else:
                self._decelerate(q, v, STOP_DECELERATION, t)
            return True
        if cmd == CMD_TOOL_CONTACT:
            self.state["output_int_register_1"] = 0  # steps since a contact: none, in free air
            return True
        if cmd in (CMD_START_CONTACT, CMD_STOP_CONTACT, CMD_READ_CONTACT):
            # The script's contact thread watches the motion for a contact and writes the
            # steps back to where it began (int 1): none in free air, so 0 when read.
            if cmd == CMD_START_CONTACT and not np.all(np.isfinite(self._regs(0))):
                self.stop_program("startContactDetection with a direction not finite", q, v)
                return False
            if cmd != CMD_START_CONTACT:
                self.state["output_int_register_1"] = 0
            return True
        if cmd in (CMD_JOG_START, CMD_UNTIL_CONTACT):
            return self._speed_until(cmd, t, q, v)
        if cmd == CMD_JOG_STOP:
            if type(self.ref) is CartesianSpeed:
                self._decelerate(q, v, STOP_DECELERATION, t)
            return True
        if cmd == CMD_SERVOJ:
            target = self._regs(0)
            lookahead, gain = self._reg(9), self._reg(10)
            if not (np.all(np.isfinite(target)) and lookahead > 0 and gain > 0):
                self.stop_program("servoJ with a non-finite target or lookahead/gain <= 0", q, v)
                return False
            self._reference(_Servo, t, q, v).set(target, lookahead, gain)
            return True
        if cmd == CMD_SERVOL:
            # the script: q = get_inverse_kin(pose), then servoj(q, t, lookahead, gain)
            x, lookahead, gain = self._regs(0), self._reg(9), self._reg(10)
            if not (np.all(np.isfinite(x)) and lookahead > 0 and gain > 0):
                self.stop_program("servoL with a non-finite pose or lookahead/gain <= 0", q, v)
                return False
            near = self.ref.target if isinstance(self.ref, _Servo) else q
            target = self._ik(pose_se3(x), near, "servoL")
            if target is None:
                return False
            self._reference(_Servo, t, q, v).set(target, lookahead, gain)
            return True
        if cmd == CMD_SPEEDL:
            twist, acc = self._regs(0), self._reg(6)
            if not (np.all(np.isfinite(twist)) and acc > 0):
                self.stop_program("speedL with a non-finite speed or an acceleration <= 0", q, v)
                return False
            self._reference(CartesianSpeed, t, q, v).set(twist, acc)
            return True
        if cmd == CMD_SPEEDJ:
            qd, acc = self._regs(0), self._reg(6)
            if not (np.all(np.isfinite(qd)) and acc > 0):
                self.stop_program("speedJ with a non-finite speed or an acceleration <= 0", q, v)
                return False
            if not isinstance(self.ref, _Speed):
                self._use_scales(None, None)
                self.ref = _Speed(t, q, v)
                self.mode = "track"
            self.ref.set(qd, acc)
            return True
        if cmd in GETTERS:
            self._write_doubles(GETTERS[cmd](self, q, v))
            return True
        if cmd == CMD_MOVEJ:
            target = self._regs(0)
            speed, acc = self._reg(6), self._reg(7)
            if not (np.all(np.isfinite(target)) and speed > 0 and acc > 0):
                self.stop_program("moveJ with a non-finite target or a speed/acceleration <= 0")
                return False
            return self._move_joints(t, q, target, speed, acc)
        if cmd == CMD_SET_WATCHDOG:
            self.watchdog_hz = max(0.0, self._reg(0))
            self.last_cmd_write = self._t_real
            return True
        if cmd == CMD_WATCHDOG:
            return True
        if cmd == CMD_STOP_SCRIPT:
            self.stop_program("stopScript", q, v)
            return False
        name = NAMES.get(cmd, "an unknown command")
        self.stop_program(
            f"ur_rtde command {cmd} ({name}) is not emulated by the twin; the control "
            "program stops (the client sees the script not running)",
            q,
            v,
        )
        return False

    def _int(self, i: int) -> int:
        return int(self.state.get(f"input_int_register_{i}", 0))

    # -- motion ------------------------------------------------------------------------
    def _move_joints(self, t: float, q, target, speed: float, acc: float) -> bool:
        self._track_ref(_Trajectory.move(t, q.copy(), target, speed, acc))
        self._begin_move()
        return True

    def _track_ref(self, ref) -> None:
        """Track ``ref`` from now on, with the controller's own friction compensation."""
        self._use_scales(None, None)
        self.ref, self.mode = ref, "track"

    def _line(self, t: float, q, goal: pin.SE3, speed: float, acc: float) -> CartesianMove:
        """moveL's reference from joints q to the TCP pose ``goal`` (UnreachableLineError
        when the line cannot be followed)."""
        return CartesianMove(self.model, self.data, self.tool_id, t, q.copy(), goal, speed,
                             acc, (KP, KD), self._tcp())  # fmt: skip

    def _stop(self, t: float, q, v, a: float, along_line: bool) -> None:
        """Brake at ``a``: along a moveL's line (m/s^2) when asked and one runs, else in
        joint space (the leading joint, rad/s^2)."""
        if along_line and isinstance(self.ref, CartesianMove) and self.mode == "track":
            self.ref.stop(t, a)
        else:
            self._decelerate(q, v, a, t)

    def _begin_move(self) -> None:
        """int register 1 = 1: asynchronous (done at once, the progress register says
        running until the move ends); else done at the move's end."""
        asynchronous = self._int(1) == 1
        if asynchronous:
            self._start_async()
        self.pending_done = not asynchronous

    def _move_l(self, t: float, q, v) -> bool:
        """moveL (3): the TCP to doubles 0-5 on a line; moveL_FK (4): to FK(doubles
        0-5); moveJ_IK (2): a joint move to IK(doubles 0-5). Speed 6, acceleration 7."""
        cmd = self._int(0)
        x, speed, acc = self._regs(0), self._reg(6), self._reg(7)
        name = NAMES[cmd]
        if not (np.all(np.isfinite(x)) and speed > 0 and acc > 0):
            self.stop_program(f"{name} with a non-finite target or a speed/acceleration <= 0")
            return False
        if cmd == CMD_MOVEJ_IK:
            q_goal = self._ik(pose_se3(x), q, name)
            return q_goal is not None and self._move_joints(t, q, q_goal, speed, acc)
        goal = self._tcp_pose(x) if cmd == CMD_MOVEL_FK else pose_se3(x)
        try:
            move = self._line(t, q, goal, speed, acc)
        except UnreachableLineError as e:
            self.stop_program(
                f"{name}: the target pose {np.round(x, 4).tolist()} is out of reach ({e})"
            )
            return False
        self._track_ref(move)
        self._begin_move()
        return True

    def _force_mode(self, t: float, q, v) -> bool:
        """forceMode (6, realtime): in free air nothing pushes back, so a compliant axis
        (selection, int 2-7) with a wrench (doubles 6-11) moves the TCP in the wrench's
        sense, at FORCE_ACC towards the axis' speed limit (doubles 12-17), and one with
        none stays; the other axes hold. The task frame (doubles 0-5) turned as its type
        (int 1: 1, 2 or 3, as UR's force_mode) asks (``ForceModeSpeed``)."""
        kind = self._int(1)
        if kind not in (1, 2, 3):
            self.stop_program(f"forceMode type {kind}: UR's force_mode takes type 1, 2 or 3")
            return False
        selection = np.array([self._int(2 + i) for i in range(6)]) != 0
        frame, wrench, limits = self._regs(0), self._regs(6), self._regs(12)
        if not all(np.all(np.isfinite(a)) for a in (frame, wrench, limits)):
            self.stop_program("forceMode with a frame, wrench or limits not finite", q, v)
            return False
        self._reference(ForceModeSpeed, t, q, v).command(
            pose_se3(frame), selection, wrench, kind, limits, FORCE_ACC
        )
        return True

    def _servo_c(self, t: float, q, v) -> bool:
        """servoC (12): the TCP towards the pose in doubles 0-5 at tool speed double 6,
        acceleration double 7 (``ServoCircular``); the blend radius (double 8) is checked
        by ur_rtde and the twin turns as each new target arrives."""
        x, speed, acc = self._regs(0), self._reg(6), self._reg(7)
        if not (np.all(np.isfinite(x)) and speed > 0 and acc > 0):
            self.stop_program("servoC with a non-finite pose or a speed/acceleration <= 0", q, v)
            return False
        goal = pose_se3(x)
        if self._ik(goal, q, "servoC") is None:
            return False
        self._reference(ServoCircular, t, q, v).aim(goal, speed, acc)
        return True

    def _reference(self, kind, t: float, q, v):
        """The streamed reference of ``kind`` (servo or tool speed), kept while the
        client streams it, started from the arm's state otherwise."""
        if type(self.ref) is not kind or self.mode != "track":
            if kind is _Servo:
                self._track_ref(_Servo(t, q, v, self.v_max))
            else:  # CartesianSpeed or one of its kind
                self._track_ref(kind(self.model, self.data, self.tool_id, t, q, v, (KP, KD),
                                     self._tcp()))  # fmt: skip
        return self.ref

    def _speed_until(self, cmd: int, t: float, q, v) -> bool:
        """jogStart (41): speedl of the speed in doubles 0-5, in the base (double 6 = 0),
        tool (1: the TCP's frame when the jog starts) or custom frame (2: doubles 8-13),
        at acceleration double 7, until jogStop (42). moveUntilContact (51): speedl of
        doubles 0-5 at double 12 until the tool touches something: on the twin nothing,
        so it moves on until a limit stops it, as a robot in free air would."""
        speed = self._regs(0)
        if cmd == CMD_JOG_START:
            feature, acc = round(self._reg(6)), self._reg(7)
            frame = {0: pin.SE3.Identity(), 1: self._tcp_pose(q)}.get(feature)
            frame = pose_se3(self._regs(8)) if feature == 2 else frame
            if frame is None:
                self.stop_program(f"jogStart with feature {feature}: 0 base, 1 tool, 2 custom")
                return False
            R = frame.rotation
            speed = np.concatenate([R @ speed[:3], R @ speed[3:]])
        else:
            acc = self._reg(12)
        if not (np.all(np.isfinite(speed)) and acc > 0):
            self.stop_program(f"{NAMES[cmd]} with a non-finite speed or an acceleration <= 0")
            return False
        self._reference(CartesianSpeed, t, q, v)
        self.ref.set(speed, acc)
        # moveUntilContact's script loops until a contact: the command is never done
        self.pending_done = cmd == CMD_UNTIL_CONTACT
        return True

    def _move_path(self, t: float, q) -> bool:
        """movePath (45): the waypoints ur_rtde wrote into the uploaded script, one move
        after the other (``signal_async_progress(i)`` at each: the progress is the
        waypoint's index). Blends join moves (``BlendedLines`` for lines only, else
        ``_BlendedMoves``); movep or movec is not emulated: refused before the arm moves,
        naming the waypoint."""
        if not self.path:
            self.stop_program("movePath: the uploaded script holds no path")
            return False
        for i, w in enumerate(self.path):
            if w.kind not in ("movel", "movej"):
                self.stop_program(
                    f"movePath: waypoint {i} is a {w.kind}, which the twin does not emulate "
                    "(movel or movej)"
                )
                return False
        # the moves: one each, those joined by blends (r > 0 before them) as one run
        moves: list[tuple[int, list[Waypoint]]] = []
        for i, w in enumerate(self.path):
            if moves and moves[-1][1][-1].blend > 0:
                moves[-1][1].append(w)
            else:
                moves.append((i, [w]))
        self._path_left = moves
        self._use_scales(None, None)
        self.mode = "track"
        self._begin_move()
        return self._next_waypoint(t, q)

    def _next_waypoint(self, t: float, q) -> bool:
        """Start the path's next move; False when there is none or it cannot start."""
        if not self._path_left:
            return False
        i, run = self._path_left.pop(0)
        self._write_async(i)  # signal_async_progress(i)
        w = run[0]
        target = np.asarray(w.target, dtype=float)
        name = f"movePath waypoint {i}"
        if len(run) > 1:
            return self._blended(t, q, i, run)
        if w.kind == "movej":
            goal = self._ik(pose_se3(target), q, name) if w.pose else target
            if goal is None:
                self._path_left = []
                return False
            self.ref = _Trajectory.move(t, q.copy(), goal, w.speed, w.acc)
            return True
        goal = self._waypoint_pose(w)
        try:
            self.ref = CartesianMove(self.model, self.data, self.tool_id, t, q.copy(), goal,
                                     w.speed, w.acc, (KP, KD), self._tcp())  # fmt: skip
        except UnreachableLineError as e:
            self._path_left = []
            self.stop_program(f"{name}: out of reach ({e})")
            return False
        return True

    def _waypoint_pose(self, w: Waypoint) -> pin.SE3:
        """A waypoint's TCP pose: as given (p[...]), or FK of its joints."""
        return pose_se3(w.target) if w.pose else self._tcp_pose(np.asarray(w.target))

    def _blended(self, t: float, q, first: int, run: list[Waypoint]) -> bool:
        """Moves joined by blends: lines only in tool space (``BlendedLines``), else in
        joint space (``_BlendedMoves``); the progress register says each waypoint's index
        as its move starts."""
        if any(w.kind == "movej" for w in run):
            return self._blended_moves(t, q, first, run)
        goals = [self._waypoint_pose(w) for w in run]
        try:
            self.ref = BlendedLines(self.model, self.data, self.tool_id, t, q.copy(),
                                    [(g, w.speed, w.acc, w.blend) for g, w in zip(goals, run)],
                                    (KP, KD), self._tcp())  # fmt: skip
        except UnreachableLineError as e:
            self._path_left = []
            self.stop_program(
                f"movePath waypoints {first}-{first + len(run) - 1}: out of reach ({e})"
            )
            return False
        self._line_starts = [(seg[0], first + k) for k, seg in enumerate(self.ref.segments)][1:]
        return True

    def _blended_moves(self, t: float, q, first: int, run: list[Waypoint]) -> bool:
        moves, q_from, t_k = [], q.copy(), t
        for k, w in enumerate(run):
            name = f"movePath waypoint {first + k}"
            goal = self._waypoint_pose(w) if w.kind == "movel" or w.pose else None
            if w.kind == "movej":
                q_goal = self._ik(goal, q_from, name) if w.pose else np.asarray(w.target)
                if q_goal is None:
                    self._path_left = []
                    return False
                move = _Trajectory.move(t_k, q_from.copy(), q_goal, w.speed, w.acc)
            else:
                try:
                    move = self._line(t_k, q_from, goal, w.speed, w.acc)
                except UnreachableLineError as e:
                    self._path_left = []
                    self.stop_program(f"{name}: out of reach ({e})")
                    return False
                q_goal = move.q_end
            moves.append(move)
            if k + 1 < len(run):
                t_k = self._blend_start(move, q_from, q_goal, w, run[k + 1])
            q_from = np.array(q_goal, dtype=float)
        self.ref = _BlendedMoves(moves)
        self._line_starts = [(m.t0, first + k) for k, m in enumerate(moves)][1:]
        return True

    def _blend_start(self, move, q_from, q_goal, w: Waypoint, nxt: Waypoint) -> float:
        """When the next move starts: once this one has the TCP its blend radius from its
        waypoint (at most half of this move's and of the next one's straight distance, as
        between lines); its end without a blend."""
        p_from, p_goal = (self._tcp_pose(x).translation for x in (q_from, q_goal))
        p_next = self._waypoint_pose(nxt).translation
        dist = float(np.linalg.norm(p_goal - p_from))
        r = min(w.blend, 0.5 * dist, 0.5 * float(np.linalg.norm(p_next - p_goal)))
        if r <= 0:
            return move.t_end
        if isinstance(move, CartesianMove):  # the TCP's distance along its line
            moved = float(np.linalg.norm(move.line)) > 1e-7
            return move.t0 + time_to(move.profile, move.length - r) if moved else move.t_end
        # a joint move: the last time its TCP is r or more from the waypoint
        times = np.linspace(move.t0, move.t_end, 201)
        far = [float(np.linalg.norm(self._tcp_pose(move.at(x)[0]).translation - p_goal)) >= r
               for x in times]  # fmt: skip
        k = max(i for i, f in enumerate(far) if f)
        lo, hi = times[k], times[min(k + 1, len(times) - 1)]
        for _ in range(30):  # bisection to 1e-9 of the move's duration
            mid = 0.5 * (lo + hi)
            if np.linalg.norm(self._tcp_pose(move.at(mid)[0]).translation - p_goal) >= r:
                lo = mid
            else:
                hi = mid
        return lo

    def _tcp(self) -> pin.SE3:
        return pose_se3(self.state.get("tcp_offset", (0.0,) * 6))

    def _tcp_pose(self, q, tcp: pin.SE3 | None = None) -> pin.SE3:
        """The TCP's placement at joints q (``tcp``: the offset, else the active one)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.tool_id] * (self._tcp() if tcp is None else tcp)

    def _ik(self, pose: pin.SE3, q_near, name: str, stop: bool = True):
        """Joints putting the TCP at ``pose``, the solution nearest ``q_near`` (Newton
        from there), within the joint limits; None (the program stopped, as the
        script's get_inverse_kin raises on the robot, if ``stop``) when there is none."""
        q, err = inverse_kinematics(self.robot, pose * self._tcp().inverse(), q_near)
        if err <= 1e-6 and within_limits(self.robot, q):
            return q
        if stop:
            p = np.round(pose.translation, 4).tolist()
            self.stop_program(f"{name}: no inverse kinematics solution for the pose at {p} m")
        return None

    def _configure(self, t: float, q, v) -> bool:
        """setTcp (29), setPayload (17), setTargetPayload (65), setGravity (59), teachMode
        (18), endTeachMode (19)."""
        cmd = self._int(0)
        if cmd == CMD_SET_TCP:
            tcp = self._regs(0)
            if not np.all(np.isfinite(tcp)):
                self.stop_program("setTcp with a pose that is not finite")
                return False
            self.state["tcp_offset"] = tuple(map(float, tcp))
            return True
        if cmd in (CMD_SET_PAYLOAD, CMD_SET_TARGET_PAYLOAD):
            d = self.robot.description
            mass, cog = self._reg(0), tuple(self._reg(1 + i) for i in range(3))
            # the script (5.0 / 5.10 on): a CoM of (0, 0, 0) keeps the one set
            cog = d.payload_com if not any(cog) else cog
            if cmd == CMD_SET_PAYLOAD:
                inertia = d.payload_inertia  # kept (a point mass where none was given)
            else:  # UR's [Ixx, Iyy, Izz, Ixy, Ixz, Iyz]
                ixx, iyy, izz, ixy, ixz, iyz = (self._reg(4 + i) for i in range(6))
                inertia = (ixx, ixy, ixz, iyy, iyz, izz)
            name = NAMES[cmd]
            finite = all(map(math.isfinite, (mass, *cog, *inertia)))
            if not (finite and mass >= 0):
                self.stop_program(f"{name}({mass:g} kg, cog {list(cog)}): not finite or negative")
                return False
            return self._carry(name, replace(d, payload_mass=mass, payload_com=cog,
                                             payload_inertia=tuple(inertia)))  # fmt: skip
        if cmd == CMD_SET_GRAVITY:
            up = np.array([self._reg(0), self._reg(1), self._reg(2)])
            if not (np.all(np.isfinite(up)) and np.linalg.norm(up) > 0):
                self.stop_program(f"setGravity({up.tolist()}): a direction not finite or zero")
                return False
            # UR's set_gravity takes the direction the robot is held against (a floor-
            # mounted arm: [0, 0, 9.82]); the acceleration of gravity is its opposite
            gravity = tuple(map(float, -up))
            return self._carry("setGravity", replace(self.robot.description, gravity=gravity))
        if cmd == CMD_TEACH:
            # No hand on the twin: the arm, gravity compensated (the plant's own), holds still
            # up to its friction; what moves it is only the speed it had.
            self.tau, self.mode, self.ref = np.zeros(6), "torque", None
            return True
        self._decelerate(q, v, STOP_DECELERATION, t)  # endTeachMode: the arm held again
        return True

    def _carry(self, name: str, description) -> bool:
        """The twin's dynamics become ``description``'s (a payload, the mounting), the
        plant's with them: the program on the twin says what the arm carries."""
        if description == self.robot.description:
            return True  # nothing changes: any plant takes it
        use = getattr(self.component, "use_robot", None)
        if self.component is not None and use is None:
            self.stop_program(
                f"{name}: the {self.component.name} plant's dynamics are fixed when it is "
                "instantiated; serve with --plant pinocchio to change them from a program, "
                "or give the payload to serve (--payload, a twin file's [payload])"
            )
            return False
        robot = description.build()
        if use is not None:
            use(robot)
        self.robot, self.model, self.data = robot, robot.model, robot.create_data()
        if self.on_robot is not None:
            self.on_robot(robot)
        return True

    def _kinematics(self, t: float, q, v) -> bool:
        """The kinematic queries: results in output doubles 0-5 or output int 1."""
        cmd = self._int(0)
        s = self.state
        if cmd == CMD_TCP_OFFSET:
            self._write_doubles(_vector(s["tcp_offset"]))
        elif cmd == CMD_FK:
            self._write_doubles(_vector(se3_pose(self._tcp_pose(q))))
        elif cmd == CMD_FK_Q:
            # the script reads the offset from doubles 6-11 whatever the client sent
            # (ur_rtde sends q alone when the offset is zero or not given)
            fk = self._tcp_pose(self._regs(0), pose_se3(self._regs(6)))
            self._write_doubles(_vector(se3_pose(fk)))
        elif cmd == CMD_FLANGE_POSE:
            self._write_doubles(_vector(se3_pose(self._tcp_pose(q, pin.SE3.Identity()))))
        elif cmd == CMD_POSE_TRANS:
            self._write_doubles(
                _vector(se3_pose(pose_se3(self._regs(0)) * pose_se3(self._regs(6))))
            )
        elif cmd in (CMD_IK, CMD_IK_NEAR, CMD_IK_HAS, CMD_IK_HAS_NEAR):
            near = self._regs(6) if cmd in (CMD_IK_NEAR, CMD_IK_HAS_NEAR) else q
            has = cmd in (CMD_IK_HAS, CMD_IK_HAS_NEAR)
            sol = self._ik(pose_se3(self._regs(0)), near, NAMES[cmd], stop=not has)
            if has:
                s["output_int_register_1"] = int(sol is not None)
            elif sol is None:
                return False
            else:
                self._write_doubles(_vector(sol))
        elif cmd == CMD_SAFE_JOINTS:
            s["output_int_register_1"] = int(self.limits.position_violation(self._regs(0)) is None)
        elif cmd == CMD_SAFE_POSE:
            sol = self._ik(pose_se3(self._regs(0)), q, NAMES[cmd], stop=False)
            s["output_int_register_1"] = int(sol is not None)
        elif cmd == CMD_STEADY:
            moving = self.mode == "track" and self.ref is not None and t < self.ref.t_end
            s["output_int_register_1"] = int(not moving and float(np.abs(v).max()) < STEADY_RAD_S)
        return True

    def _decelerate(self, q, v, a: float, t: float | None = None) -> None:
        q = self._q if q is None else q
        v = self._v if v is None else v
        t = self._t_now(t)
        self._use_scales(None, None)
        self.ref = _Trajectory.stop(t, np.array(q, dtype=float), np.array(v, dtype=float), a)
        self.mode = "track"

    def _t_now(self, t):
        if t is not None:
            return t
        return self._clock if self._clock is not None else float(self.state.get("timestamp", 0.0))

    def _track(self, t: float, q, v) -> np.ndarray:
        try:
            q_ref, v_ref, a_ref = self.target = self.ref.at(t)
        except UnreachableLineError as e:  # moveL's line, mid-way
            self.protective_stop(f"moveL: {e}", q, v)
            q_ref, v_ref, a_ref = self.target = self.ref.at(t)
        # the reference on the motion clock: its speed and acceleration in the twin's time
        k = self.speed_scale
        if k != 1.0:
            v_ref, a_ref = v_ref * k, a_ref * (k * k)
            self.target = (q_ref, v_ref, a_ref)
        kp, kd = self.ref.gains
        a = a_ref + kp * (q_ref - q) + kd * (v_ref - v)
        tau = pin.rnea(self.model, self.data, q, v, a) - self._gravity(q)
        return np.clip(tau, -self.tau_max, self.tau_max)

    def _gravity(self, q) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q)

    def _use_scales(self, viscous, coulomb) -> None:
        """The plant's friction under direct torque: the controller cancels the scales'
        share (zeros, as the 1.6.5 script passes them, unless ``honour_scales``)."""
        c = self.component
        if self.friction is None or c is None or not hasattr(c, "friction"):
            return
        if viscous is None:
            f = self.friction
        elif not self.honour_scales:
            f = self._no_compensation()
        else:
            f = replace(
                self.friction,
                compensation=True,
                viscous_scale=tuple(np.clip(viscous, 0, None)),
                coulomb_scale=tuple(np.clip(coulomb, 0, None)),
            )
        if f is not self._friction_now and f != self._friction_now:
            self._friction_now = f
            c.friction = f

    def _no_compensation(self):
        nc = getattr(self, "_nc", None)
        if nc is None:
            nc = self._nc = replace(self.friction, compensation=False)
        return nc

    # -- what the getters read ----------------------------------------------------------
    def _write_doubles(self, values: dict) -> None:
        for i, x in values.items():
            self.state[f"output_double_register_{i}"] = float(x)

    def _joint_torques(self, q, v) -> dict:
        if self._last is None:
            return _vector(np.zeros(6))
        q0, v0, tau0 = self._last
        a = (v - v0) / self.period
        tau = tau0 - pin.rnea(self.model, self.data, q0, v0, a)
        if self.friction is not None:
            tau = tau + self.friction.torque(v)  # the controller's friction model, corrected
        return _vector(tau)

    def _mass_matrix(self, q, v) -> dict:
        M = pin.crba(self.model, self.data, q)
        return _matrix(np.triu(M) + np.triu(M, 1).T)

    def _coriolis(self, q, v) -> dict:
        return _vector(pin.rnea(self.model, self.data, q, v, np.zeros(6)) - self._gravity(q))

    def _target_qdd(self, q, v) -> dict:
        return _vector(self.target[2] if self.target is not None else np.zeros(6))

    def _jacobian(self, q, v) -> dict:
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        return _matrix(pin.getFrameJacobian(m, d, self.tool_id, pin.LOCAL_WORLD_ALIGNED))

    def _jacobian_dot(self, q, v) -> dict:
        m, d = self.model, self.data
        pin.computeJointJacobiansTimeVariation(m, d, q, v)
        pin.updateFramePlacements(m, d)
        return _matrix(
            pin.getFrameJacobianTimeVariation(m, d, self.tool_id, pin.LOCAL_WORLD_ALIGNED)
        )

    def _step_time(self, q, v) -> dict:
        return {0: self.period}

    def _q_history(self, q, v) -> dict:
        steps = self._int(1)
        steps = min(max(steps, 0), len(self._history) - 1) if self._history else 0
        return _vector(self._history[-1 - steps] if self._history else q)

    def _target_waypoint(self, q, v) -> dict:
        ref = self.ref
        if self.mode == "track" and isinstance(ref, _Trajectory) and ref.length > 0:
            qt = ref.q0 + ref.length * ref.dir  # the move's end
        elif self.target is not None:
            qt = self.target[0]
        else:
            qt = q
        m, d = self.model, self.data
        pin.framesForwardKinematics(m, d, qt)
        tool = d.oMf[self.tool_id]
        return _vector(np.concatenate([tool.translation, pin.log3(tool.rotation)]))

    # -- outputs -----------------------------------------------------------------------
    def _set_outputs(self) -> None:
        s = self.state
        s["runtime_state"] = RUNTIME_PLAYING if self.running else RUNTIME_STOPPED
        powered = self.robot_mode != MODE_POWER_OFF
        s["robot_mode"] = self.robot_mode
        s["robot_status_bits"] = (ROBOT_POWER_ON if powered else 0) | (
            ROBOT_PROGRAM_RUNNING if self.running else 0
        )
        if self.protective_stopped:
            s["safety_mode"] = s["safety_status"] = SAFETY_PROTECTIVE_STOP
            s["safety_status_bits"] = STATUS_BIT_PROTECTIVE
        else:
            s["safety_mode"] = s["safety_status"] = SAFETY_NORMAL
            s["safety_status_bits"] = STATUS_BIT_NORMAL

    def _write_async(self, value: int) -> None:
        """The script's write_async_progress_register: operation id (bits 24-30, a new
        one for each operation started: ``value`` 0), write count (bits 16-23), running
        (bit 15) and progress (bits 0-14); -1: finished (not running)."""
        self._wr_count = (self._wr_count + 1) % 128
        if value == 0:
            self._op_id = (self._op_id + 1) % 128
        reg = (self._op_id << 24) | (self._wr_count << 16)
        if value >= 0:
            reg += min(value, 32767) + 32768
        self.state["output_int_register_2"] = reg

    def _write_async_finished(self) -> None:
        self.async_running = False
        self._write_async(-1)

    def _start_async(self) -> None:
        # stop_async_move() (the one before, if any, finished), then the new one started
        if self.async_running:
            self._write_async(-1)
        self.async_running = True
        self._write_async(0)


CARTESIAN = {
    **dict.fromkeys((CMD_MOVEJ_IK, CMD_MOVEL, CMD_MOVEL_FK), ControlScript._move_l),
    **dict.fromkeys(
        (
            CMD_SET_TCP,
            CMD_SET_PAYLOAD,
            CMD_SET_TARGET_PAYLOAD,
            CMD_SET_GRAVITY,
            CMD_TEACH,
            CMD_END_TEACH,
        ),
        ControlScript._configure,
    ),
    **dict.fromkeys(
        (
            CMD_TCP_OFFSET,
            CMD_FK,
            CMD_FK_Q,
            CMD_FLANGE_POSE,
            CMD_POSE_TRANS,
            CMD_IK,
            CMD_IK_NEAR,
            CMD_IK_HAS,
            CMD_IK_HAS_NEAR,
            CMD_SAFE_JOINTS,
            CMD_SAFE_POSE,
            CMD_STEADY,
        ),
        ControlScript._kinematics,
    ),
}

GETTERS = {
    CMD_JOINT_TORQUES: ControlScript._joint_torques,
    CMD_MASS_MATRIX: ControlScript._mass_matrix,
    CMD_CORIOLIS: ControlScript._coriolis,
    CMD_TARGET_QDD: ControlScript._target_qdd,
    CMD_JACOBIAN: ControlScript._jacobian,
    CMD_JACOBIAN_DOT: ControlScript._jacobian_dot,
    CMD_STEP_TIME: ControlScript._step_time,
    CMD_Q_HISTORY: ControlScript._q_history,
    CMD_TARGET_WAYPOINT: ControlScript._target_waypoint,
}


def _vector(x) -> dict:
    return dict(enumerate(np.asarray(x, dtype=float)[:6]))


def _matrix(m) -> dict:
    """A 6x6 matrix as the script writes it: column-major, registers 0-23 then 36-47."""
    flat = np.asarray(m, dtype=float).T.reshape(36)
    return {(i if i < 24 else i + 12): x for i, x in enumerate(flat)}


class _Servo:
    """servoJ's reference: a first-order lag of ``lookahead`` s towards the latest
    target, each joint at most at its speed limit; tracked with stiffness ``gain``."""

    t_end = math.inf

    def __init__(self, t: float, q, v, v_max) -> None:
        self.t = t
        self.q, self.v, self.a = np.array(q, dtype=float), np.array(v, dtype=float), np.zeros(6)
        self.target = self.q.copy()
        self.v_max = np.asarray(v_max, dtype=float)
        self.lookahead = 0.1
        self.gains = (KP, KD)

    def set(self, target, lookahead: float, gain: float) -> None:
        self.target = np.asarray(target, dtype=float)
        self.lookahead = lookahead
        self.gains = (gain, 2.0 * math.sqrt(gain))

    def at(self, t: float):
        dt = t - self.t
        if dt > 0:
            v = np.clip((self.target - self.q) / self.lookahead, -self.v_max, self.v_max)
            self.a = (v - self.v) / dt
            self.q = self.q + 0.5 * (self.v + v) * dt
            self.v, self.t = v, t
        return self.q, self.v, self.a


class _Speed:
    """speedJ's reference: the speed goes to the target at ``acc`` (the leading joint's;
    the others in proportion, so all arrive together), the position its integral."""

    t_end = math.inf
    gains = (KP, KD)

    def __init__(self, t: float, q, v) -> None:
        self.t = t
        self.q, self.v, self.a = np.array(q, dtype=float), np.array(v, dtype=float), np.zeros(6)
        self.qd, self.acc = self.v.copy(), 1.0

    def set(self, qd, acc: float) -> None:
        self.qd, self.acc = np.asarray(qd, dtype=float), acc

    def at(self, t: float):
        dt = t - self.t
        if dt > 0:
            dv = self.qd - self.v
            lead = float(np.max(np.abs(dv)))
            v = self.v + (dv if lead <= self.acc * dt else dv * (self.acc * dt / lead))
            self.a = (v - self.v) / dt
            self.q = self.q + 0.5 * (self.v + v) * dt
            self.v, self.t = v, t
        return self.q, self.v, self.a


class _BlendedMoves:
    """A path's moves (a joint trapezoid for movej, a TCP line for movel) joined by
    blends in joint space: each move starts where the one before it has the TCP its blend
    radius from that move's waypoint, and the two overlap (their joint displacements
    add). Outside the overlaps each move runs as it would alone: a movel on its line."""

    gains = (KP, KD)

    def __init__(self, moves: list) -> None:
        self.moves = moves
        self.starts = [m.q0.copy() for m in moves]
        self.t0 = moves[0].t0
        self.t_end = max(m.t_end for m in moves)

    def at(self, t: float):
        q, v, a = self.starts[0].copy(), np.zeros(6), np.zeros(6)
        for k, (move, start) in enumerate(zip(self.moves, self.starts)):
            if k > 0 and t <= move.t0:
                break
            qk, vk, ak = move.at(min(max(t, move.t0), move.t_end))
            q += qk - start
            if t < move.t_end:
                v += vk
                a += ak
        return q, v, a


class _Trajectory:
    """A joint reference (q, v, a)(t): a synchronised trapezoid (``cartesian.Trapezoid``
    in the leading joint's travel) or a deceleration."""

    gains = (KP, KD)

    def __init__(self, t0, q0, direction, length, v, a, v0=0.0) -> None:
        self.t0, self.q0, self.dir = t0, q0, direction
        self.length, self.acc, self.v0 = length, a, v0
        if v0 > 0:  # decelerate from v0 to rest
            self.t_end = t0 + v0 / a
        else:
            self.profile = Trapezoid(max(length, 0.0), v, a)
            self.t_end = t0 + self.profile.duration

    @classmethod
    def move(cls, t0, q0, target, speed, acc):
        d = target - q0
        length = float(np.max(np.abs(d)))
        direction = d / length if length > 0 else np.zeros(6)
        return cls(t0, q0, direction, length, speed, acc)

    @classmethod
    def stop(cls, t0, q0, v0, acc):
        speed = float(np.max(np.abs(v0)))
        direction = v0 / speed if speed > 0 else np.zeros(6)
        return cls(t0, q0, direction, 0.0, 0.0, acc, v0=speed)

    def at(self, t: float):
        """(q, v, a) at t: the path s(t) along ``dir``."""
        tau = t - self.t0
        if self.v0 > 0:
            s, sd, sdd = decelerating(self.v0, self.acc, tau)
        else:
            s, sd, sdd = self.profile.at(max(0.0, tau))
        return self.q0 + s * self.dir, sd * self.dir, sdd * self.dir


class _ScriptRobot:
    """What a URScript program does to the twin and asks of it (``urscript.Interpreter``'s
    robot), through the control script's own motions, I/O and model."""

    def __init__(self, cs: ControlScript) -> None:
        self.cs = cs

    def now(self) -> float:
        return self.cs._t_real  # sleep is the controller's time, not slowed by the slider

    def motion_done(self) -> bool:
        cs = self.cs
        return cs.mode != "track" or cs.ref is None or cs._clock >= cs.ref.t_end

    def call(self, name: str, a: dict) -> None:
        cs, s = self.cs, self.cs.state
        t, q, v = cs._clock, cs._q, cs._v
        if name in ("movej", "movel"):
            if a["r"] or a["t"]:
                raise ValueError(
                    "a blend radius r or a time t is not run by the twin's URScript (a move "
                    "stops at its target at its speed and acceleration); give r=0, t=0"
                )
            speed, acc = float(a["v"]), float(a["a"])
            if not (speed > 0 and acc > 0):
                raise ValueError(f"speed {speed} and acceleration {acc} must be > 0")
            target = a["q" if name == "movej" else "pose"]
            if name == "movej":
                if isinstance(target, Pose):
                    target = cs._ik(pose_se3(target), q, "movej", stop=False)
                    if target is None:
                        raise ValueError("no inverse kinematics solution for the pose")
                cs._track_ref(_Trajectory.move(t, q.copy(), _joints(target), speed, acc))
            else:
                goal = (
                    pose_se3(target) if isinstance(target, Pose) else cs._tcp_pose(_joints(target))
                )
                try:
                    cs._track_ref(cs._line(t, q, goal, speed, acc))
                except UnreachableLineError as e:
                    raise ValueError(f"the target is out of reach ({e})") from None
        elif name in ("stopj", "stopl"):
            if not (is_number(a["a"]) and a["a"] > 0):
                raise ValueError(f"a deceleration > 0, got {a['a']!r}")
            cs._stop(t, q, v, float(a["a"]), along_line=name == "stopl")
        elif name == "textmsg":
            cs.say(f"textmsg: {as_text(a['s1'])}{as_text(a['s2'])}")
        elif name == "popup":
            if a["blocking"]:
                raise ValueError("blocking=True waits for an operator the twin does not have")
            cs.say(f"popup ({a['title']}): {a['s']}")
        elif name == "set_tcp":
            s["tcp_offset"] = tuple(map(float, _pose(a["pose"])))
        elif name == "set_payload":
            d = cs.robot.description
            cog = d.payload_com if a["cog"] is None else tuple(map(float, a["cog"]))
            if not cs._carry(
                "set_payload", replace(d, payload_mass=float(a["m"]), payload_com=cog)
            ):
                raise ValueError("refused (the program stopped)")
        elif name.endswith("digital_out"):
            n, level = int(a["n"]), bool(a["b"])
            kind = {"set_configurable_digital_out": "configurable", "set_tool_digital_out": "tool"}
            which = kind.get(name, "standard")
            if not 0 <= n < (2 if which == "tool" else 8):
                raise ValueError(f"no {which} digital output {n}")
            apply_io_inputs(s, {f"{which}_digital_output_mask": 1 << n,
                                f"{which}_digital_output": int(level) << n})  # fmt: skip
        elif name.endswith("analog_out"):
            n = int(a["n"])
            if n not in (0, 1):
                raise ValueError(f"no standard analog output {n}")
            kinds = int(s.get("analog_io_types", 0)) >> 2  # the output's domain as it is
            apply_io_inputs(s, {"standard_analog_output_mask": 1 << n,
                                "standard_analog_output_type": kinds,
                                f"standard_analog_output_{n}": float(a["f"])})  # fmt: skip
        elif name.startswith("write_output_"):
            key, cast = _register(name, a["address"], "output")
            s[key] = cast(a["value"])
        else:
            raise KeyError(name)

    def ask(self, name: str, a: dict):
        cs, s = self.cs, self.cs.state
        q = cs._q
        if name.startswith("read_input_"):
            return s.get(_register(name, a["address"], "input")[0], 0)
        if name in ("get_standard_digital_out", "get_standard_digital_in"):
            bits = s.get(
                "actual_digital_output_bits"
                if name.endswith("out")
                else "actual_digital_input_bits",
                0,
            )
            return bool(int(bits) >> int(a["n"]) & 1)
        if name == "get_actual_joint_positions":
            return [float(x) for x in q]
        if name == "get_actual_joint_speeds":
            return [float(x) for x in cs._v]
        if name in ("get_actual_tcp_pose", "get_target_tcp_pose"):
            return Pose(s["actual_TCP_pose" if "actual" in name else "target_TCP_pose"])
        if name == "get_forward_kin":
            joints = q if a["q"] is None else _joints(a["q"])
            tcp = None if a["tcp"] is None else pose_se3(_pose(a["tcp"]))
            return Pose(se3_pose(cs._tcp_pose(joints, tcp)).tolist())
        if name == "get_inverse_kin":
            near = q if a["qnear"] is None else _joints(a["qnear"])
            found = cs._ik(pose_se3(_pose(a["x"])), near, "get_inverse_kin", stop=False)
            if found is None:
                raise ValueError("no inverse kinematics solution for the pose")
            return [float(x) for x in found]
        if name.startswith("pose_"):
            poses = [pose_se3(_pose(a[k])) for k in FUNCTIONS[name][1]]
            if name == "pose_trans":
                return Pose(se3_pose(poses[0] * poses[1]).tolist())
            if name == "pose_inv":
                return Pose(se3_pose(poses[0].inverse()).tolist())
            if name == "pose_add":
                # UR's manual: p_3.P = p_1.P + p_2.P, p_3.R = p_1.R * p_2.R
                m = pin.SE3(poses[0].rotation @ poses[1].rotation,
                            poses[0].translation + poses[1].translation)  # fmt: skip
                return Pose(se3_pose(m).tolist())
            return float(np.linalg.norm(poses[0].translation - poses[1].translation))
        return pure(name, a)


def _joints(x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if isinstance(x, Pose) or a.shape != (6,) or not np.all(np.isfinite(a)):
        raise ValueError(f"joint positions are 6 finite numbers, got {x!r}")
    return a


def _pose(x) -> list[float]:
    if len(x) != 6 or not all(isinstance(v, int | float) and math.isfinite(v) for v in x):
        raise ValueError(f"a pose is 6 finite numbers, got {x!r}")
    return [float(v) for v in x]


# URScript's register kinds: RTDE's field name and the value's type
_REGISTERS = {"integer": ("int", int), "float": ("double", float), "boolean": ("bit", bool)}


def _register(function: str, address, direction: str) -> tuple[str, type]:
    """The RTDE field a URScript ``{write_output,read_input}_<kind>_register(address)``
    names, and its value's type. The address is an integer 0-47 (ur_rtde's script uses
    0-23 unless told to take the upper range, 24-47); RTDE's bit registers start at 64."""
    if type(address) is not int or not 0 <= address <= 47:
        raise ValueError(f"a register address is an integer 0-47, got {address!r}")
    field, cast = _REGISTERS[function.rsplit("_", 2)[-2]]
    return f"{direction}_{field}_register_{address + (64 if field == 'bit' else 0)}", cast

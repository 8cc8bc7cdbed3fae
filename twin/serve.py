"""``serve``: the twin behind the robot's RTDE interface, in real time.

A plant of the twin (``twin.plants.factory.make_plant``) steps every 2 ms of wall time
with zero torque input: as a UR controller holds the arm, gravity is compensated (the
plant's ``tau`` excludes g(q)) and friction acts as the twin file says, so the arm
stays where it is. After each step the state goes to every RTDE client at its
recipe's frequency (``twin.rtde.server``; ur_rtde's ``RTDEReceiveInterface`` asks for
500 Hz on an e-Series).

The loop is one thread: before each 2 ms deadline it waits in the server's ``poll`` (the
sockets' selector) until ~1 ms before it (``spin``; with no client connected, until the
deadline itself), then spins on the monotonic clock, steps the plant and publishes.
Every socket is non-blocking, so a client can cost CPU time but never block the loop;
``ServeStats`` measures how late each step started (``lateness``) and how long step +
publish took (``work``). A loop more than ``RESYNC_S`` behind (a stopped process, an
overloaded machine) starts again from now instead of running a burst; those are counted
in ``resyncs``.

What the RTDE fields carry (the rest: ``fields.zero_value``, zeros):

================================  ======================================================
timestamp                         s since serve started (the simulated time, 2 ms ticks)
actual_q / actual_qd              the plant's q, v (measured: with the twin file's
                                  [noise]; its [delay] delays every torque the
                                  controller applies, as in ``run``)
target_q / target_qd /            the control program's reference while the arm tracks
target_qdd                        one (moveJ, servoJ, speedJ, a stop); else actual q, qd
                                  and zeros (the arm held where it is)
target_moment,                    the plant's applied joint torque (zero input + g(q))
actual_current_as_torque
actual_TCP_pose, target_TCP_pose  tool0 in base by Pinocchio FK (of target_q for the
                                  target): x, y, z, rotation vector (``pin.log3``); the
                                  TCP is the flange (no TCP offset is set on the twin)
actual_TCP_speed, target_TCP_...  tool0's velocity, base-aligned (v, omega)
actual_tool_accelerometer         gravity's reaction in the tool0 frame, m/s^2
elbow_position / elbow_velocity   the elbow joint's origin in base, and its velocity
actual_momentum                   |linear momentum| of the arm, kg m/s
payload, payload_cog,             the twin's payload (mass, CoM in tool0, inertia)
payload_inertia
actual_execution_time             0 (not modelled: see below)
robot_mode 7 (RUNNING), joint_mode 253 (RUNNING) each, safety_mode / safety_status 1
(NORMAL), runtime_state 1 (STOPPED: no program), robot_status_bits 1 (power on),
safety_status_bits 1 (normal mode), speed_scaling / target_speed_fraction 1.0,
joint_temperatures 30 C, actual_main_voltage / actual_robot_voltage 48 V and
actual_joint_voltage 48 V each, actual_robot_current 0 A, tool_temperature 30 C:
an idle, powered robot's values (nominal, not measured on one). actual_current,
target_current, joint_control_output, actual_TCP_force, ft_raw_wrench: zeros (the twin
has no motor model and no external force).
================================  ======================================================

Only the timestamp changes from one cycle to the next while the arm is held: ur_rtde
1.6.5's ``startFileRecording`` samples the received state on a timer of its own, not
per package, so it writes some packages twice and skips others, and a field that
changed between its reads of one row (a torn row) makes two rows with one time and
different values, which ``validation.logs.read_log`` refuses. So no per-cycle
measurement (e.g. the loop's own execution time) is published; ``ServeStats`` has it.

Input registers written by RTDE clients are readable as outputs.

ur_rtde's ``RTDEControlInterface`` works too (``control=True``, the default): the
dashboard server (``dashboard_port``, 29999) and the script port (``script_port``,
30003) listen on the same host (``twin.rtde.ports``); the control script it uploads is
not interpreted but emulated (``twin.rtde.control``): its register protocol drives the
plant's torque input from the next 2 ms step (``directTorque``, ``moveJ``, ``servoJ``,
``speedJ``, the stops, the getters, the watchdog, ``stopScript``), runtime_state is 2
(PLAYING) while it runs, and a torque beyond the model's limits is a protective stop.
While no program runs the input is zero, as above; after one stopped the arm decelerates
and is held where it came to rest. The control client going away (its RTDE connection
closed) stops the program too (a robot would keep running it with the last command).
"""

from __future__ import annotations

import ipaddress
import json
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TextIO

import numpy as np
import pinocchio as pin

from twin.blocks import DelayBlock, NoiseBlock
from twin.outcome import InputError, stop_on_first_interrupt
from twin.rtde import protocol as rtde_protocol
from twin.rtde.control import CONTROL_OWNER_FIELD, ControlScript
from twin.rtde.fields import OUTPUT_FIELDS, zero_value
from twin.rtde.ports import CONTROL_SCRIPT_MARKER, DashboardServer, ScriptPort
from twin.rtde.server import RtdeServer
from twin.twin_config import TwinConfig

PERIOD_NS = 2_000_000  # the controller cycle: 500 Hz
SPIN_S = 0.001  # spin (do not sleep) this close to each deadline
RESYNC_S = 0.1
# Where the twin's arm stands when no q0 is given: the pose ur_rtde's examples start from.
HOME_Q = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
ELBOW_JOINT = 3  # Pinocchio joint index of "elbow" (the universe is 0)

IDLE_VALUES: dict = {
    "robot_mode": 7,
    "joint_mode": (253,) * 6,
    "safety_mode": 1,
    "safety_status": 1,
    "runtime_state": 1,
    "robot_status_bits": 1,
    "safety_status_bits": 1,
    "speed_scaling": 1.0,
    "target_speed_fraction": 1.0,
    "joint_temperatures": (30.0,) * 6,
    "actual_main_voltage": 48.0,
    "actual_robot_voltage": 48.0,
    "actual_joint_voltage": (48.0,) * 6,
    "actual_robot_current": 0.0,
    "tool_temperature": 30.0,
}


@dataclass
class ServeStats:
    """What one ``serve`` measured. Times in seconds."""

    address: tuple = ()
    steps: int = 0
    elapsed: float = 0.0
    resyncs: int = 0
    lateness_p50: float = 0.0
    lateness_p99: float = 0.0
    lateness_max: float = 0.0
    work_p50: float = 0.0
    work_p99: float = 0.0
    work_max: float = 0.0
    clients_accepted: int = 0
    clients_dropped: int = 0
    cpu_s: float = 0.0
    notes: list = field(default_factory=list)


class TwinOutputs:
    """The RTDE output fields of one robot model, updated from (q, v, tau)."""

    def __init__(self, robot, payload_inertia: tuple) -> None:
        self.model = robot.model
        self.data = robot.create_data()
        self.tool_id = robot.tool_id
        self.mass = float(sum(y.mass for y in self.model.inertias))
        self.g = np.array(robot.description.gravity, dtype=float)
        d = robot.description
        self.values: dict = {n: zero_value(t) for n, t in OUTPUT_FIELDS.items()}
        self.values.update(IDLE_VALUES)
        self.values["payload"] = float(d.payload_mass)
        self.values["payload_cog"] = tuple(map(float, d.payload_com))
        self.values["payload_inertia"] = tuple(map(float, payload_inertia))
        self.values["target_qdd"] = (0.0,) * 6

    def update(
        self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, target: tuple | None = None
    ) -> None:
        """``target``: the controller's reference (q, v, a) while it tracks one; else the
        targets are the actual state (the arm held where it is)."""
        m, d = self.model, self.data
        tool, pose, speed = self._tcp(q, v)
        elbow = d.oMi[ELBOW_JOINT]
        elbow_v = pin.getVelocity(m, d, ELBOW_JOINT, pin.LOCAL_WORLD_ALIGNED).linear
        pin.centerOfMass(m, d, q, v)
        s = self.values
        s["timestamp"] = t
        s["actual_q"] = s["target_q"] = tuple(q.tolist())
        s["actual_qd"] = s["target_qd"] = tuple(v.tolist())
        if target is not None:
            s["target_q"], s["target_qd"], s["target_qdd"] = (tuple(x.tolist()) for x in target)
        else:
            s["target_qdd"] = (0.0,) * 6
        s["target_moment"] = s["actual_current_as_torque"] = tuple(tau.tolist())
        s["actual_TCP_pose"] = s["target_TCP_pose"] = pose
        s["actual_TCP_speed"] = s["target_TCP_speed"] = speed
        s["actual_tool_accelerometer"] = tuple((tool.rotation.T @ -self.g).tolist())
        s["elbow_position"] = tuple(elbow.translation.tolist())
        s["elbow_velocity"] = tuple(elbow_v.tolist())
        s["actual_momentum"] = float(self.mass * np.linalg.norm(d.vcom[0]))
        if target is not None:  # the TCP where the reference has it
            _, s["target_TCP_pose"], s["target_TCP_speed"] = self._tcp(target[0], target[1])

    def _tcp(self, q: np.ndarray, v: np.ndarray) -> tuple:
        """tool0 at (q, v): its placement, pose (x, y, z, rotation vector) and twist
        (v, omega, base-aligned); leaves the data's kinematics at (q, v)."""
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, q, v)
        pin.updateFramePlacement(m, d, self.tool_id)
        tool = d.oMf[self.tool_id]
        pose = (*map(float, tool.translation), *map(float, pin.log3(tool.rotation)))
        twist = pin.getFrameVelocity(m, d, self.tool_id, pin.LOCAL_WORLD_ALIGNED)
        return tool, pose, (*map(float, twist.linear), *map(float, twist.angular))


class ServedTwin:
    """The plant with the twin file's actuation delay and sensor noise (``twin.blocks``,
    as ``run`` has them): ``measured`` is what the controller and the clients see,
    ``step(k, tau)`` applies the controller's torque (gravity excluded) through the delay."""

    def __init__(self, component, cfg: TwinConfig, seed: int) -> None:
        n = len(component.outputs["q"])
        self.plant = component
        self.delay = DelayBlock(n, cfg.delay, PERIOD_NS * 1e-9)
        self.noise = None
        if cfg.noise is not None:
            self.noise = NoiseBlock(n, cfg.noise.q_std, cfg.noise.v_std, seed)
            self.noise.inputs = {"q": component.outputs["q"], "v": component.outputs["v"]}

    def setup(self) -> None:
        self.plant.setup(0)
        self.plant.inputs["tau"][:] = 0.0
        self.delay.setup(0)
        src = self.plant.outputs
        if self.noise is not None:
            self.noise.setup(0)
            self.noise.step(0, PERIOD_NS)
            src = self.noise.outputs
        self.q, self.v = src["q"], src["v"]
        self.tau_applied = self.plant.outputs.get("tau_applied", self.plant.inputs["tau"])

    def step(self, k: int, tau: np.ndarray) -> None:
        t_ns = k * PERIOD_NS
        self.delay.inputs["u"][:] = tau
        self.delay.step(t_ns, PERIOD_NS)
        self.plant.inputs["tau"][:] = self.delay.outputs["y"]
        self.plant.step(t_ns, PERIOD_NS)
        if self.noise is not None:
            self.noise.step(t_ns + PERIOD_NS, PERIOD_NS)


def check_host(host: str) -> str:
    """An IP address to bind to (a name is refused: say which interface)."""
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        if host == "localhost":
            return "127.0.0.1"
        raise InputError(f"--host {host!r} is not an IP address (e.g. 127.0.0.1)") from None


def serve(
    plant: str = "pinocchio",
    twin_config: TwinConfig | None = None,
    host: str = "127.0.0.1",
    port: int = 30004,
    payload: float | None = None,
    q0=None,
    duration: float | None = None,
    stop: threading.Event | None = None,
    spin: float = SPIN_S,
    stats_file: str | Path | None = None,
    out: TextIO | None = None,
    control: bool = True,
    dashboard_port: int = 29999,
    script_port: int = 30003,
    seed: int | None = None,
) -> ServeStats:
    """Serve the twin on ``host:port`` until Ctrl-C, SIGTERM, ``stop`` is set or
    ``duration`` seconds have passed; returns what it measured (also written as JSON to
    ``stats_file``). ``payload``: the payload mass [kg] on tool0 (or the twin file's [payload]).
    The twin file's friction, delay and noise act as in ``run`` (``seed``: the noise's).
    ``control``: also serve the dashboard (``dashboard_port``) and script
    (``script_port``) ports and emulate ur_rtde's control script. Prints one line on
    ``out`` (stdout) once it listens."""
    from twin.plants.factory import check_plant_spec, make_plant

    out = out if out is not None else sys.stdout
    host = check_host(host)
    if not (0 < int(port) < 65536):
        raise InputError(f"--port {port} is not a TCP port (1-65535)")
    try:
        check_plant_spec(plant)
    except ValueError as e:
        raise InputError(str(e)) from None
    cfg = twin_config if twin_config is not None else TwinConfig()
    desc = cfg.robot_description()
    if payload is not None:
        if not (math.isfinite(payload) and payload >= 0):
            raise InputError(f"--payload must be >= 0 kg, got {payload}")
        if cfg.payload is not None:
            raise InputError(
                "the payload is given twice: by --payload and by the twin file's [payload]; "
                "give it once"
            )
        desc = replace(desc, payload_mass=float(payload))
    robot = desc.build()
    q = np.array(HOME_Q if q0 is None else q0, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise InputError(f"q0 must be 6 finite joint angles [rad], got {q0!r}")
    if np.any(q < robot.q_min) or np.any(q > robot.q_max):
        raise InputError("q0 is outside the UR10e's joint limits")

    if seed is not None and cfg.noise is None:
        raise InputError("--seed sets the twin's sensor noise: this twin has no [noise] table")
    component = make_plant(plant, robot, q, friction=cfg.friction)
    twin = ServedTwin(component, cfg, 0 if seed is None else int(seed))
    outputs = TwinOutputs(robot, desc.payload_inertia)
    try:
        server = RtdeServer(host, int(port), outputs.values)
    except OSError as e:
        raise InputError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
    ports: list = []
    script = None
    control_note = ""
    if control:
        script = ControlScript(
            robot, outputs.values, component, cfg.friction, PERIOD_NS * 1e-9, out=out
        )

        def on_script(text: bytes) -> None:
            if CONTROL_SCRIPT_MARKER in text:
                script.start_program(direct_torque=b"direct_torque(" in text)
                script.owner = server.owners.get(CONTROL_OWNER_FIELD)
            else:
                script.say(
                    f"a URScript program of {len(text)} bytes was received: the twin does "
                    "not interpret URScript, it is not run"
                )

        for kind, port_no in (("dashboard", dashboard_port), ("script", script_port)):
            try:
                if kind == "dashboard":
                    ports.append(
                        DashboardServer(
                            server.sel, host, int(port_no), script, rtde_protocol.URCONTROL_VERSION
                        )
                    )
                else:
                    ports.append(ScriptPort(server.sel, host, int(port_no), on_script))
            except OSError as e:
                # RTDE alone still serves readers (RTDEReceiveInterface): say so, go on
                for x in ports:
                    x.close()
                ports, script = [], None
                control_note = (
                    f"cannot listen on {host}:{port_no} ({kind}): {e.strerror or e}; "
                    "serving RTDE only (no RTDEControlInterface)"
                )
                break
    stats = ServeStats(address=tuple(server.address))
    if control_note:
        stats.notes.append(control_note)
    cpu0 = time.process_time()
    # SIGTERM as Ctrl-C; a second signal while stopping does not cut the teardown short
    with stop_on_first_interrupt():
        try:
            twin.setup()
            outputs.update(0.0, twin.q, twin.v, np.asarray(twin.tau_applied))
            extra = "".join(
                f", {n} :{x.address[1]}" for n, x in zip(("dashboard", "script"), ports)
            )
            print(
                f"twin-cosim serve: RTDE on {server.address[0]}:{server.address[1]}{extra} "
                f"({plant} plant, 500 Hz; Ctrl-C stops)",
                file=out,
                flush=True,
            )
            if control_note:
                print(f"twin-cosim serve: {control_note}", file=out, flush=True)
            _loop(twin, outputs, server, stats, duration, stop, spin, script)
        except KeyboardInterrupt:
            pass
        finally:
            for x in ports:
                x.close()
            server.close()
            component.teardown()
            stats.cpu_s = time.process_time() - cpu0
            stats.clients_accepted = server.accepted
            stats.clients_dropped = server.dropped
            if stats_file is not None:
                Path(stats_file).write_text(json.dumps(asdict(stats), indent=1))
    return stats


def _loop(twin, outputs, server, stats, duration, stop, spin, script=None) -> None:
    period = PERIOD_NS * 1e-9
    zero = np.zeros(len(twin.q))
    n_keep = 1 << 16
    late = np.zeros(n_keep)
    work = np.zeros(n_keep)
    clock = time.monotonic
    t0 = clock()
    deadline = t0 + period
    tick = 0
    end = None if duration is None else t0 + duration
    try:
        while True:
            now = clock()
            if end is not None and now >= end:
                break
            if stop is not None and stop.is_set():
                break
            # With no client connected nobody sees the timing: sleep to the deadline
            # instead of spinning the last ``spin`` seconds (idle CPU ~46% -> a few %).
            wait = deadline - now - (spin if server.clients else 0.0)
            if wait > 0:
                server.poll(wait)
                continue
            while clock() < deadline:
                pass
            start = clock()
            q, v = twin.q, twin.v
            if script is not None:
                script.write_count = server.write_counts[CONTROL_OWNER_FIELD]
                if script.running and server.owners.get(CONTROL_OWNER_FIELD) != script.owner:
                    script.stop_program("the control client's RTDE connection closed", q, v)
                twin.step(tick, script.step(tick * period, q, v))
            else:
                twin.step(tick, zero)
            tick += 1
            target = script.target if script is not None else None
            outputs.update(tick * period, q, v, np.asarray(twin.tau_applied), target)
            server.publish()
            done = clock()
            i = (tick - 1) % n_keep
            late[i] = start - deadline
            work[i] = done - start
            deadline += period
            if done - deadline > RESYNC_S:
                stats.resyncs += 1
                deadline = done + period
            server.poll(0.0)
    finally:
        n = min(tick, n_keep)
        stats.steps = tick
        stats.elapsed = clock() - t0
        if n:
            lt, wk = late[:n], work[:n]
            stats.lateness_p50, stats.lateness_p99 = map(float, np.percentile(lt, [50, 99]))
            stats.lateness_max = float(lt.max())
            stats.work_p50, stats.work_p99 = map(float, np.percentile(wk, [50, 99]))
            stats.work_max = float(wk.max())

"""``twin.serve`` behind the robot's control ports, driven by the real ur_rtde 1.6.5
``RTDEControlInterface`` (unmodified): the dashboard (29999), the script port (30003) and
RTDE (30004), all fixed in ur_rtde, so serve runs in a subprocess on 127.0.0.1 (ur_rtde's
constructors hold the GIL while they connect) and these tests skip if a port is taken.
"""

from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest

from tests.conftest import skip_unless_free, start_serve

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")
dashboard_client = pytest.importorskip("dashboard_client")

PORTS = (29999, 30003, 30004)
Q0 = [0.3, -1.2, 1.4, -1.5, -1.5, 0.2]


@pytest.fixture(scope="module")
def server():
    skip_unless_free(*PORTS)
    code = f"from twin.serve import serve; serve(q0={Q0!r}, duration=120)"
    proc = start_serve(["-c", code], "dashboard :29999, script :30003")
    yield proc
    proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 0, err
    # what the twin said on its side
    assert "control program stopped: stopScript" in out
    assert "PROTECTIVE STOP" in out
    assert "moveL) is not emulated by the twin" in out
    assert "RTDE watchdog" in out


@pytest.fixture(scope="module")
def clients(server):
    c = rtde_control.RTDEControlInterface("127.0.0.1")
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    yield c, r
    r.disconnect()
    c.disconnect()


def _offline(tau, n):
    """(q, v) after each of n 2 ms steps of the same plant under a constant torque."""
    from twin.model import Ur10eDescription
    from twin.plants.factory import make_plant

    plant = make_plant("pinocchio", Ur10eDescription().build(), np.array(Q0))
    plant.setup(0)
    plant.inputs["tau"][:] = tau
    qs, vs = [], []
    for k in range(n):
        plant.step(k * 2_000_000, 2_000_000)
        qs.append(plant.outputs["q"].copy())
        vs.append(plant.outputs["v"].copy())
    return np.array(qs), np.array(vs)


def _restart(c) -> bool:
    """Upload the control script again; like a robot, the twin starts it a moment later
    (``reuploadScript`` does not wait for it)."""
    if not c.reuploadScript():
        return False
    deadline = time.monotonic() + 2.0
    while not c.isProgramRunning() and time.monotonic() < deadline:
        time.sleep(0.005)
    return c.isProgramRunning()


def test_direct_torque_moves_the_twin(clients):
    c, r = clients
    assert c.isConnected() and c.isProgramRunning()
    np.testing.assert_allclose(r.getActualQ(), Q0, atol=1e-9, rtol=0)
    tau = [0.0, 0.0, 0.0, 0.0, 0.25, 0.0]
    w0 = time.monotonic()
    for _ in range(250):
        t = c.initPeriod()
        assert c.directTorque(tau)
        c.waitPeriod(t)
    wall = time.monotonic() - w0
    q, v = np.array(r.getActualQ()), np.array(r.getActualQd())
    c.stopJ(20.0)  # the register keeps the last command: the torque acts until the stop
    assert c.isProgramRunning()
    time.sleep(0.2)  # the hold settles (its PD rings for ~0.1 s after the deceleration)
    np.testing.assert_allclose(r.getActualQd(), np.zeros(6), atol=0.02)
    # 0.25 N m on the wrist (no friction in the default twin): ~2.2 rad/s^2 for ~0.5 s,
    # within its 3.14 rad/s speed limit
    assert 0.1 < q[4] - Q0[4] < 0.6
    # the same torques offline on the same plant: the step count that matches joint 5's
    # speed is the loop's length, and there every joint agrees
    qs, vs = _offline(tau, 400)
    n = int(np.argmin(np.abs(vs[:, 4] - v[4])))
    assert abs((n + 1) * 0.002 - wall) < 0.1
    np.testing.assert_allclose(q, qs[n], atol=0.03, rtol=0)
    np.testing.assert_allclose(v, vs[n], atol=0.03, rtol=0)


def test_move_j_and_unsupported_commands(clients):
    c, r = clients
    if not c.isProgramRunning():
        assert _restart(c)
    target = (np.array(r.getActualQ()) + np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.1])).tolist()
    t0 = time.monotonic()
    assert c.moveJ(target, 1.0, 4.0)
    took = time.monotonic() - t0
    assert 0.2 < took < 1.5  # 0.1 rad at 1 rad/s, 4 rad/s^2
    np.testing.assert_allclose(r.getActualQ(), target, atol=2e-3, rtol=0)
    # moveL is not emulated: the twin stops the program, and the client sees it fail
    assert not c.moveL(r.getActualTCPPose(), 0.1, 0.5)
    assert not c.isProgramRunning()
    assert _restart(c)


def test_stop_script(clients):
    c, r = clients
    if not c.isProgramRunning():
        assert _restart(c)
    c.stopScript()
    assert not c.isProgramRunning()
    assert r.getRuntimeState() == 1
    assert _restart(c)


def test_speed_stop_and_watchdog(clients, server):
    c, r = clients
    if not c.isProgramRunning():
        assert _restart(c)
    for _ in range(100):
        t = c.initPeriod()
        assert c.directTorque([0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
        c.waitPeriod(t)
    assert abs(r.getActualQd()[5]) > 0.5
    c.speedStop(10.0)
    np.testing.assert_allclose(r.getActualQd(), np.zeros(6), atol=0.02)
    assert c.isProgramRunning()
    # a watchdog at 20 Hz that is kicked, then not: the program stops
    assert c.setWatchdog(20.0)
    for _ in range(10):
        c.kickWatchdog()
        time.sleep(0.02)
    assert c.isProgramRunning()
    time.sleep(0.2)
    assert not c.isProgramRunning()
    assert not c.directTorque([0.0] * 6)  # clears the command register
    assert _restart(c)


def _unlock(r) -> None:
    d = dashboard_client.DashboardClient("127.0.0.1")
    d.connect()
    try:
        d.unlockProtectiveStop()
        time.sleep(0.05)
        assert not r.isProtectiveStopped()
    finally:
        d.disconnect()


def test_a_joint_over_its_speed_limit_is_a_protective_stop(clients):
    """As the UR safety system does: 1 N m on the light wrist passes 180 deg/s in ~0.35 s."""
    c, r = clients
    if not c.isProgramRunning():
        assert _restart(c)
    for _ in range(400):
        t = c.initPeriod()
        if not c.directTorque([0.0, 0.0, 0.0, 0.0, 1.0, 0.0]):
            break
        c.waitPeriod(t)
    deadline = time.monotonic() + 1.0
    while not r.isProtectiveStopped() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert r.isProtectiveStopped() and not c.isProgramRunning()
    deadline = time.monotonic() + 3.0  # it decelerates, then holds
    while np.abs(r.getActualQd()).max() > 0.01 and time.monotonic() < deadline:
        time.sleep(0.02)
    np.testing.assert_allclose(r.getActualQd(), np.zeros(6), atol=0.02)
    _unlock(r)
    assert not c.directTorque([0.0] * 6)  # clears the command register (see below)
    assert _restart(c)


def test_torque_beyond_the_limit_is_a_protective_stop(clients):
    c, r = clients
    if not c.isProgramRunning():
        assert _restart(c)
    assert not r.isProtectiveStopped()
    t = c.initPeriod()
    c.directTorque([0.0, 0.0, 0.0, 0.0, 0.0, 80.0])  # the wrist's limit: 54 N m
    c.waitPeriod(t)
    deadline = time.monotonic() + 1.0
    while not r.isProtectiveStopped() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert r.isProtectiveStopped()
    assert r.getSafetyMode() == 3
    assert not c.isProgramRunning()
    time.sleep(0.5)
    np.testing.assert_allclose(r.getActualQd(), np.zeros(6), atol=0.02)
    d = dashboard_client.DashboardClient("127.0.0.1")
    d.connect()
    try:
        assert "PROTECTIVE_STOP" in d.safetystatus()
        d.unlockProtectiveStop()
        time.sleep(0.05)
        assert not r.isProtectiveStopped()
        assert "NORMAL" in d.safetystatus()
    finally:
        d.disconnect()
    # the command register still holds the 80 N m (a robot's script would trip again on
    # it); a command while no program runs makes the client clear it
    assert not c.directTorque([0.0] * 6)
    assert _restart(c)


def test_control_script_offline_friction_and_version():
    """No sockets: the emulation itself, on a plant with friction."""
    import io

    from twin.friction import FrictionParams
    from twin.model import Ur10eDescription
    from twin.plants.factory import make_plant
    from twin.rtde.control import ControlScript
    from twin.serve import TwinOutputs

    robot = Ur10eDescription().build()
    fp = FrictionParams()

    def run(direct_torque_in_script: bool):
        plant = make_plant("pinocchio", robot, np.array(Q0), friction=fp)
        s = TwinOutputs(robot, (0.0,) * 6).values
        out = io.StringIO()
        cs = ControlScript(robot, s, plant, fp, out=out)
        plant.setup(0)
        cs.start_program(direct_torque=direct_torque_in_script)
        assert s["runtime_state"] == 2 and s["output_int_register_0"] == 1
        s["input_int_register_0"] = 66
        for i, x in enumerate([0, 0, 0, 0, 5.0, 0] + [0.9] * 12):
            s[f"input_double_register_{i}"] = x
        q, v = plant.outputs["q"], plant.outputs["v"]
        for k in range(500):
            plant.inputs["tau"][:] = cs.step(k * 0.002, q, v)
            plant.step(k * 2_000_000, 2_000_000)
        return v.copy(), out.getvalue()

    v, _ = run(True)
    # the 1.6.5 script passes zero scales: the full friction acts, v -> (5 - 2) / 1.5
    assert v[4] == pytest.approx(2.0, abs=0.01)
    v, said = run(False)
    np.testing.assert_allclose(v, np.zeros(6), atol=1e-12)
    assert "direct-torque branch is empty" in said


def test_a_second_control_client_is_refused_as_by_the_robot(clients):
    """The registers are the first client's (IN_USE): ur_rtde's own error for a robot
    whose registers are taken, and the first client goes on."""
    c, _ = clients
    if not c.isProgramRunning():
        assert _restart(c)
    with pytest.raises(RuntimeError, match="RTDE input registers are already in use"):
        rtde_control.RTDEControlInterface("127.0.0.1")
    assert c.isConnected() and c.isProgramRunning() and c.directTorque([0.0] * 6)

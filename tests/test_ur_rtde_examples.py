"""ur_rtde's own example programs (examples/py and examples/cpp of its repository, 1.6.5),
their calls made in these tests' words through the installed, unmodified ur_rtde against
`serve`, each asserting what its example is for. The examples each test here are the ones
no other test makes: record_data (test_rtde_server), servoj / speedj, io, jog,
movel_path_with_blend / movej_path_with_blend, move_path_async and robotiq_gripper
(test_rtde_control) are made there. The twin's clock judges the motion;
the client's pacing (wall time, ur_rtde's own threads) only feeds it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from twin_support import at_rest, program_stops, serve_robot, unlock, until

pytestmark = pytest.mark.robot_ports

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")

Q0 = [0.3, -1.2, 1.4, -1.5, -1.5, 0.2]
HOME_Q = [-1.54, -1.83, -2.28, -0.59, 1.60, 0.023]  # forcemode and contact detection's
SAID: list[str] = []


@pytest.fixture(scope="module")
def server():
    yield from serve_robot(Q0, SAID, duration=300)


@pytest.fixture()
def program(server):
    """An example's two connections, made as it makes them; its ``stopScript`` at the end
    (each example ends so), then both released."""
    c = rtde_control.RTDEControlInterface("127.0.0.1")
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    yield c, r
    c.stopScript()
    c.disconnect()
    r.disconnect()


def _twin_wait(r, seconds: float) -> None:
    """Wait ``seconds`` of the twin's time (the examples' sleeps, on the twin's clock)."""
    t0 = r.getTimestamp()
    until(lambda: r.getTimestamp() - t0 >= seconds, 10 * seconds + 2)
    assert r.getTimestamp() - t0 >= seconds, "the twin's clock did not get there"


def test_move_async_starts_stops_and_returns(program):
    """move_async_example: an asynchronous moveJ of the base by 0.2 rad stopped after
    0.2 s (stopJ 0.5), an asynchronous moveL 0.1 m up stopped after 0.2 s (stopL 0.5), a
    moveJ back. Each async call returns while the arm moves; each stop brings it to rest
    short of the target (stopL near the line); the last moveJ lands on the start."""
    c, r = program
    at_rest(r)
    init_q = np.array(r.getActualQ())
    new_q = init_q.copy()
    new_q[0] += 0.20
    assert c.moveJ(new_q.tolist(), 1.05, 1.4, True)
    until(lambda: c.getAsyncOperationProgress() >= 0, 1.0)
    assert c.getAsyncOperationProgressEx().isAsyncOperationRunning()
    _twin_wait(r, 0.2)
    c.stopJ(0.5)  # (void in ur_rtde's Python binding, as stopL)
    at_rest(r)
    moved = np.array(r.getActualQ()) - init_q
    # 0.2 s at 1.4 rad/s^2, then 0.28 rad/s braked at 0.5: 0.106 rad, short of 0.2
    assert 0.02 < moved[0] < 0.19 and np.abs(moved[1:]).max() < 1e-5
    assert not c.getAsyncOperationProgressEx().isAsyncOperationRunning()

    start = np.array(r.getActualTCPPose())
    target = start.copy()
    target[2] += 0.10
    assert c.moveL(target.tolist(), 0.25, 0.5, True)
    _twin_wait(r, 0.2)
    c.stopL(0.5)
    at_rest(r)
    end = np.array(r.getActualTCPPose())
    assert 0.002 < end[2] - start[2] < 0.09
    # near the line: ur_rtde's synchronous stopL runs its script's stopj (joint space)
    np.testing.assert_allclose(end[[0, 1, 3, 4, 5]], start[[0, 1, 3, 4, 5]], atol=1e-3)

    assert c.moveJ(init_q.tolist())  # done when its trapezoid ends; the arm settles on it
    at_rest(r)
    np.testing.assert_allclose(r.getActualQ(), init_q, atol=1e-7)


def test_realtime_control_servos_the_tcp_round_a_circle(program):
    """realtime_control_example: moveL to a 75 mm circle's start (centred on the TCP),
    then servoL at 500 Hz round the circle at 1 Hz (lookahead 0.1 s, gain 600). The TCP
    goes round the circle's centre in the plane, a little inside it (servo's lookahead
    smooths the target: a first-order lag of 0.1 s shrinks a 1 Hz circle to 0.85 of its
    radius), its orientation held."""
    c, r = program
    at_rest(r)
    centre = np.array(r.getActualTCPPose())

    def on_circle(t: float) -> list[float]:
        p = centre.copy()
        p[0] += 0.075 * math.cos(2 * math.pi * t)
        p[1] += 0.075 * math.sin(2 * math.pi * t)
        return p.tolist()

    assert c.moveL(on_circle(0.0), 0.5, 0.5)
    seen = []
    t0 = r.getTimestamp()
    while (t := r.getTimestamp() - t0) < 1.5:  # the circle on the twin's clock
        t_start = c.initPeriod()
        assert c.servoL(on_circle(t), 0.5, 0.5, 0.002, 0.1, 600)
        c.waitPeriod(t_start)
        seen.append((t, r.getActualTCPPose()))
    assert c.servoStop()
    p = np.array([pose for t, pose in seen if t > 0.5])  # after the first half turn
    radius = np.hypot(p[:, 0] - centre[0], p[:, 1] - centre[1])
    assert radius.min() > 0.060 and radius.max() < 0.070
    assert np.abs(p[:, 2] - centre[2]).max() < 2e-3
    np.testing.assert_allclose(p[:, 3:], np.tile(centre[3:], (len(p), 1)), atol=1e-3)
    turned = np.unwrap(np.arctan2(p[:, 1] - centre[1], p[:, 0] - centre[0]))
    assert turned[-1] - turned[0] > math.pi  # went on round


def test_servo_c_rests_on_its_pose_and_the_next_call_waits_as_on_the_robot(program):
    """servoC to a pose 0.1 m across: the TCP rests on it. ur_rtde 1.6.5 sends servoC as a
    realtime command (it does not wait, nor clear the command register) but its script
    runs it as a regular one (signalling done): the next call waits for the script's
    ready for ur_rtde's 3 s and fails, on a robot as on the twin; the one after works."""
    c, r = program
    at_rest(r)
    goal = np.array(r.getActualTCPPose())
    goal[1] += 0.1
    assert c.servoC(goal.tolist(), 0.25, 1.2, 0.0)
    _twin_wait(r, 1.2)
    np.testing.assert_allclose(r.getActualTCPPose(), goal, atol=1e-6)
    assert not c.servoStop()  # waited for the script's ready, then cleared the register
    assert c.servoStop()


def test_contact_detection_in_free_air_finds_none_and_the_move_ends(program):
    """contact_detection_example (C++): moveJ home, an asynchronous moveL 0.2 m down at
    0.05 m/s, startContactDetection, readContactDetection until a contact or the move's
    end. In free air: no contact while it runs, the move ends 0.2 m lower, "No contact
    detected", stopContactDetection (False: none) and stopL."""
    c, r = program
    assert c.moveJ(HOME_Q)
    start = np.array(r.getActualTCPPose())
    target = start.copy()
    target[2] -= 0.20
    assert c.moveL(target.tolist(), 0.05, 0.5, True)
    assert c.startContactDetection()
    reads = 0
    while True:
        contact = c.readContactDetection()
        assert not contact
        reads += 1
        if not c.getAsyncOperationProgressEx().isAsyncOperationRunning():
            break
        _twin_wait(r, 0.5)
    assert reads >= 6  # 4.1 s of moveL read every 0.5 s
    # the move's end comes on the control client's stream; the receive client's may be
    # some samples behind it on a busy machine, the arm still braking its last microns
    at_rest(r)
    np.testing.assert_allclose(r.getActualTCPPose(), target, atol=1e-5)
    assert not c.stopContactDetection()
    c.stopL()
    assert c.isProgramRunning()


def test_force_mode_in_free_air_pushes_until_the_safety_system_stops_it(program):
    """forcemode_example: from home, forceMode with 10 N down along z (compliant in z, 1.5
    m/s allowed) every period. Meant against a surface; in free air nothing pushes back,
    so the TCP goes straight down, faster and faster towards the allowed speed, until a
    joint passes its speed limit and the safety system stops the arm (protective stop):
    forceMode then fails at once, as on a robot, and the example's loop goes on calling
    it in vain (no hang)."""
    SAID.append("PROTECTIVE STOP: joint")
    c, r = program
    assert c.moveJ(HOME_Q)
    start = np.array(r.getActualTCPPose())
    frame, selection = [0.0] * 6, [0, 0, 1, 0, 0, 0]
    down, limits = [0.0, 0.0, -10.0, 0.0, 0.0, 0.0], [2.0, 2.0, 1.5, 1.0, 1.0, 1.0]
    seen, refused = [], 0
    t0 = r.getTimestamp()
    while r.getTimestamp() - t0 < 4.0 and refused < 100:  # the twin's 4 s at most
        t_start = c.initPeriod()
        if not c.forceMode(frame, selection, down, 2, limits):
            refused += 1
        elif not refused:
            seen.append(r.getActualTCPPose())
        c.waitPeriod(t_start)
    assert refused > 0 and r.isProtectiveStopped() and r.getSafetyMode() == 3
    assert program_stops(c)
    p = np.array(seen)
    assert p[-1, 2] < start[2] - 0.2  # went down
    np.testing.assert_allclose(p[:, :2], np.tile(start[:2], (len(p), 1)), atol=2e-3)
    unlock(r)


def test_move_until_contact_in_free_air_goes_on_until_a_limit_stops_it(program):
    """move_until_contact: moveUntilContact at 0.1 m/s down, which returns at a contact.
    In free air none comes: the TCP goes straight down until the arm, stretched out, has
    a joint over its speed limit (a protective stop) and the call returns False, as a
    robot's would. (Started 0.1 m above where that happens from home, about 1 m below
    it, so that the test takes seconds, not the 12 s from home.)"""
    SAID.append("PROTECTIVE STOP: joint elbow")
    c, r = program
    assert c.moveJ(HOME_Q)
    low = np.array(r.getActualTCPPose())
    low[2] -= 0.90
    q_low = c.getInverseKinematics(low.tolist(), HOME_Q)
    assert len(q_low) == 6 and c.moveJ(q_low)
    start = np.array(r.getActualTCPPose())
    t0 = r.getTimestamp()
    assert not c.moveUntilContact([0.0, 0.0, -0.1, 0.0, 0.0, 0.0])
    assert r.isProtectiveStopped() and r.getTimestamp() - t0 < 5.0
    end = np.array(r.getActualTCPPose())
    assert end[2] < start[2] - 0.05
    np.testing.assert_allclose(end[:2], start[:2], atol=1e-4)
    unlock(r)

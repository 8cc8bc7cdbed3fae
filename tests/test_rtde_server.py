"""``twin.serve`` behind the robot's RTDE port, read by the real ur_rtde 1.6.5.

ur_rtde's RTDEReceiveInterface always connects to port 30004 (its constructor has no
port), and its constructor holds the GIL while it negotiates, so the server runs in a
subprocess on 127.0.0.1:30004; these tests skip when that port is taken.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import time

import numpy as np
import pinocchio as pin
import pytest

rtde_receive = pytest.importorskip("rtde_receive")

from rtde_raw import Raw, negotiate_v2  # noqa: E402
from twin_support import skip_unless_free, start_serve  # noqa: E402

from twin_cosim.twin.model import Ur10eDescription  # noqa: E402
from twin_cosim.twin.rtde import protocol as p  # noqa: E402

pytestmark = pytest.mark.robot_ports

PORT = 30004
Q0 = [0.3, -1.2, 1.4, -1.5, -1.5, 0.2]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    skip_unless_free(PORT)
    stats = tmp_path_factory.mktemp("serve") / "stats.json"
    code = (
        "from twin_cosim.twin.serve import serve; "
        f"serve(q0={Q0!r}, duration=120, stats_file={str(stats)!r})"
    )
    proc = start_serve(["-c", code], "RTDE on 127.0.0.1:30004")
    yield proc, stats
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 0, proc.stderr.read()
    s = json.loads(stats.read_text())
    assert s["steps"] > 0 and s["clients_accepted"] >= 4


def _fk(q):
    robot = Ur10eDescription().build()
    m = robot.tool_pose(np.array(q))
    return np.concatenate([m.translation, pin.log3(m.rotation)])


def test_ur_rtde_reads_the_twin(server):
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    try:
        assert r.isConnected()
        np.testing.assert_allclose(r.getActualQ(), Q0, atol=1e-9, rtol=0)
        np.testing.assert_allclose(r.getTargetQ(), Q0, atol=1e-9, rtol=0)
        np.testing.assert_allclose(r.getActualQd(), np.zeros(6), atol=1e-9)
        np.testing.assert_allclose(r.getActualTCPPose(), _fk(Q0), atol=1e-9, rtol=0)
        assert r.getRobotMode() == 7 and r.getSafetyMode() == 1
        assert r.getSpeedScaling() == 1.0
        w0, t0 = time.monotonic(), r.getTimestamp()
        time.sleep(0.5)
        w1, t1 = time.monotonic(), r.getTimestamp()
        assert t1 - t0 == pytest.approx(w1 - w0, abs=0.03)
    finally:
        r.disconnect()


def test_file_recording_reads_back_at_500_hz(server, tmp_path):
    from twin_cosim.validation.logs import read_log

    path = tmp_path / "rec.csv"
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    try:
        r.startFileRecording(str(path))
        time.sleep(1.0)
        r.stopFileRecording()
    finally:
        r.disconnect()
    log = read_log(path)
    # ur_rtde's recorder samples the state on its own 500 Hz timer, not per package: one
    # row a 2 ms cycle of the twin's clock, some of them one package twice (read_log drops
    # those). Its timer waits a period after each row: a busy machine makes fewer rows.
    cycles = (log.t[-1] - log.t[0]) / 0.002
    assert cycles > 400  # the recording covered most of the second
    assert 0.6 * cycles <= len(log) + log.duplicates_dropped <= 1.2 * cycles + 2
    # distinct packages: ur_rtde's receive thread, starved, leaves the recorder the same
    # one again (measured: 173 of 496 cycles beside three busy processes on two cores)
    assert len(log) >= 0.25 * cycles
    ticks = log.t / 0.002  # the twin's packages, in order, each on its 2 ms cycle
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)
    assert np.all(np.diff(ticks) > 0.5)
    np.testing.assert_allclose(log.get("actual_q")[-1], Q0, atol=1e-6)


def test_recipes_are_answered_as_the_robot_does(server):
    a, b = Raw(), Raw()
    try:
        negotiate_v2(a)
        a.send(p.GET_URCONTROL_VERSION)
        major, minor, _, _ = struct.unpack(">IIII", a.recv(p.GET_URCONTROL_VERSION)[1])
        assert (major, minor) >= (5, 23)
        a.send(p.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 125.0) + b"actual_q,no_such")
        answer = a.recv(p.CONTROL_PACKAGE_SETUP_OUTPUTS)[1]
        assert answer[0] == 0 and answer[1:] == b"VECTOR6D,NOT_FOUND"
        # an unknown package type: an error message, and the client is still served
        a.send(ord("Z"), b"xyz")
        _, msg = a.recv(p.TEXT_MESSAGE)
        assert p.parse_text_message(msg)[2] == p.ERROR_MESSAGE
        # input fields: one client holds a register, another gets IN_USE
        a.send(p.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_40")
        ida = a.recv(p.CONTROL_PACKAGE_SETUP_INPUTS)[1]
        assert ida[0] != 0 and ida[1:] == b"INT32"
        negotiate_v2(b)
        b.send(p.CONTROL_PACKAGE_SETUP_INPUTS, b"input_int_register_40,bogus")
        assert b.recv(p.CONTROL_PACKAGE_SETUP_INPUTS)[1] == b"\x00IN_USE,NOT_FOUND"
        # a good output recipe at 125 Hz, with the register the other client writes
        names = b"timestamp,actual_q,input_int_register_40"
        a.send(p.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 125.0) + names)
        answer = a.recv(p.CONTROL_PACKAGE_SETUP_OUTPUTS)[1]
        assert answer[0] != 0 and answer[1:] == b"DOUBLE,VECTOR6D,INT32"
        recipe = p.Recipe(answer[0], names.decode().split(","), answer[1:].decode().split(","))
        a.send(p.CONTROL_PACKAGE_START)
        assert a.recv(p.CONTROL_PACKAGE_START)[1] == b"\x01"
        a.send(p.DATA_PACKAGE, struct.pack(">Bi", ida[0], -7))
        rows = [recipe.unpack(a.recv(p.DATA_PACKAGE)[1]) for _ in range(30)]
        ts = np.array([r["timestamp"] for r in rows])
        assert np.diff(ts) == pytest.approx(0.008, abs=1e-9)
        np.testing.assert_allclose(rows[-1]["actual_q"], Q0, atol=1e-9, rtol=0)
        assert rows[-1]["input_int_register_40"] == -7
        a.send(p.CONTROL_PACKAGE_PAUSE)
        assert a.recv(p.CONTROL_PACKAGE_PAUSE)[1] == b"\x01"
    finally:
        a.close()
        b.close()


def test_bad_clients_do_not_stop_the_server(server):
    # a size below the header's (dropped), random bytes, a client gone mid-package
    for junk in (b"\x00\x01\x00garbage", os.urandom(4000), b"\x01\x00O\x00\x00"):
        c = socket.create_connection(("127.0.0.1", PORT), timeout=5)
        c.sendall(junk)
        c.close()
    time.sleep(0.1)
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    try:
        np.testing.assert_allclose(r.getActualQ(), Q0, atol=1e-9, rtol=0)
    finally:
        r.disconnect()


def test_input_recipe_ids_count_from_one(server):
    # ur_rtde's RTDEControlInterface sets up its output recipe first, then sends its
    # commands with input recipe ids 1, 2, ... that it never reads from the answers
    c = Raw()
    try:
        negotiate_v2(c)
        c.send(p.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 125.0) + b"timestamp")
        assert c.recv(p.CONTROL_PACKAGE_SETUP_OUTPUTS)[1][0] == 1
        ids = []
        for names in (b"input_int_register_41", b"input_int_register_41,input_double_register_41"):
            c.send(p.CONTROL_PACKAGE_SETUP_INPUTS, names)
            ids.append(c.recv(p.CONTROL_PACKAGE_SETUP_INPUTS)[1][0])
        assert ids == [1, 2]
    finally:
        c.close()

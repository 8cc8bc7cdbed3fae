import signal

import numpy as np
import pytest

# A shell without job control starts background commands (`make test &`) with SIGINT
# ignored, and Python then never raises KeyboardInterrupt: the Ctrl-C tests would see a
# run go on. Handled here, the children the tests start get the default back at exec.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from twin.model import Ur10eDescription

# The tool-down start pose of the default hexagon (IK of its first vertex).
Q_START = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])


@pytest.fixture(scope="session")
def robot():
    return Ur10eDescription().build()


@pytest.fixture(scope="session")
def fmu_path(tmp_path_factory):
    """The product FMU, built once per session from the sources."""
    from twin.fmu_build import build_fmu

    return build_fmu(tmp_path_factory.mktemp("fmu") / "ur10e.fmu")


def skip_unless_free(*ports: int) -> None:
    """Skip the test when a port on 127.0.0.1 is taken (the RTDE twin's tests bind the
    robot's own ports: ur_rtde knows no others)."""
    import socket

    for port in ports:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                pytest.skip(f"port {port} on 127.0.0.1 is taken")


def start_serve(argv: list[str], expect: str, timeout: float = 20.0):
    """`serve` in a subprocess (ur_rtde's constructors hold the GIL while they connect:
    a server thread in the test's process would deadlock), returned once its first line
    holds ``expect``; the test fails with what it printed otherwise."""
    import select
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.Popen(
        [sys.executable, *argv], cwd=Path(__file__).resolve().parents[1],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else ""
    if expect not in line:
        proc.kill()
        pytest.fail(f"serve did not start: {line!r} {proc.stderr.read()!r}")
    return proc

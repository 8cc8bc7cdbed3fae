"""The RTDE output stream of ``twin-cosim serve`` at 500 Hz, and what serving costs.

For each of ``--rounds`` rounds: start ``twin.serve.serve`` in a subprocess on
127.0.0.1:30004 (ur_rtde's receive interface knows no other port), measure its CPU
while no client is connected, then while ur_rtde's ``RTDEReceiveInterface`` (500 Hz)
streams, polling ``getTimestamp()`` every ~0.2 ms: the differences of the timestamps
it sees (2 ms when no package is missed) and the wall-clock intervals between their
arrivals (resolution: the poll). Then a raw socket client (a 500 Hz recipe of
``timestamp,actual_q``, blocking reads) measures the arrival intervals exactly. The
serve loop's own lateness and step + publish time come from its stats file. Last, the
round trip of a command: ``directTorque`` from ur_rtde's control interface until its
receive interface shows the joint moving (20 trials from rest). Prints the median over
rounds of each number.

    .venv/bin/python bench/bench_rtde.py [--rounds 3] [--seconds 3] [--spin 0.001]
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


from _entry import run  # noqa: E402

from twin_cosim.twin.rtde import protocol as p  # noqa: E402


def start_server(stats: Path, spin: float) -> subprocess.Popen:
    code = (
        f"from twin_cosim.twin.serve import serve; serve(stats_file={str(stats)!r}, spin={spin!r})"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    ready, _, _ = select.select([proc.stdout], [], [], 20.0)
    line = proc.stdout.readline() if ready else ""
    if "RTDE on" not in line:
        proc.kill()
        raise SystemExit(f"serve did not start: {line!r}")
    return proc


def cpu_over(proc: psutil.Process, seconds: float, work=None) -> tuple[float, object]:
    """CPU share of one core used by ``proc`` while ``work(seconds)`` runs (or sleeps)."""
    c0, w0 = proc.cpu_times(), time.monotonic()
    result = work(seconds) if work is not None else time.sleep(seconds)
    c1, w1 = proc.cpu_times(), time.monotonic()
    used = (c1.user - c0.user) + (c1.system - c0.system)
    return used / (w1 - w0), result


def ur_rtde_stream(seconds: float) -> tuple[np.ndarray, np.ndarray]:
    import rtde_receive

    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    try:
        stamps, arrivals = [], []
        last = r.getTimestamp()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t = r.getTimestamp()
            if t != last:
                stamps.append(t)
                arrivals.append(time.monotonic())
                last = t
            time.sleep(0.0002)
    finally:
        r.disconnect()
    return np.diff(stamps), np.diff(arrivals)


def raw_stream(seconds: float) -> np.ndarray:
    s = socket.create_connection(("127.0.0.1", 30004), timeout=5)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf = bytearray()

    def recv(command: int) -> bytes:
        while True:
            for c, payload in p.split_packages(buf):
                if c == command:
                    return payload
            buf.extend(s.recv(65536))

    try:
        s.sendall(p.package(p.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)))
        recv(p.REQUEST_PROTOCOL_VERSION)
        names = b"timestamp,actual_q"
        s.sendall(p.package(p.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", 500.0) + names))
        recv(p.CONTROL_PACKAGE_SETUP_OUTPUTS)
        s.sendall(p.package(p.CONTROL_PACKAGE_START))
        recv(p.CONTROL_PACKAGE_START)
        arrivals = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            data = s.recv(65536)
            if not data:
                break
            now = time.monotonic()
            buf.extend(data)
            for c, _ in p.split_packages(buf):
                if c == p.DATA_PACKAGE:
                    arrivals.append(now)
    finally:
        s.close()
    return np.diff(arrivals)


def pct(x: np.ndarray) -> tuple[float, float, float]:
    return float(np.percentile(x, 50)), float(np.percentile(x, 99)), float(x.max())


def torque_round_trip(trials: int = 20) -> np.ndarray:
    """Seconds from a ``directTorque`` call (2 N m on the wrist_3, held still before)
    until ur_rtde's receive interface shows its speed changed by 5e-3 rad/s (a 2 ms step
    of that torque changes it by ~0.04), per trial."""
    import rtde_control
    import rtde_receive

    c = rtde_control.RTDEControlInterface("127.0.0.1")
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0)
    out = []
    try:
        for _ in range(trials):
            c.stopJ(20.0)  # at rest, held
            time.sleep(0.3)
            before = r.getActualQd()[5]
            t0 = time.monotonic()
            c.directTorque([0.0, 0.0, 0.0, 0.0, 0.0, 2.0])
            while abs(r.getActualQd()[5] - before) < 5e-3 and time.monotonic() - t0 < 0.5:
                pass
            out.append(time.monotonic() - t0)
        c.stopJ(20.0)
        c.stopScript()
    finally:
        r.disconnect()
        c.disconnect()
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument(
        "--spin", type=float, default=0.001, help="serve's spin before each deadline [s]"
    )
    a = ap.parse_args()
    rows: dict[str, list] = {}

    def add(name: str, values) -> None:
        rows.setdefault(name, []).append(values)

    for _ in range(a.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            stats = Path(tmp) / "stats.json"
            proc = start_server(stats, a.spin)
            try:
                ps = psutil.Process(proc.pid)
                time.sleep(0.5)
                idle, _ = cpu_over(ps, a.seconds)
                busy, (dts, dwall) = cpu_over(ps, a.seconds, ur_rtde_stream)
                time.sleep(0.6)
                raw_cpu, raw = cpu_over(ps, a.seconds, raw_stream)
                trip = torque_round_trip()
            finally:
                proc.send_signal(signal.SIGTERM)
                proc.wait(10)
            s = json.loads(stats.read_text())
        add("serve CPU, idle [% of a core]", (100 * idle,))
        add("serve CPU, ur_rtde streaming [% of a core]", (100 * busy,))
        add("serve CPU, raw client streaming [% of a core]", (100 * raw_cpu,))
        add("ur_rtde: timestamp differences [ms] p50/p99/max", [1e3 * v for v in pct(dts)])
        add("ur_rtde: packages missed by the poll [%]", (100 * float(np.mean(dts > 0.003)),))
        add("ur_rtde: arrival intervals [ms] p50/p99/max", [1e3 * v for v in pct(dwall)])
        add("raw client: arrival intervals [ms] p50/p99/max", [1e3 * v for v in pct(raw)])
        add("directTorque to a moving joint [ms] p50/p99/max", [1e3 * v for v in pct(trip)])
        add(
            "serve loop: step lateness [ms] p50/p99/max",
            [1e3 * s[k] for k in ("lateness_p50", "lateness_p99", "lateness_max")],
        )
        add(
            "serve loop: step + publish [ms] p50/p99/max",
            [1e3 * s[k] for k in ("work_p50", "work_p99", "work_max")],
        )
        add("serve loop: resyncs", (s["resyncs"],))

    print(
        f"median of {a.rounds} rounds, {a.seconds:g} s each (pinocchio plant, spin "
        f"{1e3 * a.spin:g} ms)"
    )
    for name, values in rows.items():
        med = [statistics.median(col) for col in zip(*values, strict=True)]
        print(f"  {name:50s} " + " / ".join(f"{v:.3f}" for v in med))


if __name__ == "__main__":
    run(main)

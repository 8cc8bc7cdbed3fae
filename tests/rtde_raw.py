"""A hand-written RTDE client for the serve tests: what ur_rtde does not let a test send,
and a recorder that keeps every data package (ur_rtde's own recorder samples)."""

from __future__ import annotations

import socket
import struct
import threading

from twin_cosim.twin.rtde import protocol as p


class Raw:
    def __init__(self, port: int = 30004) -> None:
        self.s = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.buf = bytearray()

    def send(self, command: int, payload: bytes = b"") -> None:
        self.s.sendall(p.package(command, payload))

    def recv(self, command: int | None = None) -> tuple[int, bytes]:
        while True:
            got = p.split_packages(self.buf)
            if got:
                # keep the rest for the next call
                rest = b"".join(p.package(c, x) for c, x in got[1:])
                self.buf[:0] = rest
                if command is None or got[0][0] == command:
                    return got[0]
                continue
            data = self.s.recv(65536)
            if not data:
                raise ConnectionError("server closed")
            self.buf += data

    def close(self) -> None:
        self.s.close()


def negotiate_v2(c: Raw) -> None:
    c.send(p.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    assert c.recv(p.REQUEST_PROTOCOL_VERSION)[1] == b"\x01"


def output_recipe(c: Raw, names: list[str], frequency: float = 500.0) -> p.Recipe:
    """Set up and start an output recipe on a fresh client."""
    negotiate_v2(c)
    c.send(p.CONTROL_PACKAGE_SETUP_OUTPUTS, struct.pack(">d", frequency) + ",".join(names).encode())
    answer = c.recv(p.CONTROL_PACKAGE_SETUP_OUTPUTS)[1]
    assert answer[0] != 0, answer
    recipe = p.Recipe(answer[0], names, answer[1:].decode().split(","))
    c.send(p.CONTROL_PACKAGE_START)
    assert c.recv(p.CONTROL_PACKAGE_START)[1] == b"\x01"
    return recipe


class Recorder(threading.Thread):
    """Every data package of ``names`` at 500 Hz, in ``rows``, until ``stop()``."""

    def __init__(self, names: list[str], port: int = 30004) -> None:
        super().__init__(daemon=True)
        self.c = Raw(port)
        self.recipe = output_recipe(self.c, names)
        self.rows: list[dict] = []
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.is_set():
            try:
                self.rows.append(self.recipe.unpack(self.c.recv(p.DATA_PACKAGE)[1]))
            except (OSError, ConnectionError):
                return

    def stop(self) -> list[dict]:
        self._done.set()
        self.join(5)
        self.c.close()
        return self.rows

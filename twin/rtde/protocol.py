"""RTDE protocol version 2, the robot's side: package framing and recipes.

Every package is ``uint16 size`` (big-endian, the whole package including this
3-byte header), ``uint8 type``, then the payload. Types (ASCII letters):

=====  ==============================  ================================================
``V``  REQUEST_PROTOCOL_VERSION        in: uint16 version; out: uint8 accepted (1/0)
``v``  GET_URCONTROL_VERSION           out: uint32 major, minor, bugfix, build
``M``  TEXT_MESSAGE                    uint8 n, message, uint8 n, source, uint8 level
``O``  CONTROL_PACKAGE_SETUP_OUTPUTS   in: double frequency, "name,name,...";
                                       out: uint8 recipe id, "TYPE,TYPE,..."
``I``  CONTROL_PACKAGE_SETUP_INPUTS    in: "name,..."; out: uint8 recipe id, "TYPE,..."
``S``  CONTROL_PACKAGE_START           out: uint8 accepted
``P``  CONTROL_PACKAGE_PAUSE           out: uint8 accepted
``U``  DATA_PACKAGE                    uint8 recipe id, then the recipe's fields
=====  ==============================  ================================================

In a setup answer an unknown name's type is ``NOT_FOUND`` (an input field another
client writes: ``IN_USE``), and the recipe id is then 0: that recipe is refused.
(Read from Universal Robots' RTDE guide and their reference client,
UniversalRobots/RTDE_Python_Client_Library ``rtde/rtde.py`` / ``serialize.py``.)
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from twin_cosim.twin.rtde.fields import TYPE_FORMAT, VECTOR_SIZE

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")
COMMANDS = {
    REQUEST_PROTOCOL_VERSION,
    GET_URCONTROL_VERSION,
    TEXT_MESSAGE,
    DATA_PACKAGE,
    CONTROL_PACKAGE_SETUP_OUTPUTS,
    CONTROL_PACKAGE_SETUP_INPUTS,
    CONTROL_PACKAGE_START,
    CONTROL_PACKAGE_PAUSE,
}

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")
MAX_FREQUENCY = 500.0  # Hz: the e-Series controller's cycle
# The controller version this twin answers: an e-Series UR10e on PolyScope 5.26.0. ur_rtde
# 1.6.5 strips the lines of its control script tagged for a newer controller before it
# uploads it, and its direct_torque call is tagged 5.26: to a 5.23-5.25 controller it
# uploads a script whose direct-torque command does nothing (seen in the upload to this
# twin). Any major > 3 makes ur_rtde pick 500 Hz.
URCONTROL_VERSION = (5, 26, 0, 0)

# Text message levels (RTDE guide).
EXCEPTION_MESSAGE, ERROR_MESSAGE, WARNING_MESSAGE, INFO_MESSAGE = 0, 1, 2, 3


class ProtocolError(Exception):
    """A byte stream that cannot be RTDE (a size below the header's)."""


def package(command: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), command) + payload


def split_packages(buf: bytearray) -> list[tuple[int, bytes]]:
    """Take every whole package off the front of ``buf`` (in place)."""
    out = []
    pos = 0
    n = len(buf)
    while n - pos >= HEADER.size:
        size, command = HEADER.unpack_from(buf, pos)
        if size < HEADER.size:
            raise ProtocolError(f"package size {size} is below the header's 3 bytes")
        if n - pos < size:
            break
        out.append((command, bytes(buf[pos + HEADER.size : pos + size])))
        pos += size
    del buf[:pos]
    return out


def text_message(message: str, source: str = "twin-cosim", level: int = INFO_MESSAGE) -> bytes:
    """A TEXT_MESSAGE package (protocol 2 layout)."""
    m = message.encode()[:255]
    s = source.encode()[:255]
    return package(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


def parse_text_message(payload: bytes) -> tuple[str, str, int]:
    """(message, source, level) of a protocol-2 TEXT_MESSAGE; ValueError if malformed."""
    if not payload:
        raise ValueError("empty text message")
    n = payload[0]
    msg = payload[1 : 1 + n]
    rest = payload[1 + n :]
    if len(msg) != n or not rest:
        raise ValueError("truncated text message")
    k = rest[0]
    src = rest[1 : 1 + k]
    if len(src) != k or len(rest) != k + 2:
        raise ValueError("truncated text message")
    return msg.decode(errors="replace"), src.decode(errors="replace"), rest[-1]


def parse_names(data: bytes) -> list[str]:
    """Comma-separated field names; empty entries (ur_rtde sends a trailing comma) are
    dropped. UnicodeDecodeError for non-UTF-8 bytes."""
    return [n.strip() for n in data.decode("utf-8").split(",") if n.strip()]


@dataclass
class Recipe:
    """One recipe: its id, field names and types, and the struct that packs it."""

    id: int
    names: list[str]
    types: list[str]
    frequency: float = MAX_FREQUENCY
    struct: struct.Struct = field(init=False)
    _vector: list[bool] = field(init=False)

    def __post_init__(self) -> None:
        self.struct = struct.Struct(">B" + "".join(TYPE_FORMAT[t] for t in self.types))
        self._vector = [t in VECTOR_SIZE for t in self.types]

    def pack(self, values: dict) -> bytes:
        """A DATA_PACKAGE with ``values[name]`` for every field (vectors: sequences)."""
        args: list = [self.id]
        for name, is_vector in zip(self.names, self._vector, strict=True):
            v = values[name]
            if is_vector:
                args.extend(v)
            else:
                args.append(v)
        return package(DATA_PACKAGE, self.struct.pack(*args))

    def unpack(self, payload: bytes) -> dict:
        """The fields of a DATA_PACKAGE payload (after its recipe id byte)."""
        flat = self.struct.unpack(payload)
        out = {}
        i = 1
        for name, t in zip(self.names, self.types, strict=True):
            n = VECTOR_SIZE.get(t)
            if n is None:
                out[name] = flat[i]
                i += 1
            else:
                out[name] = tuple(flat[i : i + n])
                i += n
        return out


def setup_answer(recipe_id: int, types: list[str]) -> bytes:
    return bytes([recipe_id]) + ",".join(types).encode()

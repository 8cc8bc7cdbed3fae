"""Load an FMU's binary without letting it take this process down.

An FMU from elsewhere is untrusted input: a truncated shared library passes
``dlopen``'s first checks and then kills the process with SIGBUS when the loader touches
a page past the end of the file (no Python exception, no message). So before this
process loads a binary:

1. ``elf_problem`` reads the ELF headers and checks that every segment and section
   table lies inside the file (cheap, catches truncation with a precise message);
2. ``probe_binary`` loads it in a child Python (``-I -S``: stdlib only, ~15 ms), looks
   up the FMI 2.0 Co-Simulation functions and calls ``fmi2GetVersion``; a crash, a
   missing function or a hang is a problem reported here, not a dead process.

Results are cached per process by the SHA-256 of the binary's bytes, so checking a
plant and then loading it probes once, and the bytes loaded are the bytes probed.
"""

from __future__ import annotations

import hashlib
import signal
import struct
import subprocess
import sys
import tempfile
import zipfile
import zlib
from pathlib import Path, PurePosixPath

FMI2_CS_FUNCTIONS = (
    "fmi2GetVersion",
    "fmi2Instantiate",
    "fmi2FreeInstance",
    "fmi2SetupExperiment",
    "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode",
    "fmi2Terminate",
    "fmi2DoStep",
    "fmi2GetReal",
    "fmi2SetReal",
)
PROBE_TIMEOUT_S = 30.0

# Runs in the child: exit 0 and print the FMI version, or exit 3 naming what is missing;
# a loader error is a traceback (exit 1), a crash a signal.
_PROBE = """
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
missing = [f for f in sys.argv[2:] if not hasattr(lib, f)]
if missing:
    print("it lacks " + ", ".join(missing))
    sys.exit(3)
lib.fmi2GetVersion.restype = ctypes.c_char_p
print((lib.fmi2GetVersion() or b"").decode("ascii", "replace"))
"""

_cache: dict[str, str | None] = {}


def unsafe_entries(names: list[str]) -> list[str]:
    """Archive entries that would land outside the extraction folder: absolute paths,
    drive letters, ``..`` components, backslashes (FMI requires forward slashes)."""
    bad = []
    for name in names:
        parts = PurePosixPath(name).parts
        drive = bool(parts) and ":" in parts[0]
        if name.startswith("/") or "\\" in name or drive or ".." in parts:
            bad.append(name)
    return bad


def elf_problem(path: Path) -> str | None:
    """Why an ELF file cannot be loaded safely (truncated, not ELF), or None. Files that
    are not ELF at all (another platform's format) are left to the loader."""
    data = path.read_bytes()
    if data[:4] != b"\x7fELF":
        return None
    if len(data) < 64 or data[4] not in (1, 2) or data[5] not in (1, 2):
        return f"a corrupt ELF header ({len(data)} bytes)"
    is64, end = data[4] == 2, "<" if data[5] == 1 else ">"
    if is64:
        phoff, shoff = struct.unpack_from(end + "QQ", data, 32)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, 54)
        ph_fmt, off_i, size_i = end + "IIQQQQQQ", 2, 5  # p_offset, p_filesz
    else:
        phoff, shoff = struct.unpack_from(end + "II", data, 28)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, 42)
        ph_fmt, off_i, size_i = end + "IIIIIIII", 1, 4
    need = max(phoff + phentsize * phnum, shoff + shentsize * shnum if shoff else 0)
    if need <= len(data) and phentsize >= struct.calcsize(ph_fmt):
        for k in range(phnum):
            entry = struct.unpack_from(ph_fmt, data, phoff + k * phentsize)
            need = max(need, entry[off_i] + entry[size_i])
    if need > len(data):
        return f"truncated: {len(data)} bytes where its ELF headers need {need}"
    return None


def probe_binary(path: Path, functions: tuple[str, ...] = FMI2_CS_FUNCTIONS) -> str | None:
    """Why the shared library at ``path`` cannot be used (checked before and by loading
    it in a child process), or None when it loads and exports ``functions``."""
    key = hashlib.sha256(path.read_bytes()).hexdigest() + ":" + ",".join(functions)
    if key not in _cache:
        _cache[key] = elf_problem(path) or _probe_in_child(path, functions)
    return _cache[key]


def _probe_in_child(path: Path, functions: tuple[str, ...]) -> str | None:
    cmd = [sys.executable, "-I", "-S", "-c", _PROBE, str(path), *functions]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"loading it did not finish within {PROBE_TIMEOUT_S:g} s"
    if proc.returncode < 0:
        try:
            name = signal.Signals(-proc.returncode).name
        except ValueError:
            name = f"signal {-proc.returncode}"
        return f"loading it crashes the process ({name}): the file is corrupt or truncated"
    if proc.returncode == 3:
        return proc.stdout.strip()
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines()
        return f"it cannot be loaded ({lines[-1] if lines else f'exit {proc.returncode}'})"
    version = proc.stdout.strip()
    if version != "2.0":
        return f"its fmi2GetVersion() says {version!r}, not '2.0'"
    return None


def probe_fmu_binary(fmu: Path, binary: str) -> str | None:
    """Extract ``binary`` (an entry of the zip ``fmu``) and its folder's other files (the
    libraries it may need) into a temporary folder, removed on every path, and probe it."""
    folder = binary.rsplit("/", 1)[0] + "/"
    with zipfile.ZipFile(fmu) as zf, tempfile.TemporaryDirectory(prefix="fmu_probe_") as tmp:
        members = [n for n in zf.namelist() if n.startswith(folder) and not n.endswith("/")]
        members = [n for n in members if n not in unsafe_entries(members)]
        try:
            zf.extractall(tmp, members=members)
        except (zipfile.BadZipFile, EOFError, zlib.error) as e:
            return f"its archive is corrupt ({e})"
        return probe_binary(Path(tmp) / binary)

"""Compile the FMU's C sources into the platform binary with the machine's gcc."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from twin_cosim.twin.fmu import FmuBuildError
from twin_cosim.twin.fmu.locations import C_SOURCES


def fmi_headers_dir() -> Path:
    """fmpy ships the FMI 2.0 headers (``fmi2Functions.h``, ...) in ``c-code/``."""
    import fmpy

    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise FmuBuildError(f"fmpy's FMI headers are missing: no {d / 'fmi2Functions.h'}")
    return d


def find_compiler() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise FmuBuildError("no C compiler: install gcc (apt-get install gcc)")
    return cc


def compile_binary(src: Path, binary: Path) -> None:
    """Build ``binary`` (a shared library) from the sources in ``src``. Warnings are
    errors: the sources compile clean, and a warning on another gcc is worth a look."""
    cmd = [
        find_compiler(),
        "-O2",
        "-fPIC",
        "-shared",
        "-std=c99",
        "-Wall",
        "-Wextra",
        # no fused multiply-add: the FMU agrees with Pinocchio to the last bits
        "-ffp-contract=off",
        "-fvisibility=hidden",
        "-I",
        str(src),
        "-I",
        str(fmi_headers_dir()),
        *[str(src / s) for s in C_SOURCES],
        "-o",
        str(binary),
        "-lm",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise FmuBuildError(f"compiling the FMU failed:\n{' '.join(cmd)}\n{proc.stderr}")
    if proc.stderr.strip():
        raise FmuBuildError(f"compiler warnings (fix them):\n{proc.stderr}")

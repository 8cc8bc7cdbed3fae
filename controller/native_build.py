"""Build the compiled MPC path (controller/cpp) into ``controller/_native`` with
setuptools' build_ext, against the Crocoddyl, Pinocchio, eigenpy and Boost.Python that
this environment has: the cmeel prefix the pin and crocoddyl wheels install (their
headers, Eigen's from cmeel-eigen, and their shared libraries).

    python -m twin_cosim.controller.native_build   # what ``make`` runs once

It compiles again only when a source is newer than the module. If it cannot (no
compiler, no headers), it says why on one line and exits 0: the Python path runs.
"""

from __future__ import annotations

import os
import shutil
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCES = sorted((HERE / "cpp").glob("*.cpp"))
HEADERS = sorted((HERE / "cpp").glob("*.hpp"))
TARGET = HERE / f"_native{sysconfig.get_config_var('EXT_SUFFIX')}"
# What the exported CMake targets of pinocchio 4.0.0 and crocoddyl 3.2.1 ask of every
# library built against them (lib/cmake/{pinocchio,crocoddyl}/*Targets.cmake): the same
# macros, or their classes have another layout here than in their libraries.
MACROS = [
    ("NDEBUG", None),
    ("PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", None),
    ("PINOCCHIO_ENABLE_COMPATIBILITY_WITH_VERSION_2", None),
    ("PINOCCHIO_WITH_COLLISION", None),
    ("PINOCCHIO_WITH_HPP_FCL", None),
    ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
    ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
    ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
    ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
]
LIBRARIES = ["crocoddyl", "pinocchio_default", "eigenpy", "boost_python311"]


def prefix() -> Path:
    """The cmeel prefix (site-packages/cmeel.prefix) that holds the headers."""
    import cmeel

    return Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix"


def stale() -> bool:
    if not TARGET.exists():
        return True
    built = TARGET.stat().st_mtime
    return any(s.stat().st_mtime > built for s in [*SOURCES, *HEADERS, Path(__file__)])


def build() -> Path:
    """Compile the module; returns its path. Raises on any failure."""
    import numpy
    from setuptools import Distribution, Extension
    from setuptools.command.build_ext import build_ext

    # The module is dated when its sources were read, so that one edited while it
    # compiles is newer than the module and compiled again next time.
    started = time.time()
    p = prefix()
    headers = ("crocoddyl", "pinocchio", "eigen3", "eigenpy")
    missing = [h for h in headers if not (p / "include" / h).is_dir()]
    if missing:
        raise RuntimeError(f"no {', '.join(missing)} headers under {p / 'include'}")
    ext = Extension(
        "_native",
        sources=[str(s) for s in SOURCES],
        include_dirs=[
            str(p / "include"),
            str(p / "include" / "pinocchio" / "deprecated"),
            str(p / "include" / "eigen3"),
            numpy.get_include(),
        ],
        define_macros=MACROS,
        library_dirs=[str(p / "lib")],
        runtime_library_dirs=[str(p / "lib")],
        libraries=LIBRARIES,
        # No FMA contraction: the compiled arithmetic rounds as numpy's does.
        # -g0: Python's own CFLAGS carry -g (a 68 MB module of template debug info).
        extra_compile_args=["-std=c++17", "-O2", "-g0", "-ffp-contract=off", "-w"],
        language="c++",
    )
    with tempfile.TemporaryDirectory() as tmp:
        dist = Distribution({"name": "twin-cosim-native", "ext_modules": [ext]})
        cmd = build_ext(dist)
        cmd.build_lib, cmd.build_temp = tmp, str(Path(tmp) / "obj")
        cmd.parallel = 2  # one file a core (the largest compiler process: 3.8 GB)
        cmd.ensure_finalized()
        cmd.run()
        install(Path(cmd.get_ext_fullpath("_native")), started)
    return TARGET


def install(built: Path, started: float) -> None:
    """The module built, put in place whole (or not at all), dated ``started``: when its
    sources were read."""
    part = TARGET.with_suffix(".part")
    shutil.copyfile(built, part)
    os.utime(part, (started, started))
    part.replace(TARGET)


def main() -> int:
    if not stale():
        return 0
    print("twin-cosim: compiling the MPC's C++ path (about 2 minutes, up to 4 GB) ...", flush=True)
    try:
        build()
    except Exception as e:  # any failure leaves the Python path
        say = f"twin-cosim: the C++ path was not built ({e}); the Python path runs"
        print(say, file=sys.stderr)
        return 0
    print(f"twin-cosim: built {TARGET.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

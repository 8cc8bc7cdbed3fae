"""Where the FMU's C sources are, and where the FMU is written by default.

The sources live in the repository's ``fmus/src``. A wheel (``pip install .``) carries
them as package data of the namespace package ``twin_cosim.fmus.src``, installed beside
``twin_cosim/twin`` (``site-packages/twin_cosim/fmus/src``), so the same relative
location holds in a checkout, an editable install and a regular install; the working
folder never matters.

The default FMU path:

* in a checkout (``pyproject.toml`` and ``fmus/src`` beside ``twin/``):
  ``<checkout>/fmus/ur10e.fmu``, the path the Makefile and the README use;
* in an installed package: the per-user cache,
  ``$XDG_CACHE_HOME/twin-cosim/ur10e.fmu`` (``~/.cache/twin-cosim/ur10e.fmu`` when
  ``XDG_CACHE_HOME`` is unset), since site-packages is no place for build products.
"""

from __future__ import annotations

import os
from pathlib import Path

from twin_cosim.twin.fmu import FmuBuildError

MODEL_IDENTIFIER = "ur10e"
C_SOURCES = ("ur10e_fmu.c", "ur10e_dynamics.c")
C_HEADERS = ("ur10e_dynamics.h",)
GENERATED_HEADERS = ("ur10e_model.h", "ur10e_variables.h")
BINARY_PLATFORM = "linux64"

# The folder holding the layer folders: the checkout, or site-packages/twin_cosim.
PACKAGE_ROOT = Path(__file__).resolve().parents[2]
SRC_DIR = PACKAGE_ROOT / "fmus" / "src"


def in_checkout(root: Path = PACKAGE_ROOT) -> bool:
    """True when ``twin_cosim.twin`` is imported from a source checkout (not an
    installed copy)."""
    return (root / "pyproject.toml").is_file() and (root / "fmus" / "src").is_dir()


def user_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "twin-cosim"


def default_fmu_path() -> Path:
    """The FMU that ``fmu build`` writes and the commands use when none is named."""
    if in_checkout():
        return PACKAGE_ROOT / "fmus" / f"{MODEL_IDENTIFIER}.fmu"
    return user_cache_dir() / f"{MODEL_IDENTIFIER}.fmu"


DEFAULT_OUTPUT = default_fmu_path()


def read_sources() -> dict[str, str]:
    """The hand-written C files (name -> text)."""
    missing = [n for n in C_SOURCES + C_HEADERS if not (SRC_DIR / n).is_file()]
    if missing:
        raise FmuBuildError(
            f"the FMU's C sources {', '.join(missing)} are missing from {SRC_DIR}: "
            "reinstall twin-cosim (the wheel ships them as package data)"
        )
    return {name: (SRC_DIR / name).read_text() for name in C_SOURCES + C_HEADERS}

"""The versions of what a result was computed with, written next to every result."""

from __future__ import annotations

import platform
from importlib import metadata

PACKAGES = ("twin-cosim", "pin", "crocoddyl", "numpy", "fmpy", "exudyn")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out

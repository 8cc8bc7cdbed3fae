"""The thresholds ``validate`` judges the twin by: each a bound on one figure of one
check, with its default; a thresholds file (``--thresholds FILE``) replaces any of them.
Its own module, free of the checks' numerics, so that the CLI's help reads it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from twin_cosim.twin.config_files import number, read_mapping
from twin_cosim.twin.outcome import InputError


@dataclass(frozen=True)
class Threshold:
    check: str
    key: str
    default: float
    what: str
    figure: Callable[[dict], float]  # the value it bounds, from the check's figures


def _missing_fraction(f: dict) -> float:
    return f["missing_samples"] / max(1, f["samples"] + f["missing_samples"])


THRESHOLDS = (
    Threshold(
        "timing", "jitter_max_us", 1000.0, "largest deviation from the period, us",
        lambda f: f["jitter_max_us"],
    ),
    Threshold(
        "timing", "missing_fraction", 0.01, "share of rows lost in gaps", _missing_fraction
    ),
    Threshold(
        "kinematics", "position_rms_mm", 1.0, "FK against the TCP pose after the TCP offset, mm",
        lambda f: f["after_tcp_offset"]["position_mm"]["rms"],
    ),
    Threshold(
        "kinematics", "orientation_rms_mrad", 2.0,
        "FK against the TCP rotation after the TCP rotation offset, mrad",
        lambda f: f["after_tcp_offset"]["orientation_mrad"]["rms"],
    ),
    Threshold(
        "dynamics", "rms_percent_of_limit", 5.0,
        "the worst joint's inverse-dynamics torque residual RMS, % of its torque limit",
        lambda f: f["worst_rms_percent_of_limit"],
    ),
)  # fmt: skip


def read_thresholds(path: str | Path | None) -> dict[tuple[str, str], float]:
    """The limits in force: defaults, replaced by the file's keys (each checked)."""
    limits = {(t.check, t.key): t.default for t in THRESHOLDS}
    if path is None:
        return limits
    data = read_mapping(path, "thresholds file")
    known = {t.check: [u.key for u in THRESHOLDS if u.check == t.check] for t in THRESHOLDS}
    where0 = f"thresholds file {str(path)!r}"
    for section, keys in data.items():
        if section not in known:
            raise InputError(
                f"{where0}: unknown section [{section}]; the sections are "
                f"{', '.join(f'[{s}]' for s in known)}"
            )
        if not isinstance(keys, dict):
            raise InputError(f"{where0}: [{section}] must hold key = value pairs")
        for key, value in keys.items():
            if key not in known[section]:
                raise InputError(
                    f"{where0}: unknown key {key!r} in [{section}]; its keys are "
                    f"{', '.join(known[section])}"
                )
            limits[(section, key)] = number(
                value, f"{where0} [{section}] {key}", f"{key} = {limits[(section, key)]:g}"
            )
    return limits

"""What a twin does not know: the box of its four uncertain factors (``Ranges``).

A twin is calibrated, not known. ``tuning.robustness`` draws perturbed twins from this
box and ``tune --uncertainty`` tunes over it; a twin file carries its own box as an
``[uncertainty]`` table (what a calibration can say of its estimates), with the keys and
meaning of a ranges file::

    [uncertainty]             # each factor [low, high]; a factor not given keeps
    delay_s = [0.004, 0.004]  # DEFAULT_RANGES' (low == high: known)
    payload_kg = [2.4, 2.6]   # the payload's mass, kg
    friction_scale = [0.8, 1.25]  # x the twin's friction
    armature_scale = [0.8, 1.25]  # x the twin's armature

``payload_kg`` and ``delay_s`` are values, the two scales multiply the twin's own
coefficients; the delay is a whole number of 2 ms control periods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from twin_cosim.twin.bounds import MAX_DELAY, MAX_PAYLOAD_KG, check_delay_period
from twin_cosim.twin.config_files import describe, is_number, read_mapping
from twin_cosim.twin.outcome import InputError

# The factors, in the order of the Latin hypercube's columns (a seed's design depends on it).
FACTORS = ("payload_kg", "friction_scale", "delay_s", "armature_scale")
LOG_UNIFORM = frozenset({"friction_scale", "armature_scale"})
EXAMPLES = {
    "payload_kg": "payload_kg = [0.0, 5.0]",
    "friction_scale": "friction_scale = [0.5, 2.0]",
    "delay_s": "delay_s = [0.002, 0.008]",
    "armature_scale": "armature_scale = [0.5, 2.0]",
}


def _check_range(name: str, value: object, where: str) -> tuple[float, float]:
    """[low, high] of one factor, checked: every bad value is refused naming ``where``."""
    example = EXAMPLES[name]
    if not (isinstance(value, (list, tuple)) and len(value) == 2 and all(map(is_number, value))):
        raise InputError(
            f"{where} must be [low, high], got {describe(value)}; write e.g. {example}"
        )
    lo, hi = (float(x) for x in value)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise InputError(f"{where} must be finite numbers, got {list(value)!r}; e.g. {example}")
    if lo > hi:
        raise InputError(f"{where} is inverted: [{lo:g}, {hi:g}]; give [low, high], e.g. {example}")
    if name == "payload_kg" and not (lo >= 0.0 and hi <= MAX_PAYLOAD_KG):
        raise InputError(
            f"{where} must lie in [0, {MAX_PAYLOAD_KG:g}] kg, got [{lo:g}, {hi:g}]; e.g. {example}"
        )
    if name in LOG_UNIFORM and not lo > 0.0:
        raise InputError(f"{where} must be scale factors > 0, got [{lo:g}, {hi:g}]; e.g. {example}")
    if name == "delay_s":
        if not (lo >= 0.0 and hi <= MAX_DELAY):
            raise InputError(
                f"{where} must lie in [0, {MAX_DELAY:g}] s, got [{lo:g}, {hi:g}]; e.g. {example}"
            )
        for x in (lo, hi):
            check_delay_period(x, where)
    return lo, hi


@dataclass(frozen=True)
class Ranges:
    """The box the perturbed twins are drawn from: [low, high] per factor (a range with
    low == high fixes the factor)."""

    payload_kg: tuple[float, float] = (0.0, 5.0)
    friction_scale: tuple[float, float] = (0.5, 2.0)
    delay_s: tuple[float, float] = (0.002, 0.008)
    armature_scale: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self) -> None:
        for name in FACTORS:
            object.__setattr__(self, name, _check_range(name, getattr(self, name), name))

    def to_dict(self) -> dict[str, list[float]]:
        return {name: list(getattr(self, name)) for name in FACTORS}

    @classmethod
    def from_dict(cls, data: dict, source: str = "ranges") -> Ranges:
        """Any subset of the four factors; an unknown key is refused, never ignored (a
        misspelt factor would silently keep its default range)."""
        if not isinstance(data, dict):
            raise InputError(f"{source} must be a table of ranges, e.g. {EXAMPLES['delay_s']}")
        unknown = sorted(str(k) for k in set(data) - set(FACTORS))
        if unknown:
            raise InputError(
                f"{source}: unknown key {unknown[0]!r}; the keys are {', '.join(FACTORS)}"
            )
        return cls(**{k: _check_range(k, v, f"{source} {k}") for k, v in data.items()})


DEFAULT_RANGES = Ranges()


def load_ranges(path: str | Path) -> Ranges:
    """A ranges file (TOML, or YAML/JSON by extension): ``factor = [low, high]`` for any
    of ``FACTORS``; the others keep ``DEFAULT_RANGES``."""
    return Ranges.from_dict(read_mapping(path, "ranges file"), f"ranges file {str(path)!r}")

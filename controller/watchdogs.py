"""The bounds of deploy's watchdogs (``Watchdogs``): what stops the robot or the twin
in the 500 Hz loop (``controller.realtime``), each with the range it may take. Its own
module, free of the loop's solver and processes, so that a watchdogs file and the CLI's
help read it alone."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from twin_cosim.twin.outcome import InputError

# Each bound's sensible range: (low, high, low included, high included, what it is).
_RANGES: dict[str, tuple[float, float, bool, bool, str]] = {
    "max_misses": (0, math.inf, True, False, "a whole number of periods"),
    "miss_window_s": (0.0, 3600.0, False, True, "seconds"),
    "miss_tolerance_s": (0.0, 1.0, True, True, "seconds a period may start late"),
    "max_plan_age_s": (0.0, 10.0, False, True, "seconds"),
    "max_tracking_error_m": (0.0, 1.0, False, True, "metres"),
    "max_saturated_s": (0.0, 3600.0, False, True, "seconds"),
    # at pi the elbow's range (+-pi) would be empty
    "joint_margin_rad": (0.0, math.pi, True, False, "radians from each position limit"),
    "velocity_fraction": (0.0, 1.0, False, True, "the share of each joint's speed limit"),
}


def _number(x: object) -> float:
    """A number as a run writes it; TypeError for anything else (True is not 1)."""
    from twin_cosim.twin.config_files import is_number

    if not is_number(x):
        raise TypeError(f"expected a number, got {x!r}")
    return float(x)


def _nan_or(pick, values) -> float:
    """``pick`` (max or min) of numbers, NaN if one is NaN (max and min skip a NaN that
    is not first: a NaN speed would pass as the next joint's)."""
    xs = [_number(x) for x in values]
    return math.nan if any(math.isnan(x) for x in xs) else pick(xs)


def _range_text(lo: float, hi: float, lo_in: bool, hi_in: bool) -> str:
    return f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


@dataclass(frozen=True)
class Watchdogs:
    """The watchdogs' bounds; each is checked against its range (``InputError``)."""

    max_misses: int = 5
    miss_window_s: float = 1.0
    miss_tolerance_s: float = 0.001
    max_plan_age_s: float = 0.05
    max_tracking_error_m: float = 0.02
    max_saturated_s: float = 0.1
    joint_margin_rad: float = 0.05
    velocity_fraction: float = 0.9

    def __post_init__(self) -> None:
        self._check("watchdogs")

    def _check(self, where: str) -> None:
        for key, (lo, hi, lo_in, hi_in, what) in _RANGES.items():
            x = getattr(self, key)
            whole = key != "max_misses" or (isinstance(x, int) and not isinstance(x, bool))
            ok = isinstance(x, (int, float)) and not isinstance(x, bool) and whole
            ok = ok and (lo <= x if lo_in else lo < x) and (x <= hi if hi_in else x < hi)
            if not ok:
                shown = f"{x:g}" if isinstance(x, (int, float)) else repr(x)
                raise InputError(
                    f"{where}: {key} = {shown} is outside {_range_text(lo, hi, lo_in, hi_in)} "
                    f"({what}); give a value in that range"
                )

    def excess(self, margins: dict | None, error_max_mm: float | None) -> dict[str, float] | None:
        """How far a twin run went past each bound these watchdogs hold, by the bound's
        name and in its unit: above 0, deploy's loop would have stopped there.
        ``margins`` is the run's (summary.json's): the speed and position bounds come
        from it, the saturation from its longest streak; ``error_max_mm`` is its largest
        tracking error. The timing bounds (deadline misses, the plan's age) belong to the
        real-time loop and are not judged here. None for a run without margins (no
        samples). A margins table read from a file is untrusted: one that is not what a
        run writes (not a table, a boolean or a string where a number belongs, a key
        missing, no joints) raises TypeError, KeyError or ValueError."""
        if margins is not None and not isinstance(margins, dict):
            raise TypeError(f"margins must be a table, got {type(margins).__name__}")
        if not margins or margins.get("joint_speed_fraction") is None or error_max_mm is None:
            return None
        speed = _nan_or(max, margins["joint_speed_fraction"].values())
        room = _nan_or(min, margins["joint_position_margin_rad"].values())
        return {
            "velocity_fraction": speed - self.velocity_fraction,
            "joint_margin_rad": self.joint_margin_rad - room,
            "max_saturated_s": _number(margins["saturated_longest_s"]) - self.max_saturated_s,
            "max_tracking_error_m": _number(error_max_mm) / 1e3 - self.max_tracking_error_m,
        }

    @staticmethod
    def bounds_past(excess: dict[str, float]) -> list[str]:
        """The bounds an ``excess`` went past (a NaN counts as past)."""
        return [name for name, over in excess.items() if not over <= 0.0]

    @classmethod
    def load(cls, path: str | Path | None) -> Watchdogs:
        """The defaults, replaced by the keys of a TOML / YAML / JSON file (None: the
        defaults); an unknown key or a value outside its range is an ``InputError``."""
        from twin_cosim.twin.config_files import number, read_mapping

        if path is None:
            return cls()
        data = read_mapping(path, "watchdogs file")
        where = f"watchdogs file {str(path)!r}"
        known = {f.name: f.default for f in fields(cls)}
        values = {}
        for key, value in data.items():
            if key not in known:
                raise InputError(f"{where}: unknown key {key!r}; the keys are {', '.join(known)}")
            x = number(value, f"{where} {key}", f"{key} = {known[key]:g}", minimum=-math.inf)
            if isinstance(known[key], int):
                if x != int(x):
                    raise InputError(f"{where}: {key} must be a whole number, got {value!r}")
                x = int(x)
            values[key] = x
        try:
            return cls(**values)
        except InputError as e:  # the range check, named by the file
            raise InputError(f"{where}: {str(e).removeprefix('watchdogs: ')}") from None

    def to_dict(self) -> dict:
        return asdict(self)

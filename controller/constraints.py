"""A study's outcome constraints: the bounds of deploy's watchdogs that a twin run can
be judged by, and a bound on the tool's turn.

Each constraint's value is log(quantity / bound) (for the joint position margin, a
lower bound, log(bound / margin)): at most 0 where it holds, scale-free, and smooth
where a surrogate models it. Values are clipped to [-CLIP, CLIP] (a run that never
saturates, a margin at or below 0). A trial is feasible when it ran to its end (status
ok) and every value is at most 0; a run that diverged has no feasible margins.

The tool's turn is its largest angle from the start orientation; a task that turns the
tool itself (``--tilt``) adds its own turn to the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.twin.outcome import InputError

# 5 degrees: the orientation-holding gains measured on the realistic twin (w_rot 1e3 and
# more) keep the tool within 0.05 rad of the start; the paper's defaults turn it 3.1 rad
# (bench/README.md, "Holding the tool's orientation").
DEFAULT_MAX_TOOL_ROTATION_DEG = 5.0
CLIP = 5.0
# The watchdog bounds a twin run is judged by (the timing bounds belong to the real
# loop), and which of them bound a quantity from below.
JUDGED = ("velocity_fraction", "joint_margin_rad", "max_saturated_s", "max_tracking_error_m")
LOWER = ("joint_margin_rad",)
TOOL_ROTATION = "max_tool_rotation_rad"
NAMES = (*JUDGED, TOOL_ROTATION)


def _log_ratio(num: float, den: float) -> float:
    """log(num / den) clipped to [-CLIP, CLIP]; CLIP (broken) for a denominator at or
    below 0 (no margin left) or a NaN, -CLIP for a numerator of 0 (nothing of it)."""
    if not (num >= 0.0 and den > 0.0):
        return CLIP
    if num == 0.0:
        return -CLIP
    return max(-CLIP, min(CLIP, math.log(num / den)))


@dataclass(frozen=True)
class OutcomeConstraints:
    """Deploy's watchdogs (their defaults unless a watchdogs file gives others) and the
    largest turn of the tool from its start orientation [rad]."""

    watchdogs: Watchdogs = field(default_factory=Watchdogs)
    max_tool_rotation_rad: float = math.radians(DEFAULT_MAX_TOOL_ROTATION_DEG)

    def __post_init__(self) -> None:
        r = self.max_tool_rotation_rad
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0.0 < r <= math.pi:
            raise InputError(
                f"max_tool_rotation must be in (0, 180] degrees, got "
                f"{math.degrees(r) if isinstance(r, (int, float)) else r!r}; e.g. 5",
                names=("max_tool_rotation",),
            )

    def values(
        self, margins: dict | None, error_max_mm: float | None, task_turn_rad: float = 0.0
    ) -> dict[str, float] | None:
        """Each constraint's value for a run with these margins (summary.json's) and
        largest tracking error; None where the run has none (no samples). Raises as
        ``Watchdogs.excess`` for margins that are not what a run writes."""
        excess = self.watchdogs.excess(margins, error_max_mm)
        if excess is None:
            return None
        out = {}
        for name in JUDGED:
            bound = float(getattr(self.watchdogs, name))
            if name in LOWER:  # excess = bound - margin
                out[name] = _log_ratio(bound, bound - excess[name])
            else:  # excess = quantity - bound
                out[name] = _log_ratio(bound + excess[name], bound)
        turn = (margins.get("tool_rotation_rad") or {}).get("max")
        out[TOOL_ROTATION] = (
            CLIP
            if turn is None
            else _log_ratio(float(turn), self.max_tool_rotation_rad + task_turn_rad)
        )
        return out

    @staticmethod
    def holds(values: dict[str, float] | None) -> bool:
        """Whether every value is at most 0 (None, a run without values: no)."""
        return values is not None and all(v <= 0.0 for v in values.values())

    @staticmethod
    def past(values: dict[str, float] | None) -> list[str]:
        """The constraints these values break (all of them for None)."""
        if values is None:
            return list(NAMES)
        return [k for k, v in values.items() if not v <= 0.0]

    def to_dict(self) -> dict:
        return {
            "watchdogs": {k: getattr(self.watchdogs, k) for k in JUDGED},
            TOOL_ROTATION: self.max_tool_rotation_rad,
        }

    @classmethod
    def from_dict(cls, d: dict) -> OutcomeConstraints:
        return cls(Watchdogs(**d["watchdogs"]), float(d[TOOL_ROTATION]))

    def looser_than(self, deploy: Watchdogs) -> list[str]:
        """The judged bounds on which these constraints let through more than ``deploy``'s
        watchdogs stop."""
        out = []
        for name in JUDGED:
            mine, theirs = getattr(self.watchdogs, name), getattr(deploy, name)
            if (mine < theirs) if name in LOWER else (mine > theirs):
                out.append(f"{name} {mine:g} (deploy: {theirs:g})")
        return out

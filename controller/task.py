"""The task: the path the tool follows (``Task``), one part of what a run is given.

A ``RunConfig`` holds one; run, tune, deploy and robustness build, compare and describe
tasks through it. In files (a run's config.json, a study's study.json, a parameter
file's ``[provenance.task]``) its fields stand at the top level of the run's table, by
the names below.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from twin_cosim.controller.trajectories import DEFAULT_CENTER, Trajectory, make_trajectory
from twin_cosim.twin.config_files import is_number


@dataclass(frozen=True)
class Task:
    """A square or hexagon of side ``size`` [m] (a circle: radius), centred at
    ``center`` (x, y, z in the base frame, m) in ``plane``, its vertex orientations
    alternating by +-``tilt_deg``, once around in ``duration`` seconds."""

    trajectory: str = "hexagon"
    size: float = 0.10
    center: tuple[float, float, float] = DEFAULT_CENTER
    duration: float = 30.0
    plane: str = "xy"
    tilt_deg: float = 0.0

    def trajectory_of(self) -> Trajectory:
        """The reference the MPC tracks; raises InputError for a task no run can use."""
        self.check_types()
        return make_trajectory(
            self.trajectory, self.size, self.center, self.duration, self.plane, self.tilt_deg
        )

    def check_types(self) -> None:
        """Every field of the type it needs (a task read back from a file is untrusted);
        raises ValueError naming the field."""
        for name in ("size", "duration", "tilt_deg"):
            value = getattr(self, name)
            if not (is_number(value) and math.isfinite(value)):
                raise ValueError(f"{name} must be a number, got {value!r}")
        for name in ("trajectory", "plane"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name} must be a name, got {getattr(self, name)!r}")
        c = self.center
        if not (isinstance(c, tuple | list) and len(c) == 3 and all(map(is_number, c))):
            raise ValueError(f"center must be three numbers (x, y, z in m), got {c!r}")

    def describe(self) -> str:
        """The path in words: 'hexagon (side 0.1 m) in xy at (-0.69, -0.17, 0.45), 30 s'."""
        what = "radius" if self.trajectory == "circle" else "side"
        tilt = f", tilt {self.tilt_deg:g} deg" if self.tilt_deg else ""
        centre = ", ".join(f"{x:g}" for x in self.center)
        return (
            f"{self.trajectory} ({what} {self.size:g} m) in {self.plane} at ({centre}){tilt}, "
            f"{self.duration:g} s"
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["center"] = list(self.center)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Task:
        d = dict(d)
        if "center" in d and isinstance(d["center"], list | tuple):
            d["center"] = tuple(d["center"])
        return cls(**d)


# The task's fields by their names in files and in RunConfig.with_fields.
TASK_FIELDS = tuple(f.name for f in fields(Task))

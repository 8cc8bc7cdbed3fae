"""Plants: the robot as a co-simulation component. Every plant has the same ports:

inputs  ``tau``          commanded joint torque [N m], gravity excluded (UR direct torque)
outputs ``q``, ``v``     joint positions [rad] and velocities [rad/s]
        ``tau_applied``  total joint torque acting on the arm [N m] (command + g(q))

Naming and checking a plant needs none of them built (this module imports nothing
heavy: the CLI's flags and a run's checks read it); ``twin.plants.factory`` makes one.
"""

from __future__ import annotations

from pathlib import Path

PLANT_NAMES = ("pinocchio", "exudyn")


def describe_plant(spec: str) -> str:
    return spec if spec in PLANT_NAMES else f"fmu:{spec}"


def check_plant_spec(spec: str) -> None:
    """Reject a plant name before anything is built or written. An FMU gets the full
    check of ``require_fmu`` (archive, description, a binary that loads here)."""
    if spec in PLANT_NAMES:
        return
    if spec.endswith(".fmu"):
        from twin_cosim.twin.plants.fmu_plant import require_fmu

        require_fmu(Path(spec), "plant FMU")
        return
    raise ValueError(
        f"unknown plant {spec!r}; use pinocchio, exudyn or the path of an FMI 2.0 CS .fmu"
    )


def check_start_values(plant: str | None, start_values: tuple) -> None:
    """Start values set an FMU's parameters; the other plants have none to set, and
    values given for them would have no effect: InputError."""
    from twin_cosim.twin.outcome import InputError

    if start_values and plant in PLANT_NAMES:
        raise InputError(
            f"--start-value sets parameters of an FMU plant; the {plant} plant has none, so it "
            "would have no effect: use --plant fmus/ur10e.fmu, or leave --start-value out"
        )

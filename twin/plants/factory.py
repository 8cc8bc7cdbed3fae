"""Make a plant component from its name on the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.component import Component
from twin.friction import FrictionParams
from twin.integrators import DEFAULT_INTEGRATOR, find_integrator
from twin.model import RobotModel
from twin.outcome import InputError

PLANT_NAMES = ("pinocchio", "exudyn")


def describe_plant(spec: str) -> str:
    return spec if spec in PLANT_NAMES else f"fmu:{spec}"


def check_plant_spec(spec: str) -> None:
    """Reject a plant name before anything is built or written. An FMU gets the full
    check of ``require_fmu`` (archive, description, a binary that loads here)."""
    if spec in PLANT_NAMES:
        return
    if spec.endswith(".fmu"):
        from twin.plants.fmu_plant import require_fmu

        require_fmu(Path(spec), "plant FMU")
        return
    raise ValueError(
        f"unknown plant {spec!r}; use pinocchio, exudyn or the path of an FMI 2.0 CS .fmu"
    )


def make_plant(
    spec: str,
    robot: RobotModel,
    q0: np.ndarray,
    internal_step: float = 0.001,
    integrator: str | None = None,
    start_values: dict | None = None,
    friction: FrictionParams | None = None,
) -> Component:
    """``integrator`` None: the plant's own default (``twin.integrators.DEFAULT_INTEGRATOR``:
    semi-implicit Euler for Pinocchio and the FMU, RK4 for Exudyn)."""
    check_plant_spec(spec)
    if spec == "pinocchio":
        from twin.plants.pinocchio_plant import PinocchioPlant

        return PinocchioPlant(
            robot,
            q0,
            internal_step=internal_step,
            integrator=integrator or DEFAULT_INTEGRATOR["pinocchio"],
            friction=friction,
        )
    if spec == "exudyn":
        from twin.plants.exudyn_plant import ExudynPlant

        return ExudynPlant(
            robot,
            q0,
            internal_step=internal_step,
            integrator=integrator or DEFAULT_INTEGRATOR["exudyn"],
            friction=friction,
        )
    from twin.plants.fmu_plant import FmuPlant

    # Our FMU's own integrator settings follow the master's, like the other plants'.
    defaults: dict = {"internal_step": internal_step}
    if integrator is not None:
        defaults["integrator"] = find_integrator(integrator, "fmu").fmu_code
    if friction is not None:
        defaults.update(friction_start_values(friction))
    start_values = dict(start_values or {})
    payload = payload_start_values(robot)
    if payload:
        # The robot carries a payload: the FMU must carry it too (required variables: an
        # FMU without them is refused, not run without the payload the MPC assumes).
        given = sorted(set(payload) & set(start_values))
        if given:
            raise InputError(
                f"the payload is given twice: by the payload mass and by --start-value "
                f"{given[0]}; give it once"
            )
        start_values.update(payload)
    return FmuPlant(spec, q0, start_values=start_values, optional_start_values=defaults)


def payload_start_values(robot: RobotModel) -> dict:
    """The FMU parameters (fmus/ur10e's names) of the robot's payload; {} without one."""
    d = robot.description
    if d.payload_mass == 0.0:
        return {}
    if any(d.payload_inertia):
        raise InputError(
            "the FMU's payload is a point mass (payload_mass, payload_com): a payload "
            "inertia cannot be given to it; use the pinocchio or exudyn plant"
        )
    sv: dict = {"payload_mass": d.payload_mass}
    sv.update({f"payload_com[{i + 1}]": x for i, x in enumerate(d.payload_com)})
    return sv


def friction_start_values(f: FrictionParams) -> dict:
    """The FMU parameters (fmus/ur10e's names) that switch on this friction model."""
    sv: dict = {
        "friction": True,
        "friction_smoothing": f.smoothing,
        "friction_compensation": f.compensation,
    }
    for name in ("viscous", "coulomb", "viscous_scale", "coulomb_scale"):
        sv.update({f"{name}[{i + 1}]": x for i, x in enumerate(getattr(f, name))})
    return sv

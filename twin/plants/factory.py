"""Make a plant component from its name on the command line."""

from __future__ import annotations

import numpy as np

from twin_cosim.twin.component import Component
from twin_cosim.twin.fmu.variables import friction_start_values, robot_start_values
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.integrators import DEFAULT_INTEGRATOR, find_integrator
from twin_cosim.twin.model import RobotModel
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.plants import PLANT_NAMES, check_plant_spec

# A configuration away from every singularity and zero, where a geometry shows.
PROBE_Q = np.array([0.3, -1.2, 1.4, -1.5, -1.5, 0.2])


def check_plant_model(spec: str, robot: RobotModel) -> None:
    """An FMU's geometry is compiled in: started once here (~10 ms), one whose tool0 is
    not the robot's is refused now (``FmuPlant``'s check), not at every trial of a study.
    Pinocchio and Exudyn are built from ``robot`` itself."""
    check_plant_spec(spec)
    if spec in PLANT_NAMES:
        return
    plant = make_plant(spec, robot, np.clip(PROBE_Q, robot.q_min, robot.q_max))
    try:
        plant.setup(0)
    finally:
        plant.teardown()


def make_plant(
    spec: str,
    robot: RobotModel,
    q0: np.ndarray,
    internal_step: float = 0.001,
    integrator: str | None = None,
    start_values: dict | None = None,
    friction: FrictionParams | None = None,
    v0: np.ndarray | None = None,
) -> Component:
    """``integrator`` None: the plant's own default (``twin.integrators.DEFAULT_INTEGRATOR``:
    semi-implicit Euler for Pinocchio and the FMU, RK4 for Exudyn); ``v0``: the start
    velocity (default at rest)."""
    check_plant_spec(spec)
    if spec == "pinocchio":
        from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant

        return PinocchioPlant(
            robot,
            q0,
            v0,
            internal_step=internal_step,
            integrator=integrator or DEFAULT_INTEGRATOR["pinocchio"],
            friction=friction,
        )
    if spec == "exudyn":
        from twin_cosim.twin.plants.exudyn_plant import ExudynPlant

        return ExudynPlant(
            robot,
            q0,
            v0,
            internal_step=internal_step,
            integrator=integrator or DEFAULT_INTEGRATOR["exudyn"],
            friction=friction,
        )
    from twin_cosim.twin.plants.fmu_plant import FmuPlant

    # Our FMU's own integrator settings follow the master's, like the other plants'. The
    # run is the twin it describes, whatever an FMU built from a twin file has as start
    # values: friction as given (or off), and no delay or noise of the FMU's own (those
    # are the master's blocks).
    defaults: dict = {"internal_step": internal_step, "delay": 0.0, "noise": False}
    if integrator is not None:
        defaults["integrator"] = find_integrator(integrator, "fmu").fmu_code
    defaults.update(
        friction_start_values(friction) if friction is not None else {"friction": False}
    )
    start_values = dict(start_values or {})
    required, optional = robot_start_values(robot)
    defaults.update(optional)
    # What the model differs in (a payload, a calibrated armature) the FMU must carry too:
    # required variables, so an FMU without them is refused, not run without them.
    given = sorted(set(required) & set(start_values))
    if given:
        raise InputError(
            f"{given[0]} is given twice: by the robot model (a payload or a twin file) and "
            f"by --start-value {given[0]}; give it once"
        )
    start_values.update(required)
    return FmuPlant(
        spec,
        q0,
        v0,
        start_values=start_values,
        optional_start_values=defaults,
        expected_tcp=robot.tool_pose(np.asarray(q0, dtype=float)).translation.copy(),
    )

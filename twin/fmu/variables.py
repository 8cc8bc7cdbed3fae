"""The FMU's variables: one table that writes both ``ur10e_variables.h`` and
``modelDescription.xml``, so the C code and the XML cannot disagree on a value reference.

Value reference = position in ``fmu_variables()``: Reals, then Integers, then Booleans.
Friction defaults come from ``twin.friction.FrictionParams``, noise defaults from
``twin.twin_config.NoiseParams``, integrator codes from ``twin.integrators``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.integrators import INTEGRATORS
from twin_cosim.twin.model import RobotModel, Ur10eDescription
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import NoiseParams, TwinConfig

NJ = 6
UNITS = ("rad", "rad/s", "N.m", "N.m.s/rad", "m", "kg", "kg.m2", "s")


@dataclass(frozen=True)
class Variable:
    """One scalar variable of the FMU. ``key`` names the C value-reference define of the
    first element of an array (``UR_VR_<KEY>``)."""

    name: str
    type: str  # "Real" | "Integer" | "Boolean"
    causality: str  # "input" | "output" | "parameter"
    start: float | int | bool | None
    description: str
    unit: str | None = None
    key: str | None = None
    min: float | None = None
    max: float | None = None


def _array(base, n, type_, causality, starts, description, unit=None, mins=None, maxs=None):
    return [
        Variable(
            name=f"{base}[{i + 1}]",
            type=type_,
            causality=causality,
            start=None if starts is None else starts[i],
            description=f"{description}, joint {i + 1}"
            if n == NJ
            else f"{description} ({'xyz'[i]})",
            unit=unit,
            key=base.upper() if i == 0 else None,
            min=None if mins is None else float(mins[i]),
            max=None if maxs is None else float(maxs[i]),
        )
        for i in range(n)
    ]


def _scalar(name, type_, start, description, unit=None, min=None, max=None):
    return [Variable(name, type_, "parameter", start, description, unit, name.upper(), min, max)]


def fmu_variables(robot: RobotModel | None = None, starts: dict | None = None) -> list[Variable]:
    """The FMU's variables in value-reference order: Reals, then Integers, then Booleans
    (value reference = position in this list). ``starts``: start values by variable name
    that replace the defaults (``twin_start_values``)."""
    robot = robot if robot is not None else Ur10eDescription().build()
    variables = _variables(robot)
    starts = dict(starts or {})
    unknown = sorted(set(starts) - {v.name for v in variables})
    if unknown:
        raise ValueError(f"the FMU has no variable {unknown[0]!r}")
    return [replace(v, start=starts[v.name]) if v.name in starts else v for v in variables]


def _variables(robot: RobotModel) -> list[Variable]:
    fp = FrictionParams()
    noise = NoiseParams()
    z6 = [0.0] * NJ
    real = (
        _array("tau", NJ, "Real", "input", z6, "commanded torque, gravity excluded", "N.m")
        + _array("q", NJ, "Real", "output", None, "joint position", "rad")
        + _array("v", NJ, "Real", "output", None, "joint velocity", "rad/s")
        + _array(
            "tau_applied", NJ, "Real", "output", None, "command + g(q) at the step start", "N.m"
        )
        + _array("tcp", 3, "Real", "output", None, "tool0 position in base", "m")
        + _scalar("payload_mass", "Real", 0.0, "point-mass payload on tool0", "kg", min=0.0)
        + _array("payload_com", 3, "Real", "parameter", [0.0] * 3, "payload CoM in tool0", "m")
        + _array(
            "armature",
            NJ,
            "Real",
            "parameter",
            list(robot.description.armature),
            "reflected rotor inertia, added to M's diagonal",
            "kg.m2",
            [0.0] * NJ,
        )
        + _array("viscous", NJ, "Real", "parameter", fp.viscous, "viscous friction", "N.m.s/rad")
        + _array("coulomb", NJ, "Real", "parameter", fp.coulomb, "Coulomb friction", "N.m")
        + _scalar("friction_smoothing", "Real", fp.smoothing, "tanh smoothing velocity", "rad/s")
        + _array("viscous_scale", NJ, "Real", "parameter", fp.viscous_scale, "compensated share")
        + _array("coulomb_scale", NJ, "Real", "parameter", fp.coulomb_scale, "compensated share")
        + _scalar("delay", "Real", 0.0, "input delay", "s", min=0.0)
        + _scalar("noise_q_std", "Real", noise.q_std, "std of the noise on q", "rad", min=0.0)
        + _scalar("noise_v_std", "Real", noise.v_std, "std of the noise on v", "rad/s", min=0.0)
        + _scalar("internal_step", "Real", 0.001, "internal integration step", "s")
        + _array(
            "q0", NJ, "Real", "parameter", z6, "start position", "rad", robot.q_min, robot.q_max
        )
        + _array("v0", NJ, "Real", "parameter", z6, "start velocity", "rad/s")
    )
    integer = (
        _scalar("seed", "Integer", 0, "seed of the output noise")
        + _scalar(
            "integrator",
            "Integer",
            0,
            ", ".join(f"{i.fmu_code} {i.name}" for i in INTEGRATORS.values()),
            min=0,
            max=max(i.fmu_code for i in INTEGRATORS.values()),
        )
        + _scalar(
            "friction_iterations",
            "Integer",
            50,
            "max Newton iterations of the implicit friction update (1: linearised only)",
            min=1,
            max=1000,
        )
    )
    boolean = (
        _scalar("total_torque_input", "Boolean", False, "tau already includes gravity")
        + _scalar("friction", "Boolean", False, "joint friction on")
        + _scalar("friction_compensation", "Boolean", fp.compensation, "controller compensates")
        + _scalar("noise", "Boolean", False, "Gaussian noise on the q and v outputs")
    )
    return real + integer + boolean


# ---- start values by name: what a twin's blocks mean in this FMU's parameters ----------


def robot_start_values(robot: RobotModel) -> tuple[dict, dict]:
    """The FMU parameters (fmus/ur10e's names) of the robot's payload and armature, as
    (required, optional): required where the robot differs from the published UR10e,
    optional (set where the FMU has them) where it does not."""
    d = robot.description
    if any(d.payload_inertia):
        raise InputError(
            "the FMU's payload is a point mass (payload_mass, payload_com): a payload "
            "inertia cannot be given to it; use the pinocchio or exudyn plant"
        )
    payload: dict = {"payload_mass": d.payload_mass}
    payload.update({f"payload_com[{i + 1}]": x for i, x in enumerate(d.payload_com)})
    armature = {f"armature[{i + 1}]": x for i, x in enumerate(d.armature)}
    required, optional = {}, {}
    (required if d.payload_mass > 0.0 else optional).update(payload)
    (required if d.armature != Ur10eDescription().armature else optional).update(armature)
    return required, optional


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


def twin_start_values(twin: TwinConfig, robot: RobotModel) -> dict:
    """Every FMU parameter that a twin file sets, for an FMU that *is* that twin on its
    own (``fmu build --twin``, for other FMI tools): the robot's payload and armature,
    friction on with its coefficients, the FMU's own delay and noise."""
    required, optional = robot_start_values(robot)
    sv = {**optional, **required}
    if twin.friction is not None:
        sv.update(friction_start_values(twin.friction))
    sv["delay"] = twin.delay
    if twin.noise is not None:
        sv.update(noise=True, noise_q_std=twin.noise.q_std, noise_v_std=twin.noise.v_std)
    return sv

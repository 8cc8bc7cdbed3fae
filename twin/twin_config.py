"""How the twin differs from the published UR10e: payload, armature, friction, actuation
delay and sensor noise, each optional.

The same configuration applies to every plant. Friction lives inside the plant (it must
be integrated with the dynamics: implicitly, by ``twin.friction.implicit_velocity``, in
the semi-implicit scheme); delay and noise are blocks of the co-simulation between
controller and plant (``twin.blocks``, where their one semantics is defined: the FMU's
own ``delay`` / ``noise`` parameters, for other FMI tools, mean the same), so the
recorded state is the true one and only the controller sees the noisy measurement.
``NoiseParams`` holds the noise defaults, the only copy of them.

Payload, armature and kinematics are the robot's own numbers (``robot_description``):
the plant simulates them and the controller's model carries them, as the teach
pendant's payload setting and the factory calibration tell the UR controller.
Friction, delay and noise are what the controller does not know.

A twin file (``--twin FILE``, TOML); a table turns its block on, its keys are optional
(but [payload] needs its mass, [armature] its values)::

    [payload]             # on the tool0 flange, a point mass
    mass = 2.5            # kg
    com = [0.0, 0.0, 0.05]  # m, in the tool0 frame
    [armature]            # reflected rotor inertia, replaces Ur10eDescription's 0.1 each
    values = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]  # kg m^2
    [kinematics]          # corrections to the published DH table (twin.model.DhDeltas)
    a = [0.0, 1e-4, -2e-4, 0.0, 0.0, 0.0]    # m per joint; d (m), alpha, theta, beta (rad)
    [friction]            # twin/friction.py's defaults for anything not given
    viscous = [8.0, 8.0, 4.0, 1.5, 1.5, 1.5]
    coulomb = [10.0, 10.0, 6.0, 2.0, 2.0, 2.0]
    compensation = true   # the UR controller cancels viscous_scale / coulomb_scale of it
    [delay]
    seconds = 0.004       # whole 2 ms control periods (check_delay_period)
    [noise]
    q_std = 2e-5          # rad
    v_std = 1e-3          # rad/s
    [uncertainty]         # what a calibration does not know (twin.uncertainty)
    delay_s = [0.004, 0.006]  # s; payload_kg, friction_scale, armature_scale too
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

from twin_cosim.twin.bounds import MAX_DELAY, MAX_PAYLOAD_KG, check_delay_period
from twin_cosim.twin.config_files import describe, flag, is_number, number, read_mapping, toml_dumps
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.uncertainty import Ranges

if TYPE_CHECKING:  # pinocchio is imported where a robot is built, not with a twin file
    from twin_cosim.twin.model import DhDeltas, Ur10eDescription

TABLES = ("payload", "armature", "kinematics", "friction", "delay", "noise", "uncertainty")
# Typo guards, far beyond any tool's centre of mass and any geared joint's rotor.
MAX_PAYLOAD_COM_M = 1.0
MAX_ARMATURE = 10.0  # kg m^2
FRICTION_VECTORS = ("viscous", "coulomb", "viscous_scale", "coulomb_scale")
IDEAL_TWIN_FILE = "# the ideal twin: no payload, armature, kinematics, friction, delay or noise\n"


@dataclass(frozen=True)
class NoiseParams:
    q_std: float = 2e-5
    v_std: float = 1e-3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            example = f"{f.name} = {f.default:g}"
            object.__setattr__(self, f.name, number(value, f"noise {f.name}", example))


@dataclass(frozen=True)
class PayloadParams:
    """A point mass on the flange: mass [kg], centre of mass in tool0 [m]."""

    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _payload_mass(self.mass, "payload mass")
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", _payload_com(self.com, "payload com"))


@dataclass(frozen=True)
class TwinConfig:
    friction: FrictionParams | None = None
    delay: float = 0.0
    noise: NoiseParams | None = None
    payload: PayloadParams | None = None
    armature: tuple[float, ...] | None = None
    kinematics: DhDeltas | None = None
    # What the twin does not know (twin.uncertainty.Ranges): the box tune --uncertainty
    # and robustness draw from; no part of the simulated twin itself.
    uncertainty: Ranges | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay", _delay_seconds(self.delay, "delay"))
        check_delay_period(self.delay, "twin")
        if self.armature is not None:
            object.__setattr__(self, "armature", _armature(self.armature, "armature values"))

    def robot_description(self, base: Ur10eDescription | None = None) -> Ur10eDescription:
        """``base`` (default: the published UR10e) with this twin's payload and armature."""
        from twin_cosim.twin.model import Ur10eDescription

        base = base if base is not None else Ur10eDescription()
        changes: dict = {}
        if self.payload is not None:
            changes.update(payload_mass=self.payload.mass, payload_com=self.payload.com)
        if self.armature is not None:
            changes["armature"] = self.armature
        if self.kinematics is not None:
            changes["dh_deltas"] = self.kinematics
        return replace(base, **changes) if changes else base

    def to_dict(self) -> dict:
        d: dict = {}
        if self.payload is not None:
            d["payload"] = {"mass": self.payload.mass, "com": list(self.payload.com)}
        if self.armature is not None:
            d["armature"] = {"values": list(self.armature)}
        if self.kinematics is not None:
            d["kinematics"] = {k: list(v) for k, v in asdict(self.kinematics).items()}
        if self.friction is not None:
            d["friction"] = {
                k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.friction).items()
            }
        if self.delay:
            d["delay"] = {"seconds": self.delay}
        if self.noise is not None:
            d["noise"] = asdict(self.noise)
        if self.uncertainty is not None:
            d["uncertainty"] = self.uncertainty.to_dict()
        return d

    def to_toml(self) -> str:
        """The twin file of this twin (``load_twin_config`` reads it back equal); lists on
        one line, and the compensated shares left out where compensation is off and they
        are the defaults (they would do nothing). The ideal twin's file is one comment: a
        file with nothing in it is refused as a truncated write."""
        d = self.to_dict()
        keys = d.get("friction")
        if keys is not None and not keys["compensation"]:
            for name in ("viscous_scale", "coulomb_scale"):
                if tuple(keys[name]) == _default(FrictionParams, name):
                    del keys[name]
        return toml_dumps(d) if d else IDEAL_TWIN_FILE

    @classmethod
    def from_dict(cls, d: dict, source: str = "twin config") -> TwinConfig:
        """Every key checked before use, so a misspelt or mistyped value is refused with
        one line naming ``source``, the table and the key; never guessed."""
        if not isinstance(d, dict):
            raise InputError(f"{source} must hold tables like [friction], [delay]")
        unknown = sorted(str(k) for k in set(d) - set(TABLES))
        if unknown:
            raise InputError(f"{source}: unknown table {unknown[0]!r}; use {', '.join(TABLES)}")
        friction = _friction(d["friction"], f"{source} [friction]") if "friction" in d else None
        noise = _noise(d["noise"], f"{source} [noise]") if "noise" in d else None
        delay = _delay_table(d["delay"], f"{source} [delay]") if "delay" in d else 0.0
        payload = _payload(d["payload"], f"{source} [payload]") if "payload" in d else None
        armature = (
            _armature_table(d["armature"], f"{source} [armature]") if "armature" in d else None
        )
        kinematics = (
            _kinematics(d["kinematics"], f"{source} [kinematics]") if "kinematics" in d else None
        )
        uncertainty = None
        if "uncertainty" in d:
            uncertainty = Ranges.from_dict(d["uncertainty"], f"{source} [uncertainty]")
        return cls(friction, delay, noise, payload, armature, kinematics, uncertainty)


def _payload_mass(value: object, where: str) -> float:
    return check_payload_mass(number(value, where, "mass = 2.5"), where)


def check_payload_mass(mass: float, where: str) -> float:
    """A payload mass [kg] of at most ``MAX_PAYLOAD_KG`` (finite, >= 0), as every
    command takes it; ``where`` names the flag or the file's key in the error."""
    if not (is_number(mass) and 0.0 <= mass <= MAX_PAYLOAD_KG):
        raise InputError(
            f"{where} must be a number of kg in [0, {MAX_PAYLOAD_KG:g}] (twice the UR10e's "
            f"rated 12.5 kg; the arm cannot hold more stretched out), got {mass!r}"
        )
    return float(mass)


def _payload_com(value: object, where: str) -> tuple[float, float, float]:
    example = "com = [0.0, 0.0, 0.05]"
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise InputError(
            f"{where} must be a list of 3 numbers (m, tool0 frame), got {describe(value)}; "
            f"write e.g. {example}"
        )
    com = tuple(number(x, f"{where}[{i}]", example, minimum=-math.inf) for i, x in enumerate(value))
    if max(map(abs, com)) > MAX_PAYLOAD_COM_M:
        raise InputError(
            f"{where} must be within {MAX_PAYLOAD_COM_M:g} m of the flange (metres, not mm?), "
            f"got {list(value)!r}"
        )
    return com


def _payload(table: object, where: str) -> PayloadParams:
    _known(table, where, {"mass", "com"})
    if "mass" not in table:
        raise InputError(f"{where} needs mass (kg), e.g. mass = 2.5; or leave the table out")
    com = _payload_com(table["com"], f"{where} com") if "com" in table else (0.0, 0.0, 0.0)
    return PayloadParams(_payload_mass(table["mass"], f"{where} mass"), com)


def _armature(value: object, where: str) -> tuple[float, ...]:
    from twin_cosim.twin.model import Ur10eDescription

    values = _six_numbers(value, where, Ur10eDescription().armature)
    if max(values) > MAX_ARMATURE:
        raise InputError(
            f"{where} must be at most {MAX_ARMATURE:g} kg m^2 per joint, got {list(value)!r}"
        )
    return values


def _kinematics(table: object, where: str) -> DhDeltas:
    """Each row of DH corrections optional (zeros), signed, six numbers."""
    from twin_cosim.twin.model import DhDeltas

    checked: dict = {}
    for name, value in _known(table, where, _names(DhDeltas)).items():
        key, example = f"{where} {name}", f"{name} = [0.0, 1e-4, 0.0, 0.0, 0.0, 0.0]"
        if not isinstance(value, (list, tuple)) or len(value) != 6:
            raise InputError(
                f"{key} must be a list of 6 numbers, one per joint, got {describe(value)}; "
                f"write e.g. {example}"
            )
        checked[name] = tuple(
            number(x, f"{key}[{i}]", example, minimum=-math.inf) for i, x in enumerate(value)
        )
    if not checked:
        raise InputError(f"{where} needs at least one of {', '.join(DhDeltas.NAMES)}")
    try:
        return DhDeltas(**checked)
    except ValueError as e:  # the bounds: a correction, not another arm
        raise InputError(f"{where}: {e}") from None


def _armature_table(table: object, where: str) -> tuple[float, ...]:
    _known(table, where, {"values"})
    if "values" not in table:
        raise InputError(
            f"{where} needs values (6 numbers, kg m^2), e.g. values = [0.1, 0.1, 0.1, 0.1, "
            "0.1, 0.1]; or leave the table out"
        )
    return _armature(table["values"], f"{where} values")


def _delay_seconds(value: object, where: str) -> float:
    seconds = number(value, where, "seconds = 0.004")
    if seconds > MAX_DELAY:
        raise InputError(f"{where} must be at most {MAX_DELAY:g} s, got {value!r}")
    return seconds


def _delay_table(table: object, where: str) -> float:
    if is_number(table):  # `delay = 0.004`, the short form of the table
        seconds = _delay_seconds(table, where)
        check_delay_period(seconds, where)
        return seconds
    if not isinstance(table, dict):
        raise InputError(
            f"{where} must be a table like seconds = 0.004 (or a number), got {describe(table)}"
        )
    _known(table, where, {"seconds"})
    if "seconds" not in table:
        # An empty [delay] table would turn the block "on" with no delay at all.
        raise InputError(f"{where} needs seconds, e.g. seconds = 0.004; or leave the table out")
    seconds = _delay_seconds(table["seconds"], f"{where} seconds")
    check_delay_period(seconds, f"{where} seconds")
    return seconds


def _noise(table: object, where: str) -> NoiseParams:
    checked = {
        name: number(value, f"{where} {name}", f"{name} = {_default(NoiseParams, name):g}")
        for name, value in _known(table, where, _names(NoiseParams)).items()
    }
    return NoiseParams(**checked)


def _friction(table: object, where: str) -> FrictionParams:
    checked: dict = {}
    for name, value in _known(table, where, _names(FrictionParams)).items():
        key = f"{where} {name}"
        if name in FRICTION_VECTORS:
            checked[name] = _six_numbers(value, key, _default(FrictionParams, name))
        elif name == "compensation":
            checked[name] = flag(value, key, "compensation = true")
        else:  # smoothing: a tanh width, so 0 would be a step
            checked[name] = number(value, key, "smoothing = 1e-3")
            if checked[name] <= 0.0:
                raise InputError(
                    f"{key} must be > 0 rad/s, got {value!r}; write e.g. smoothing = 1e-3"
                )
    return FrictionParams(**checked)


def _six_numbers(value: object, where: str, default: tuple) -> tuple[float, ...]:
    example = f"{where.rsplit(' ', 1)[-1]} = [{', '.join(f'{x:g}' for x in default)}]"
    if not isinstance(value, (list, tuple)) or len(value) != 6:
        raise InputError(
            f"{where} must be a list of 6 numbers, one per joint, got {describe(value)}; "
            f"write e.g. {example}"
        )
    return tuple(number(x, f"{where}[{i}]", example) for i, x in enumerate(value))


def _names(cls: type) -> set[str]:
    return {f.name for f in fields(cls)}


def _default(cls: type, name: str) -> object:
    return next(f.default for f in fields(cls) if f.name == name)


def _known(table: object, where: str, allowed: set[str]) -> dict:
    if not isinstance(table, dict):
        raise InputError(f"{where} must be a table of keys, got {describe(table)}")
    bad = sorted(str(k) for k in set(table) - allowed)
    if bad:
        raise InputError(f"{where}: unknown key {bad[0]!r}; known: {', '.join(sorted(allowed))}")
    return dict(table)


def load_twin_config(path: str | Path) -> TwinConfig:
    """A twin file (TOML, or YAML/JSON by extension)."""
    return TwinConfig.from_dict(read_mapping(path, "twin file"), source=f"twin file {str(path)!r}")

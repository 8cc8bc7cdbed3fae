"""How realistic the twin is: friction, actuation delay and sensor noise, each optional.

The same configuration applies to every plant. Friction lives inside the plant (it must
be integrated with the dynamics: implicitly, by ``twin.friction.implicit_velocity``, in
the semi-implicit scheme); delay and noise are blocks of the co-simulation between
controller and plant (``twin.blocks``, where their one semantics is defined: the FMU's
own ``delay`` / ``noise`` parameters, for other FMI tools, mean the same), so the
recorded state is the true one and only the controller sees the noisy measurement.
``NoiseParams`` holds the noise defaults, the only copy of them.

A twin file (``--twin FILE``, TOML); a table turns its block on, its keys are optional::

    [friction]            # twin/friction.py's defaults for anything not given
    viscous = [8.0, 8.0, 4.0, 1.5, 1.5, 1.5]
    coulomb = [10.0, 10.0, 6.0, 2.0, 2.0, 2.0]
    compensation = true   # the UR controller cancels viscous_scale / coulomb_scale of it
    [delay]
    seconds = 0.004       # shifts the command by round(seconds / period) periods
    [noise]
    q_std = 2e-5          # rad
    v_std = 1e-3          # rad/s
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

from twin.config_files import describe, flag, is_number, number, read_mapping
from twin.friction import FrictionParams
from twin.outcome import InputError

TABLES = ("friction", "delay", "noise")
MAX_DELAY = 1.0  # s: anything longer is a typo (ms for s), not an actuator
FRICTION_VECTORS = ("viscous", "coulomb", "viscous_scale", "coulomb_scale")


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
class TwinConfig:
    friction: FrictionParams | None = None
    delay: float = 0.0
    noise: NoiseParams | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay", _delay_seconds(self.delay, "delay"))

    @property
    def ideal(self) -> bool:
        return self.friction is None and self.delay == 0.0 and self.noise is None

    def to_dict(self) -> dict:
        d: dict = {}
        if self.friction is not None:
            d["friction"] = {
                k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.friction).items()
            }
        if self.delay:
            d["delay"] = {"seconds": self.delay}
        if self.noise is not None:
            d["noise"] = asdict(self.noise)
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "twin config") -> TwinConfig:
        """Every key checked before use, so a misspelt or mistyped value is refused with
        one line naming ``source``, the table and the key; never guessed."""
        if not isinstance(d, dict):
            raise InputError(f"{source} must hold tables [friction], [delay], [noise]")
        unknown = sorted(str(k) for k in set(d) - set(TABLES))
        if unknown:
            raise InputError(f"{source}: unknown table {unknown[0]!r}; use friction, delay, noise")
        friction = _friction(d["friction"], f"{source} [friction]") if "friction" in d else None
        noise = _noise(d["noise"], f"{source} [noise]") if "noise" in d else None
        delay = _delay_table(d["delay"], f"{source} [delay]") if "delay" in d else 0.0
        return cls(friction=friction, delay=delay, noise=noise)


def _delay_seconds(value: object, where: str) -> float:
    seconds = number(value, where, "seconds = 0.004")
    if seconds > MAX_DELAY:
        raise InputError(f"{where} must be at most {MAX_DELAY:g} s, got {value!r}")
    return seconds


def _delay_table(table: object, where: str) -> float:
    if is_number(table):  # `delay = 0.004`, the short form of the table
        return _delay_seconds(table, where)
    if not isinstance(table, dict):
        raise InputError(
            f"{where} must be a table like seconds = 0.004 (or a number), got {describe(table)}"
        )
    _known(table, where, {"seconds"})
    if "seconds" not in table:
        # An empty [delay] table would turn the block "on" with no delay at all.
        raise InputError(f"{where} needs seconds, e.g. seconds = 0.004; or leave the table out")
    return _delay_seconds(table["seconds"], f"{where} seconds")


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

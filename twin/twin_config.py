"""How realistic the twin is: friction, actuation delay and sensor noise, each optional.

The same configuration applies to every plant. Friction lives inside the plant (it must
be integrated with the dynamics: implicitly in the semi-implicit scheme); delay and noise
are blocks of the co-simulation between controller and plant (``twin.blocks``), so the
recorded state is the true one and only the controller sees the noisy measurement.

A twin file (``--twin FILE``, TOML); a table turns its block on, its keys are optional::

    [friction]            # twin/friction.py's defaults for anything not given
    viscous = [8.0, 8.0, 4.0, 1.5, 1.5, 1.5]
    coulomb = [10.0, 10.0, 6.0, 2.0, 2.0, 2.0]
    compensation = true   # the UR controller cancels viscous_scale / coulomb_scale of it
    [delay]
    seconds = 0.004       # command applied this long after it was computed
    [noise]
    q_std = 2e-5          # rad
    v_std = 1e-3          # rad/s
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from twin.config_files import read_mapping
from twin.friction import FrictionParams


@dataclass(frozen=True)
class NoiseParams:
    q_std: float = 2e-5
    v_std: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("q_std", "v_std"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"noise {name} must be a number >= 0, got {v!r}")


@dataclass(frozen=True)
class TwinConfig:
    friction: FrictionParams | None = None
    delay: float = 0.0
    noise: NoiseParams | None = None

    def __post_init__(self) -> None:
        if not (
            isinstance(self.delay, (int, float))
            and math.isfinite(self.delay)
            and 0 <= self.delay <= 1
        ):
            raise ValueError(f"delay must be in [0, 1] s, got {self.delay!r}")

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
        unknown = sorted(set(d) - {"friction", "delay", "noise"})
        if unknown:
            raise ValueError(f"{source}: unknown table {unknown[0]!r}; use friction, delay, noise")
        try:
            friction = noise = None
            if "friction" in d:
                friction = FrictionParams(
                    **_known(d["friction"], FrictionParams, f"{source} [friction]")
                )
            if "noise" in d:
                noise = NoiseParams(**_known(d["noise"], NoiseParams, f"{source} [noise]"))
            delay = 0.0
            if "delay" in d:
                delay_tab = d["delay"]
                if isinstance(delay_tab, dict):
                    _known(delay_tab, None, f"{source} [delay]", {"seconds"})
                    delay = delay_tab.get("seconds", 0.0)
                else:
                    delay = delay_tab
            return cls(friction=friction, delay=float(delay), noise=noise)
        except (TypeError, ValueError) as e:
            msg = str(e)
            raise ValueError(msg if msg.startswith(source) else f"{source}: {msg}") from None


def _known(table: object, cls, where: str, names: set[str] | None = None) -> dict:
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table")
    allowed = names if names is not None else {f.name for f in fields(cls)}
    bad = sorted(set(table) - allowed)
    if bad:
        raise ValueError(f"{where}: unknown key {bad[0]!r}; known: {', '.join(sorted(allowed))}")
    return dict(table)


def load_twin_config(path: str | Path) -> TwinConfig:
    """A twin file (TOML, or YAML/JSON by extension)."""
    return TwinConfig.from_dict(read_mapping(path, "twin file"), source=f"twin file {str(path)!r}")

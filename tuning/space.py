"""The tuned parameter space: the paper's 12 values on a log scale, with bounds.

Bounds sit around the defaults (1 for gains, the paper's Table I for weights) and contain
the paper's optimised values (its Tables I and II: e.g. Kp 28.7, Kp_c z 89.2) with room on
both sides. The two barrier weights stay fixed at their defaults, as in the paper.
Optimisers work in the unit cube: u = (log x - log lo) / (log hi - log lo).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin_cosim.controller.params import MpcParams
from twin_cosim.twin.config_files import read_mapping
from twin_cosim.twin.outcome import InputError


class SpaceError(InputError):
    """Bad bounds (a file or values): exit 2, one line."""


# name, lower, upper: 12 entries in the order of MpcParams.theta().
DEFAULT_BOUNDS: tuple[tuple[str, float, float], ...] = (
    ("w_pos", 1e3, 1e6),
    ("w_rot", 1e-6, 1e4),
    ("w_tau", 1e-4, 1e-1),
    ("w_v", 1e-5, 1e-1),
    ("Kp", 1e-2, 1e3),
    ("Kd", 1e-2, 2e1),
    ("Kp_c_x", 1e-1, 1e4),
    ("Kp_c_y", 1e-1, 1e4),
    ("Kp_c_z", 1e-1, 1e4),
    ("Kd_c_x", 1e-2, 1e3),
    ("Kd_c_y", 1e-2, 1e3),
    ("Kd_c_z", 1e-2, 1e3),
)
NAMES = tuple(b[0] for b in DEFAULT_BOUNDS)


@dataclass(frozen=True)
class ParameterSpace:
    lower: tuple[float, ...] = tuple(b[1] for b in DEFAULT_BOUNDS)
    upper: tuple[float, ...] = tuple(b[2] for b in DEFAULT_BOUNDS)
    fixed: MpcParams = field(default_factory=MpcParams)  # supplies w_lim_tau, w_lim_x

    def __post_init__(self) -> None:
        if len(self.lower) != 12 or len(self.upper) != 12:
            raise SpaceError("the parameter space has 12 bounds")
        for name, lo, hi in zip(NAMES, self.lower, self.upper):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo > 0):
                raise SpaceError(
                    f"bounds of {name} must be finite and > 0 (log scale), got [{lo}, {hi}]"
                )
            if not lo < hi:
                raise SpaceError(
                    f"bounds of {name} are inverted or empty: [{lo}, {hi}]; give [low, high]"
                )

    @property
    def dim(self) -> int:
        return 12

    def to_unit(self, theta: np.ndarray) -> np.ndarray:
        lo, hi = np.log(self.lower), np.log(self.upper)
        return (np.log(np.asarray(theta, dtype=float)) - lo) / (hi - lo)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        lo, hi = np.log(self.lower), np.log(self.upper)
        return np.exp(lo + np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * (hi - lo))

    def params(self, u: np.ndarray) -> MpcParams:
        return MpcParams.from_theta(self.from_unit(u), base=self.fixed)

    def contains(self, theta: np.ndarray) -> bool:
        t = np.asarray(theta)
        return bool(np.all(t >= np.array(self.lower)) and np.all(t <= np.array(self.upper)))

    def to_dict(self) -> dict:
        return {n: [lo, hi] for n, lo, hi in zip(NAMES, self.lower, self.upper)}

    @classmethod
    def from_dict(cls, d: dict) -> ParameterSpace:
        unknown = sorted(set(d) - set(NAMES))
        if unknown:
            raise SpaceError(
                f"unknown parameter {unknown[0]!r} in bounds; known: {', '.join(NAMES)}"
            )
        lower, upper = [], []
        for name, lo, hi in DEFAULT_BOUNDS:
            pair = d.get(name, [lo, hi])
            if not (isinstance(pair, (list, tuple)) and len(pair) == 2):
                raise SpaceError(f"bounds of {name} must be [low, high], got {pair!r}")
            try:
                lower.append(float(pair[0]))
                upper.append(float(pair[1]))
            except (TypeError, ValueError):
                raise SpaceError(f"bounds of {name} must be numbers, got {pair!r}") from None
        return cls(tuple(lower), tuple(upper))


def load_space(path: str | Path) -> ParameterSpace:
    """Bounds file (TOML, or YAML/JSON): ``name = [low, high]`` for any of the 12 names."""
    try:
        data = read_mapping(path, "bounds file")
    except ValueError as e:
        raise SpaceError(str(e)) from None
    return ParameterSpace.from_dict(data)


# The largest seed a study or a robustness check takes. A study seeds torch (64 bits),
# JAX's PRNGKey (a C long) and, through Ax's Client, NumPy's legacy generator (32 bits)
# with its seed plus the number of trials so far: 2**31 - 1 leaves 2**31 trials of room
# under the narrowest of them (a seed of 1e20 failed at the first fit, inside torch).
MAX_SEED = 2**31 - 1
SEED_RANGE = f"an integer in [0, {MAX_SEED}] (2**31 - 1: what NumPy, torch and JAX all take)"


def check_seed(seed: object, what: str = "--seed") -> int:
    """``seed`` if it is one every random generator of a study takes (``MAX_SEED``);
    InputError naming ``what`` otherwise."""
    import numbers

    if (
        isinstance(seed, bool)
        or not isinstance(seed, numbers.Integral)
        or not (0 <= seed <= MAX_SEED)
    ):
        example = f"; e.g. {what} 0" if what.startswith("--") else ""
        raise InputError(f"{what} must be {SEED_RANGE}, got {seed!r}{example}")
    return int(seed)


def latin_hypercube(n: int, dim: int, seed: int) -> np.ndarray:
    """n points in [0, 1]^dim; the same seed gives the same design for every method."""
    from scipy.stats import qmc

    return qmc.LatinHypercube(d=dim, seed=np.random.default_rng(seed)).random(n)

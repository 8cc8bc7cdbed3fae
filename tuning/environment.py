"""The twin's uncertainty as environmental inputs of a study (Cakmak et al., "Bayesian
Optimization of Risk Measures", NeurIPS 2020).

The robot differs from the twin in quantities a calibration knows only to a range:
the payload, the joint friction, the actuation delay, the armature (``robustness``'s
factors and ranges). A study with a ``TwinUncertainty`` simulates each trial on one
twin drawn from those ranges (w, in the unit cube of the four factors; the delay in whole
2 ms periods), its GPs take (x, w) as inputs, and the acquisition maximises a risk
measure of the feasibility-weighted objective over a fixed set of ``n_w`` twins (BoTorch's
``AppendFeatures`` and ``CVaR``): the expected value over the worst ``1 - alpha`` of
them. One simulation per trial, as a nominal study.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin_cosim.controller.run_config import FEEDBACK_RATE
from twin_cosim.tuning.robustness import (
    DEFAULT_RANGES,
    FACTORS,
    LOG_UNIFORM,
    Ranges,
    _factor,
    apply_factors,
)
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import TwinConfig


def _unit(name: str, lo: float, hi: float, value: float) -> float:
    """The unit coordinate of one factor's value (``_factor``'s inverse; a delay at the
    middle of its period's share of the cube)."""
    if hi == lo:
        return 0.5
    if name == "delay_s":
        p_lo, p_hi = round(lo * FEEDBACK_RATE), round(hi * FEEDBACK_RATE)
        k = min(max(round(value * FEEDBACK_RATE) - p_lo, 0), p_hi - p_lo)
        return (k + 0.5) / (p_hi - p_lo + 1)
    if name in LOG_UNIFORM:
        u = math.log(value / lo) / math.log(hi / lo)
    else:
        u = (value - lo) / (hi - lo)
    return min(max(u, 0.0), 1.0)


@dataclass(frozen=True)
class RiskSet:
    """The risk measure over a study's environmental inputs w (unit coordinates): CVaR
    at ``alpha`` over ``n_w`` values of w, a scrambled Sobol set from the study's seed;
    ``dim`` of them (a subclass says what they are)."""

    alpha: float = 0.75
    n_w: int = 8

    def __post_init__(self) -> None:
        if not (isinstance(self.alpha, (int, float)) and 0.0 <= self.alpha < 1.0):
            raise InputError(f"risk alpha must be in [0, 1), got {self.alpha!r}")
        n = self.n_w
        if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 256:
            raise InputError(f"the risk set must have 2 to 256 twins, got {n!r}")

    dim = 1

    def sobol(self, n: int, seed: int, skip: int = 0) -> np.ndarray:
        """Points ``skip`` .. ``skip + n - 1`` of the scrambled Sobol sequence of ``seed``
        over w's cube: the same points for the same arguments (a trial's w)."""
        from scipy.stats import qmc

        engine = qmc.Sobol(d=self.dim, scramble=True, seed=np.random.default_rng(seed))
        if skip:
            engine.fast_forward(skip)
        return engine.random(n)

    def risk_set(self, seed: int) -> np.ndarray:
        """The ``n_w`` values of w the risk measure is taken over (not the trials')."""
        return self.sobol(self.n_w, seed + 1)

    def nominal(self, base: object = None) -> np.ndarray:
        """The w of the nominal case (the reference trial's)."""
        return np.full(self.dim, 0.5)

    def to_dict(self) -> dict:
        return {"alpha": self.alpha, "n_w": self.n_w}


@dataclass(frozen=True)
class TwinUncertainty(RiskSet):
    """w: the twin's four factors (``FACTORS``) within ``ranges``."""

    ranges: Ranges = field(default_factory=lambda: DEFAULT_RANGES)
    dim = len(FACTORS)

    def factors(self, w: np.ndarray) -> dict[str, float]:
        """The factors at unit coordinates ``w``."""
        return {n: _factor(n, *getattr(self.ranges, n), float(u)) for n, u in zip(FACTORS, w)}

    def unit(self, factors: dict[str, float]) -> np.ndarray:
        """The unit coordinates of ``factors``."""
        return np.array([_unit(n, *getattr(self.ranges, n), float(factors[n])) for n in FACTORS])

    def nominal(self, base: TwinConfig | None = None) -> np.ndarray:
        """The w of ``base`` itself (the fidelity's twin: the reference trial's)."""
        from twin_cosim.tuning.robustness import nominal_twin

        return self.unit(nominal_twin(base if base is not None else TwinConfig()).factors)

    def twin(self, base: TwinConfig, w: np.ndarray) -> TwinConfig:
        return apply_factors(base, self.factors(w))

    def to_dict(self) -> dict:
        return {**super().to_dict(), "ranges": self.ranges.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> TwinUncertainty:
        return cls(float(d["alpha"]), int(d["n_w"]), Ranges.from_dict(d["ranges"]))

"""Joint friction: the model every plant implements, and its parameters.

Per joint i, the friction torque acting on the arm is

    tau_f,i(v) = -(1 - s_v,i) b_v,i v_i - (1 - s_c,i) b_c,i tanh(v_i / v_eps)

with viscous b_v [N m s/rad], Coulomb b_c [N m] smoothed over v_eps [rad/s], and the UR
controller's friction-compensation scales s_v, s_c of ``directTorque`` (the controller
cancels that fraction of the friction; 0 when compensation is off). Plants integrate it
implicitly (the damping enters the velocity update's matrix), so viscous coefficients up
to 20 N m s/rad stay stable at millisecond steps on the light wrist links.

The default coefficients are plausible values for a UR10e-sized arm, not measured ones:
``twin-cosim validate`` calibrates them from robot logs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ur_rtde's RTDEControlInterface.directTorque defaults.
UR_VISCOUS_SCALE = (0.9, 0.9, 0.8, 0.9, 0.9, 0.9)
UR_COULOMB_SCALE = (0.8, 0.8, 0.7, 0.8, 0.8, 0.8)


@dataclass(frozen=True)
class FrictionParams:
    viscous: tuple[float, ...] = (8.0, 8.0, 4.0, 1.5, 1.5, 1.5)
    coulomb: tuple[float, ...] = (10.0, 10.0, 6.0, 2.0, 2.0, 2.0)
    smoothing: float = 1e-3
    compensation: bool = True
    viscous_scale: tuple[float, ...] = UR_VISCOUS_SCALE
    coulomb_scale: tuple[float, ...] = UR_COULOMB_SCALE

    def __post_init__(self) -> None:
        for name in ("viscous", "coulomb", "viscous_scale", "coulomb_scale"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (6,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"friction {name} must be 6 finite numbers >= 0, got {v.tolist()}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not self.smoothing > 0:
            raise ValueError(f"friction smoothing must be > 0 rad/s, got {self.smoothing}")

    def effective(self) -> tuple[np.ndarray, np.ndarray]:
        """Net viscous and Coulomb coefficients after the controller's compensation."""
        bv, bc = np.array(self.viscous), np.array(self.coulomb)
        if self.compensation:
            bv = bv * (1.0 - np.array(self.viscous_scale))
            bc = bc * (1.0 - np.array(self.coulomb_scale))
        return bv, bc

    def torque(self, v: np.ndarray) -> np.ndarray:
        bv, bc = self.effective()
        return -bv * v - bc * np.tanh(v / self.smoothing)

    def damping(self, v: np.ndarray) -> np.ndarray:
        """d(-tau_f)/dv: the diagonal an implicit velocity update adds to M / h."""
        bv, bc = self.effective()
        return bv + bc / self.smoothing * (1.0 - np.tanh(v / self.smoothing) ** 2)

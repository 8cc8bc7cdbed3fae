"""Calibration of what the twin cannot know from Universal Robots' published numbers:
payload (mass and centre of mass), per-joint armature, viscous and Coulomb friction, and
the actuation delay, from one log.

The joint torque is linear in all but the delay (Pinocchio's joint-torque regressor):

    tau_log(t - d) = RNEA_links(q, v, a) + Y_6(q, v, a) pi_payload + diag(a) armature
                     + diag(v) viscous + diag(tanh(v / v_eps)) coulomb

RNEA_links is the published arm without payload or armature; Y_6 the regressor's columns
of the last link, whose 10 inertial parameters (mass, first moments, inertia at the
joint origin) the payload adds to. Least squares on the first ``train_fraction`` of the
log for each time shift of the logged torque over 0-50 ms, in half samples (halves
interpolated); the shift of least residual is the delay, less half a period: the
acceleration filter (``checks.accelerations``, Savitzky-Golay, centred) reads a command
held for one period half a period late. Rows of a joint slower than 0.05 rad/s are left
out of the fit (the shape of Coulomb friction near zero speed is the least known part).
Standard errors from the residual's variance, as if the residuals were independent (the
filter correlates them: read them as lower bounds). A parameter whose standard error
exceeds a fifth of its value and an absolute floor is reported as not identifiable from
this log (too little excitation). The held-back rest
of the log gives the residual before (the twin as given) and after.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.model import RobotModel, Ur10eDescription
from twin_cosim.twin.outcome import InputError
from twin_cosim.validation.checks import (
    CURRENT_TORQUE,
    MAX_SHIFT_S,
    accelerations,
    after_stretch_starts,
    delay_for_shift,
    inverse_dynamics,
    sample_period,
    shift_for_delay,
    shifted,
)
from twin_cosim.validation.logs import RobotLog

# What the inverse dynamics identify; kinematics (DH deltas, from the TCP pose) is
# validation.kinematics_fit's, asked for by name only.
DYNAMIC_TARGETS = ("payload", "armature", "friction", "delay")
TARGETS = (*DYNAMIC_TARGETS, "kinematics")
ALL_TARGETS = ",".join(DYNAMIC_TARGETS)  # --calibrate without a list
DEFAULT_TARGETS = DYNAMIC_TARGETS
NEEDS = ("actual_q", "actual_qd", "target_moment")
# Below these standard errors a parameter counts as identified whatever its value.
FLOORS = {"mass": 0.05, "com": 0.005, "armature": 0.005, "viscous": 0.1, "coulomb": 0.1}
MAX_ROWS = 100_000
V_MIN = 0.05  # rad/s: slower rows of a joint are left out of the fit (see calibrate)


@dataclass(frozen=True)
class Estimate:
    value: float
    std_error: float
    identifiable: bool

    def to_dict(self) -> dict:
        se = self.std_error if np.isfinite(self.std_error) else None  # JSON has no inf
        return {"value": self.value, "std_error": se, "identifiable": self.identifiable}


def check_targets(targets: tuple[str, ...], torque: str) -> None:
    """The delay is seen only in the commanded torque, not in the current that acts now."""
    if torque == CURRENT_TORQUE and "delay" in targets:
        raise InputError(
            "--calibrate delay needs the commanded torque: the motor current acts now, "
            "with no delay to see; drop delay, or use --torque target_moment"
        )


def parse_targets(text: str) -> tuple[str, ...]:
    """``payload,friction`` -> ("payload", "friction"); InputError naming a bad one."""
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in names if t not in TARGETS]
    if bad or not names:
        raise InputError(
            f"--calibrate: unknown target {bad[0] if bad else text!r}; choose from "
            f"{','.join(TARGETS)}"
        )
    return names


def _columns(robot: RobotModel, q, v, a, eps: float, targets) -> tuple[np.ndarray, list[str]]:
    """The regressor rows (6 per sample) of the targets' parameters, and their names."""
    model, data = robot.model, robot.create_data()
    n = len(q)
    blocks, names = [], []
    if "payload" in targets:
        Y = np.empty((n, 6, 10))
        for i in range(n):
            Y[i] = pin.computeJointTorqueRegressor(model, data, q[i], v[i], a[i])[:, 50:60]
        blocks.append(Y)
        names += ["m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz"]
    eye = np.eye(6)
    if "armature" in targets:
        blocks.append(a[:, :, None] * eye)
        names += [f"armature_{j}" for j in range(6)]
    if "friction" in targets:
        blocks.append(v[:, :, None] * eye)
        blocks.append(np.tanh(v / eps)[:, :, None] * eye)
        names += [f"viscous_{j}" for j in range(6)] + [f"coulomb_{j}" for j in range(6)]
    if not blocks:  # the delay alone: nothing linear to fit
        return np.zeros((n * 6, 0)), names
    return np.concatenate(blocks, axis=2).reshape(n * 6, -1), names


def _lstsq(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(x, RSS, standard errors); a parameter the data cannot separate from the others (a
    column of zeros, or one on a direction of the null space) gets an infinite one."""
    if A.shape[1] == 0:
        return np.zeros(0), float(b @ b), np.zeros(0)
    # Columns scaled to unit norm: the parameters span kg to kg m^2.
    scale = np.linalg.norm(A, axis=0)
    dead = scale == 0
    scale[dead] = 1.0
    As = A / scale
    x, *_ = np.linalg.lstsq(As, b, rcond=None)
    r = b - As @ x
    rss = float(r @ r)
    _, sv, vt = np.linalg.svd(As, full_matrices=False)
    null = vt[sv < 1e-8 * sv.max()]
    dof = max(1, len(b) - A.shape[1])
    se = np.sqrt(np.diag(rss / dof * np.linalg.pinv(As.T @ As))) / scale
    se[dead | (np.abs(null) > 1e-3).any(axis=0)] = np.inf
    return x / scale, rss, se


def calibrate(
    log: RobotLog,
    twin_description: Ur10eDescription,
    twin_friction: FrictionParams | None,
    targets: tuple[str, ...] = DEFAULT_TARGETS,
    train_fraction: float = 0.7,
    twin_delay: float = 0.0,
    torque: str = "target_moment",
) -> dict:
    """The estimates of ``targets`` (what is not a target is taken from the twin as
    given: its description, friction and delay), with the held-back residual.
    ``torque``: the log's torque column (``checks.CURRENT_TORQUE``: the motor current
    as a torque, which acts now: no delay to fit)."""
    needs = (*NEEDS[:2], torque)
    missing = [c for c in needs if not log.has(c)]
    if missing:
        raise InputError(
            f"log {str(log.path)!r}: --calibrate needs {', '.join(needs)}; it has no "
            f"{', '.join(missing)}"
        )
    check_targets(targets, torque)
    if not 0.1 <= train_fraction <= 0.9:
        raise InputError(f"--train-fraction must be in [0.1, 0.9], got {train_fraction:g}")
    eps = (twin_friction or FrictionParams()).smoothing
    t, q, v, tau = log.t, log.get("actual_q"), log.get("actual_qd"), log.get(torque)
    a = accelerations(t, v)
    period = sample_period(t)
    # The shifts tried, in half samples: a search when the delay is a target, else the
    # twin's own delay (``twin_delay``).
    if "delay" in targets:
        shifts = [k / 2 for k in range(2 * round(MAX_SHIFT_S / period) + 1)]
    else:
        shifts = [shift_for_delay(twin_delay, period)]
    ok = np.isfinite(a).all(axis=1) & after_stretch_starts(t, int(np.ceil(max(shifts))) + 1)
    idx = np.flatnonzero(ok)
    if len(idx) < 200:
        raise InputError(
            f"log {str(log.path)!r}: {len(idx)} usable samples; calibration needs a few "
            "seconds of motion without gaps"
        )
    split = int(len(idx) * train_fraction)
    train, test = idx[:split], idx[split:]
    train = train[:: max(1, -(-len(train) // MAX_ROWS))]
    # The published arm alone: the targets are what is added to it.
    bare = _bare(twin_description).build()
    fixed = _fixed_model(twin_description, twin_friction, targets, bare)
    A, names = _columns(bare, q[train], v[train], a[train], eps, targets)
    links = inverse_dynamics(bare, q[train], v[train], a[train]) + fixed(
        q[train], v[train], a[train]
    )
    # Rows of a joint moving slower than V_MIN are left out: there the Coulomb law's shape
    # (its smoothing) is the least known part of friction, and its misfit would bias the
    # rest (6-13% on the viscous terms and 2 ms on the delay, measured on generated logs).
    rows = (np.abs(v[train]) >= V_MIN).reshape(-1)
    fits = [_lstsq(A[rows], (shifted(tau, train, sh) - links).reshape(-1)[rows]) for sh in shifts]
    best = int(np.argmin([f[1] for f in fits]))
    shift = shifts[best]
    x, _, se = fits[best]
    est = dict(zip(names, zip(x, se)))
    result = {
        "targets": list(targets),
        "train_fraction": train_fraction,
        "friction_smoothing": eps,
    }
    result.update(_report(est, bare, targets))
    if "delay" in targets:
        result["delay_s"] = {
            "value": delay_for_shift(shift, period),
            "best_shift_samples": shift,
            "resolution_s": period / 2,
        }
    twin_shift = shift_for_delay(twin_delay, period)
    result["held_back"] = _held_back(
        q, v, a, tau, test, twin_description, twin_friction, bare, fixed, x, eps, targets,
        shift, twin_shift,
    )  # fmt: skip
    return result


def _bare(desc: Ur10eDescription) -> Ur10eDescription:
    """The twin's arm (its geometry, gravity) without what calibration adds to it: no
    payload, no armature."""
    return replace(
        desc, payload_mass=0.0, payload_com=(0.0, 0.0, 0.0), payload_inertia=(0.0,) * 6,
        armature=(0.0,) * 6,
    )  # fmt: skip


def _fixed_model(
    desc: Ur10eDescription, friction: FrictionParams | None, targets, bare: RobotModel
):
    """The torque of what is not calibrated, taken from the twin as given, over the bare
    arm's (``bare``: no payload, no armature)."""
    loaded = None
    if "payload" not in targets and desc.payload_mass > 0:
        loaded = replace(
            _bare(desc), payload_mass=desc.payload_mass, payload_com=desc.payload_com,
            payload_inertia=desc.payload_inertia,
        ).build()  # fmt: skip

    def torque(q, v, a) -> np.ndarray:
        out = np.zeros_like(v)
        if "armature" not in targets:
            out += a * np.asarray(desc.armature)
        if "friction" not in targets and friction is not None:
            out -= friction.torque(v)
        if loaded is not None:
            out += inverse_dynamics(loaded, q, v, a) - inverse_dynamics(bare, q, v, a)
        return out

    return torque


def _est(value: float, se: float, floor: float) -> Estimate:
    ok = bool(np.isfinite(se) and (se < floor or se < 0.2 * abs(value)))
    return Estimate(float(value), float(se), ok)


def _report(est: dict, bare: RobotModel, targets) -> dict:
    out: dict = {}
    if "payload" in targets:
        m, sm = est["m"]
        mc = np.array([est[n][0] for n in ("mcx", "mcy", "mcz")])
        smc = np.array([est[n][1] for n in ("mcx", "mcy", "mcz")])
        # First moments are in the last joint's frame; the com is given in tool0's.
        tool = bare.model.frames[bare.tool_id].placement
        mass = _est(m, sm, FLOORS["mass"])
        if m > max(FLOORS["mass"], 3 * sm):
            c_tool = tool.rotation.T @ (mc / m - tool.translation)
            se_c = tool.rotation.T @ (smc / m)  # first order, the mass held
            com = {
                "value": c_tool.tolist(),
                "std_error": np.abs(se_c).tolist(),
                "identifiable": bool(mass.identifiable and np.all(np.abs(se_c) < FLOORS["com"])),
            }
        else:  # no payload to speak of: it has no centre of mass
            com = {"value": None, "std_error": None, "identifiable": False}
        out["payload"] = {"mass_kg": mass.to_dict(), "com_m": com}
    if "armature" in targets:
        out["armature_kg_m2"] = [
            _est(*est[f"armature_{j}"], FLOORS["armature"]).to_dict() for j in range(6)
        ]
    if "friction" in targets:
        out["viscous_nm_s_per_rad"] = [
            _est(*est[f"viscous_{j}"], FLOORS["viscous"]).to_dict() for j in range(6)
        ]
        out["coulomb_nm"] = [
            _est(*est[f"coulomb_{j}"], FLOORS["coulomb"]).to_dict() for j in range(6)
        ]
    return out


def _held_back(q, v, a, tau, test, desc, friction, bare, fixed, x, eps, targets, shift, twin_shift):
    """Per-joint RMS torque residual on the held-back samples: the twin as given (at its
    own delay), and the calibrated one (at the calibrated delay)."""
    qt, vt, at = q[test], v[test], a[test]
    before = shifted(tau, test, twin_shift) - inverse_dynamics(desc.build(), qt, vt, at, friction)
    A, _ = _columns(bare, qt, vt, at, eps, targets)
    pred = inverse_dynamics(bare, qt, vt, at) + fixed(qt, vt, at) + (A @ x).reshape(-1, 6)
    after = shifted(tau, test, shift) - pred
    rms = lambda r: np.sqrt(np.mean(r**2, axis=0))  # noqa: E731
    return {
        "samples": len(test),
        "rms_nm_before": rms(before).tolist(),
        "rms_nm_after": rms(after).tolist(),
        "rms_nm_all_before": float(np.sqrt(np.mean(before**2))),
        "rms_nm_all_after": float(np.sqrt(np.mean(after**2))),
    }

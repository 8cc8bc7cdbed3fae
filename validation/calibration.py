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

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from twin.friction import FrictionParams
from twin.model import RobotModel, Ur10eDescription
from twin.outcome import InputError
from validation.checks import MAX_SHIFT_S, accelerations
from validation.logs import RobotLog

TARGETS = ("payload", "armature", "friction", "delay")
DEFAULT_TARGETS = TARGETS  # kinematics (fitted DH deltas) is not built yet
NEEDS = ("actual_q", "actual_qd", "target_moment")
# Below these standard errors a parameter counts as identified whatever its value.
FLOORS = {"mass": 0.05, "com": 0.005, "armature": 0.005, "viscous": 0.1, "coulomb": 0.1}
MAX_ROWS = 100_000
V_MIN = 0.05  # rad/s: slower rows of a joint are left out of the fit (see calibrate)


def _shifted(tau: np.ndarray, rows: np.ndarray, s: float) -> np.ndarray:
    """The logged torque s samples earlier (s a multiple of 1/2: halves interpolated)."""
    k0 = int(np.floor(s))
    f = s - k0
    out = tau[rows - k0]
    return out if f == 0 else (1 - f) * out + f * tau[rows - k0 - 1]


@dataclass(frozen=True)
class Estimate:
    value: float
    std_error: float
    identifiable: bool

    def to_dict(self) -> dict:
        return {"value": self.value, "std_error": self.std_error, "identifiable": self.identifiable}


def parse_targets(text: str) -> tuple[str, ...]:
    """``payload,friction`` -> ("payload", "friction"); InputError naming a bad one."""
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in names if t not in TARGETS]
    if "kinematics" in bad:
        raise InputError(
            "--calibrate kinematics (fitted DH deltas) is not available yet; calibrate "
            f"{','.join(TARGETS)}"
        )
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
    return np.concatenate(blocks, axis=2).reshape(n * 6, -1), names


def _links_torque(robot: RobotModel, q, v, a) -> np.ndarray:
    model, data = robot.model, robot.create_data()
    return np.array([pin.rnea(model, data, q[i], v[i], a[i]) for i in range(len(q))])


def _lstsq(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    # Columns scaled to unit norm: the parameters span kg to kg m^2.
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    x, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    r = b - (A / scale) @ x
    rss = float(r @ r)
    dof = max(1, len(b) - A.shape[1])
    cov = rss / dof * np.linalg.pinv((A / scale).T @ (A / scale))
    return x / scale, rss, np.sqrt(np.diag(cov)) / scale


def calibrate(
    log: RobotLog,
    twin_description: Ur10eDescription,
    twin_friction: FrictionParams | None,
    targets: tuple[str, ...] = DEFAULT_TARGETS,
    train_fraction: float = 0.7,
) -> dict:
    missing = [c for c in NEEDS if not log.has(c)]
    if missing:
        raise InputError(
            f"log {str(log.path)!r}: --calibrate needs {', '.join(NEEDS)}; it has no "
            f"{', '.join(missing)}"
        )
    if not 0.1 <= train_fraction <= 0.9:
        raise InputError(f"--train-fraction must be in [0.1, 0.9], got {train_fraction:g}")
    eps = (twin_friction or FrictionParams()).smoothing
    t, q, v, tau = log.t, log.get("actual_q"), log.get("actual_qd"), log.get("target_moment")
    a = accelerations(t, v)
    period = float(np.median(np.diff(t)))
    max_k = round(MAX_SHIFT_S / period) if "delay" in targets else 0
    ok = np.isfinite(a).all(axis=1)
    ok[: max_k + 1] = False  # every shift needs its earlier torque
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
    bare = Ur10eDescription(armature=(0.0,) * 6, gravity=twin_description.gravity).build()
    fixed = _fixed_model(twin_description, twin_friction, targets)
    A, names = _columns(bare, q[train], v[train], a[train], eps, targets)
    links = _links_torque(bare, q[train], v[train], a[train]) + fixed(q[train], v[train], a[train])
    # Rows of a joint moving slower than V_MIN are left out: there the Coulomb law's shape
    # (its smoothing) is the least known part of friction, and its misfit would bias the
    # rest (a 20-40% error on the viscous terms, measured on generated logs).
    rows = (np.abs(v[train]) >= V_MIN).reshape(-1)
    fits = []
    for s2 in range(2 * max_k + 1):
        b = (_shifted(tau, train, s2 / 2) - links).reshape(-1)
        fits.append(_lstsq(A[rows], b[rows]))
    rss = np.array([f[1] for f in fits])
    best = int(np.argmin(rss))
    shift = best / 2
    x, _, se = fits[best]
    est = dict(zip(names, zip(x, se)))
    result = {"targets": list(targets), "train_fraction": train_fraction}
    result.update(_report(est, bare, targets))
    if "delay" in targets:
        d = max(0.0, (shift - 0.5) * period)
        result["delay_s"] = {"value": d, "best_shift_samples": shift, "resolution_s": period / 2}
    result["held_back"] = _held_back(
        q, v, a, tau, test, twin_description, twin_friction, bare, fixed, x, names,
        eps, targets, shift,
    )  # fmt: skip
    return result


def _fixed_model(desc: Ur10eDescription, friction: FrictionParams | None, targets):
    """The torque of what is not calibrated, taken from the twin as given."""

    def torque(q, v, a) -> np.ndarray:
        out = np.zeros_like(v)
        if "armature" not in targets:
            out += a * np.asarray(desc.armature)
        if "friction" not in targets and friction is not None:
            out -= friction.torque(v)
        if "payload" not in targets and desc.payload_mass > 0:
            with_payload = Ur10eDescription(
                payload_mass=desc.payload_mass, payload_com=desc.payload_com,
                armature=(0.0,) * 6, gravity=desc.gravity,
            ).build()  # fmt: skip
            out += _links_torque(with_payload, q, v, a) - _links_torque(
                Ur10eDescription(armature=(0.0,) * 6, gravity=desc.gravity).build(), q, v, a
            )
        return out

    return torque


def _est(value: float, se: float, floor: float) -> Estimate:
    return Estimate(float(value), float(se), bool(se < floor or se < 0.2 * abs(value)))


def _report(est: dict, bare: RobotModel, targets) -> dict:
    out: dict = {}
    if "payload" in targets:
        m, sm = est["m"]
        mc = np.array([est[n][0] for n in ("mcx", "mcy", "mcz")])
        smc = np.array([est[n][1] for n in ("mcx", "mcy", "mcz")])
        # First moments are in the last joint's frame; the com is given in tool0's.
        tool = bare.model.frames[bare.tool_id].placement
        c_joint = mc / m if m > 1e-3 else np.zeros(3)
        c_tool = tool.rotation.T @ (c_joint - tool.translation)
        se_c = smc / max(abs(m), 1e-3)
        mass = _est(m, sm, FLOORS["mass"])
        out["payload"] = {
            "mass_kg": mass.to_dict(),
            "com_m": {
                "value": c_tool.tolist(),
                "std_error": se_c.tolist(),
                "identifiable": bool(mass.identifiable and np.all(se_c < FLOORS["com"])),
            },
        }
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


def _held_back(q, v, a, tau, test, desc, friction, bare, fixed, x, names, eps, targets, shift):
    """Per-joint RMS torque residual on the held-back samples: the twin as given, and
    the calibrated one."""
    qt, vt, at = q[test], v[test], a[test]
    twin_model = desc.build()
    before = tau[test] - _links_torque(twin_model, qt, vt, at)
    if friction is not None:
        before += friction.torque(vt)
    A, _ = _columns(bare, qt, vt, at, eps, targets)
    pred = _links_torque(bare, qt, vt, at) + fixed(qt, vt, at) + (A @ x).reshape(-1, 6)
    after = _shifted(tau, test, shift) - pred
    rms = lambda r: np.sqrt(np.mean(r**2, axis=0))  # noqa: E731
    return {
        "samples": len(test),
        "rms_nm_before": rms(before).tolist(),
        "rms_nm_after": rms(after).tolist(),
        "rms_nm_all_before": float(np.sqrt(np.mean(before**2))),
        "rms_nm_all_after": float(np.sqrt(np.mean(after**2))),
    }

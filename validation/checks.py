"""Checks of a robot log against the twin, one function each over (log, robot).

Each check names the columns it needs; when the log lacks them it is skipped, with that
reason, never guessed. Each returns a ``CheckResult``: machine-readable figures (for
validation.json and the thresholds), sentences for the report, and the series the plots
draw. Nothing here resamples or edits the log.

- ``timing``: sample period, jitter (of the intervals between rows: a timestamp jitter
  of s std gives intervals of s sqrt(2) std), gaps (rows the recorder lost) and the
  exact duplicate rows the reader dropped.
- ``kinematics``: the twin's forward kinematics of ``actual_q`` against the robot's own
  ``actual_TCP_pose`` (position and rotation vector, base frame). A constant offset in
  the tool frame is what a TCP set on the teach pendant looks like: it is estimated
  (least squares) and the residual reported with and without it. A residual of
  centimetres after that means the log is not of a UR10e (``looks_like_ur10e``).
- ``dynamics``: the twin's inverse dynamics (Pinocchio RNEA with the twin's payload and
  armature, plus its net joint friction) along the logged motion, against the logged
  torque (``target_moment``), per joint RMS and maximum in N m and in % of the joint's
  torque limit. Accelerations: a Savitzky-Golay derivative of ``actual_qd`` (cubic, 21
  samples = 42 ms at 500 Hz), computed per gap-free stretch of the log, never across a
  gap. Also the time shift of the logged torque that fits best (an actuation delay),
  searched over 0-50 ms; the filter is centred while the robot holds each command for a
  period, so a delay of d reads as about d + half a period.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from twin.friction import FrictionParams
from twin.model import RobotModel
from validation.logs import RobotLog

# A gap: an interval longer than 1.5 sample periods (at least one row missing).
GAP_FACTOR = 1.5
# The kinematic check's FK runs on at most this many samples, evenly spaced (a 1-hour
# 500 Hz log has 1.8 M; 100 000 give the same statistics in a second).
MAX_FK_SAMPLES = 100_000
# A TCP offset is reported when it is over 1 mm and removes at least half the residual.
TCP_OFFSET_MIN_M = 1e-3
# After the TCP offset, a UR10e's FK meets its own reported pose to well under a
# millimetre (factory calibration deltas); 10 mm RMS is another robot, or other units.
NOT_A_UR10E_MM = 10.0
# The acceleration filter: Savitzky-Golay, cubic over 21 samples (42 ms at 500 Hz).
SG_WINDOW, SG_ORDER = 21, 3
# The torque's time shift is searched over 0..MAX_SHIFT_S.
MAX_SHIFT_S = 0.05


@dataclass
class CheckResult:
    name: str
    needs: tuple[str, ...]
    status: str = "ok"  # "ok" or "skipped"
    reason: str | None = None  # why it was skipped
    figures: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict:
        out = {"status": self.status, "needs": list(self.needs), "figures": self.figures}
        if self.reason:
            out["reason"] = self.reason
        out["notes"] = self.notes
        return out


def _skip(name: str, needs: tuple[str, ...], log: RobotLog) -> CheckResult | None:
    missing = [c for c in needs if not log.has(c)]
    if not missing:
        return None
    return CheckResult(name, needs, status="skipped", reason=f"the log has no {', '.join(missing)}")


def timing(log: RobotLog) -> CheckResult:
    needs = ("timestamp",)
    t = log.t
    if len(t) < 3:
        return CheckResult("timing", needs, "skipped", f"{len(t)} samples: too few")
    dt = np.diff(t)
    period = float(np.median(dt))
    gaps = dt > GAP_FACTOR * period
    regular = dt[~gaps]
    dev = regular - period
    missing = int(np.sum(np.rint(dt[gaps] / period) - 1)) if gaps.any() else 0
    figures = {
        "samples": len(t),
        "duration_s": float(t[-1] - t[0]),
        "period_ms": period * 1e3,
        "rate_hz": 1.0 / period,
        "jitter_std_us": float(dev.std()) * 1e6 if len(dev) else 0.0,
        "jitter_max_us": float(np.abs(dev).max()) * 1e6 if len(dev) else 0.0,
        "gaps": int(gaps.sum()),
        "missing_samples": missing,
        "longest_gap_ms": float(dt[gaps].max()) * 1e3 if gaps.any() else 0.0,
        "duplicates_dropped": log.duplicates_dropped,
    }
    notes = [
        f"{len(t)} samples over {figures['duration_s']:.3f} s: period {period * 1e3:.4f} ms "
        f"({1.0 / period:.1f} Hz), interval jitter {figures['jitter_std_us']:.1f} us std, "
        f"{figures['jitter_max_us']:.1f} us max"
    ]
    if gaps.any():
        notes.append(
            f"{figures['gaps']} gaps (about {missing} rows missing, the longest "
            f"{figures['longest_gap_ms']:.1f} ms); kept as logged, not resampled"
        )
    if log.duplicates_dropped:
        notes.append(f"{log.duplicates_dropped} exact duplicate rows dropped")
    return CheckResult("timing", needs, figures=figures, notes=notes, series={"dt": dt})


def _tool_frames(robot: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tool0's position (n, 3) and rotation (n, 3, 3) in the base frame."""
    model, data, fid = robot.model, robot.create_data(), robot.tool_id
    p = np.empty((len(q), 3))
    R = np.empty((len(q), 3, 3))
    for i, qi in enumerate(q):
        pin.forwardKinematics(model, data, qi)
        m = pin.updateFramePlacement(model, data, fid)
        p[i] = m.translation
        R[i] = m.rotation
    return p, R


def _stats(x: np.ndarray) -> dict:
    return {"rms": float(np.sqrt(np.mean(x**2))), "mean": float(x.mean()), "max": float(x.max())}


def kinematics(log: RobotLog, robot: RobotModel) -> CheckResult:
    needs = ("actual_q", "actual_TCP_pose")
    skipped = _skip("kinematics", needs, log)
    if skipped is not None:
        return skipped
    q, pose, t = log.get("actual_q"), log.get("actual_TCP_pose"), log.t
    step = max(1, -(-len(q) // MAX_FK_SAMPLES))
    q, pose, t = q[::step], pose[::step], t[::step]
    p_fk, R_fk = _tool_frames(robot, q)
    p_log = pose[:, :3]
    R_log = Rotation.from_rotvec(pose[:, 3:6]).as_matrix()
    e = p_log - p_fk  # base frame
    # p_log = p_fk + R_fk o: least squares for o (tool frame); R orthonormal, so the
    # normal equations reduce to the mean of R^T e.
    offset = np.einsum("nji,nj->ni", R_fk, e).mean(axis=0)
    e_after = e - np.einsum("nij,j->ni", R_fk, offset)
    # Rotation: R_log = R_fk R_off; R_off as the mean of R_fk^T R_log.
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", R_fk, R_log))
    r_off = rel.mean()
    ang = rel.magnitude()
    ang_after = (r_off.inv() * rel).magnitude()
    pos_mm, pos_after_mm = np.linalg.norm(e, axis=1) * 1e3, np.linalg.norm(e_after, axis=1) * 1e3
    before, after = _stats(pos_mm), _stats(pos_after_mm)
    has_offset = np.linalg.norm(offset) > TCP_OFFSET_MIN_M and after["rms"] < 0.5 * before["rms"]
    looks_like = after["rms"] <= NOT_A_UR10E_MM
    figures = {
        "samples_used": len(q),
        "every_nth_sample": step,
        "position_mm": before,
        "orientation_mrad": _stats(ang * 1e3),
        "tcp_offset_mm": (offset * 1e3).tolist(),
        "tcp_rotation_mrad": float(r_off.magnitude() * 1e3),
        "tcp_offset_detected": bool(has_offset),
        "after_tcp_offset": {
            "position_mm": after,
            "orientation_mrad": _stats(ang_after * 1e3),
        },
        "looks_like_ur10e": bool(looks_like),
    }
    notes = [
        f"FK(actual_q) against actual_TCP_pose: position {before['rms']:.3f} mm RMS "
        f"({before['max']:.3f} max), orientation {figures['orientation_mrad']['rms']:.3f} "
        "mrad RMS"
    ]
    if has_offset:
        o = offset * 1e3
        notes.append(
            f"a constant TCP offset of ({o[0]:.1f}, {o[1]:.1f}, {o[2]:.1f}) mm in the tool0 "
            "frame explains it (a TCP set on the teach pendant): residual "
            f"{after['rms']:.3f} mm RMS after it"
        )
    if not looks_like:
        notes.append(
            f"{after['rms']:.1f} mm RMS remain after fitting a TCP offset: this does not "
            "look like a UR10e (or actual_q is not in radians)"
        )
    series = {"t": t, "position_mm": pos_mm, "position_after_offset_mm": pos_after_mm}
    return CheckResult("kinematics", needs, figures=figures, notes=notes, series=series)


def accelerations(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """dv/dt by the Savitzky-Golay filter, per gap-free stretch; NaN on stretches shorter
    than the window (too short to differentiate without a raw difference)."""
    dt = np.diff(t)
    period = float(np.median(dt))
    cuts = np.flatnonzero(dt > GAP_FACTOR * period) + 1
    a = np.full_like(v, np.nan)
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(t)]):
        if hi - lo >= SG_WINDOW:
            a[lo:hi] = savgol_filter(v[lo:hi], SG_WINDOW, SG_ORDER, deriv=1, delta=period, axis=0)
    return a


def _best_shift(tau_log: np.ndarray, tau_model: np.ndarray, ok: np.ndarray, max_k: int):
    """(k, RMS) minimising the residual tau_log[i - k] - tau_model[i] over k = 0..max_k,
    and the fractional k of a parabola through the minimum and its neighbours."""
    rms = []
    for k in range(max_k + 1):
        m = ok[k:] & ok[: len(ok) - k]
        r = tau_log[: len(ok) - k][m] - tau_model[k:][m]
        rms.append(float(np.sqrt(np.mean(r**2))) if m.any() else np.inf)
    rms = np.array(rms)
    k = int(np.argmin(rms))
    frac = float(k)
    if 0 < k < max_k:
        y0, y1, y2 = rms[k - 1 : k + 2] ** 2
        den = y0 - 2 * y1 + y2
        if den > 0:
            frac = k + 0.5 * (y0 - y2) / den
    return k, frac, rms


def dynamics(
    log: RobotLog,
    robot: RobotModel,
    friction: FrictionParams | None = None,
    torque: str = "target_moment",
    delay: float = 0.0,
) -> CheckResult:
    """``delay``: the twin's actuation delay [s]; the logged torque is compared as acting
    that much later (in whole samples, as the twin's delay block shifts it)."""
    needs = ("actual_q", "actual_qd", torque)
    skipped = _skip("dynamics", needs, log)
    if skipped is not None:
        return skipped
    t, q, v, tau_log = log.t, log.get("actual_q"), log.get("actual_qd"), log.get(torque)
    a = accelerations(t, v)
    ok = np.isfinite(a).all(axis=1)
    if ok.sum() < SG_WINDOW:
        return CheckResult(
            "dynamics", needs, "skipped", f"no gap-free stretch of {SG_WINDOW} samples"
        )
    model, data = robot.model, robot.create_data()
    tau_model = np.full_like(v, np.nan)
    for i in np.flatnonzero(ok):
        tau_model[i] = pin.rnea(model, data, q[i], v[i], a[i])
    if friction is not None:
        # The motors overcome the friction: the torque they give is RNEA minus tau_f.
        tau_model[ok] -= friction.torque(v[ok])
    period = float(np.median(np.diff(t)))
    k_twin = round(delay / period)
    if k_twin:
        ok[:k_twin] = False
    rows = np.flatnonzero(ok)
    res = tau_log[rows - k_twin] - tau_model[rows]
    tau_max = robot.tau_max
    rms = np.sqrt(np.mean(res**2, axis=0))
    peak = np.abs(res).max(axis=0)
    k, k_frac, shift_rms = _best_shift(tau_log, tau_model, ok, round(MAX_SHIFT_S / period))
    names = robot.joint_names
    figures = {
        "torque_column": torque,
        "twin_delay_samples": k_twin,
        "samples_used": int(ok.sum()),
        "filter": {"kind": "savitzky-golay", "window": SG_WINDOW, "order": SG_ORDER},
        "rms_nm": dict(zip(names, rms.tolist())),
        "max_nm": dict(zip(names, peak.tolist())),
        "rms_percent_of_limit": dict(zip(names, (100 * rms / tau_max).tolist())),
        "rms_nm_all": float(np.sqrt(np.mean(res**2))),
        "worst_rms_percent_of_limit": float((100 * rms / tau_max).max()),
        "best_shift_samples": k,
        "best_shift_ms": k_frac * period * 1e3,
        "rms_nm_at_best_shift": float(shift_rms[k]),
    }
    worst = names[int(np.argmax(rms / tau_max))]
    notes = [
        f"inverse dynamics against {torque}: {figures['rms_nm_all']:.3f} N m RMS over all "
        f"joints; worst {worst} {rms.max():.3f} N m RMS "
        f"({figures['worst_rms_percent_of_limit']:.2f}% of its limit)"
    ]
    if k > 0:
        notes.append(
            f"the residual is smallest ({shift_rms[k]:.3f} N m RMS) with the logged torque "
            f"acting {figures['best_shift_ms']:.1f} ms later: an actuation delay (the "
            "acceleration filter adds about half a period to it)"
        )
    series = {"t": t[ok], "residual_nm": res}
    return CheckResult("dynamics", needs, figures=figures, notes=notes, series=series)

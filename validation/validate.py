"""``validate``: a robot log held against the twin, as one function over (log, twin).

    result = validate("robot.csv", "validations/robot", thresholds="limits.toml")

Reads the log (``validation.logs.read_log``), runs every check (``validation.checks``),
judges the figures against thresholds, and writes ``DIR/validation.json`` (every figure,
the verdict, the versions), ``DIR/report.md`` and its plots: the folder whole, or
untouched (``twin.outputs.ResultFolder``). Everything the user gave is checked first: a
log that does not read, a thresholds file with an unknown key, an output folder that
cannot be written are one-line ``InputError`` s before the first byte. A log whose
kinematics cannot be a UR10e's is bad input too (exit 2): every figure after it would be
about another robot.

Thresholds (TOML, YAML or JSON; each key optional, defaults below): a section per check,
a key per figure it bounds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from twin.config_files import is_number, number, read_mapping
from twin.model import RobotModel, Ur10eDescription
from twin.outcome import InputError
from twin.outputs import ResultFolder
from twin.twin_config import TwinConfig, load_twin_config
from validation import checks
from validation.checks import CheckResult
from validation.logs import RobotLog, read_log


@dataclass(frozen=True)
class Threshold:
    check: str
    key: str
    default: float
    what: str
    figure: Callable[[dict], float]  # the value it bounds, from the check's figures


def _missing_fraction(f: dict) -> float:
    return f["missing_samples"] / max(1, f["samples"] + f["missing_samples"])


THRESHOLDS = (
    Threshold(
        "timing", "jitter_max_us", 1000.0, "largest deviation from the period, us",
        lambda f: f["jitter_max_us"],
    ),
    Threshold(
        "timing", "missing_fraction", 0.01, "share of rows lost in gaps", _missing_fraction
    ),
    Threshold(
        "kinematics", "position_rms_mm", 1.0, "FK against the TCP pose after the TCP offset, mm",
        lambda f: f["after_tcp_offset"]["position_mm"]["rms"],
    ),
    Threshold(
        "kinematics", "orientation_rms_mrad", 2.0,
        "FK against the TCP rotation after the TCP rotation offset, mrad",
        lambda f: f["after_tcp_offset"]["orientation_mrad"]["rms"],
    ),
    Threshold(
        "dynamics", "rms_percent_of_limit", 5.0,
        "the worst joint's inverse-dynamics torque residual RMS, % of its torque limit",
        lambda f: f["worst_rms_percent_of_limit"],
    ),
)  # fmt: skip


def read_thresholds(path: str | Path | None) -> dict[tuple[str, str], float]:
    """The limits in force: defaults, replaced by the file's keys (each checked)."""
    limits = {(t.check, t.key): t.default for t in THRESHOLDS}
    if path is None:
        return limits
    data = read_mapping(path, "thresholds file")
    known = {t.check: [u.key for u in THRESHOLDS if u.check == t.check] for t in THRESHOLDS}
    where0 = f"thresholds file {str(path)!r}"
    for section, keys in data.items():
        if section not in known:
            raise InputError(
                f"{where0}: unknown section [{section}]; the sections are "
                f"{', '.join(f'[{s}]' for s in known)}"
            )
        if not isinstance(keys, dict):
            raise InputError(f"{where0}: [{section}] must hold key = value pairs")
        for key, value in keys.items():
            if key not in known[section]:
                raise InputError(
                    f"{where0}: unknown key {key!r} in [{section}]; its keys are "
                    f"{', '.join(known[section])}"
                )
            limits[(section, key)] = number(
                value, f"{where0} [{section}] {key}", f"{key} = {limits[(section, key)]:g}"
            )
    return limits


def run_checks(
    log: RobotLog, robot: RobotModel, twin: TwinConfig | None = None
) -> dict[str, CheckResult]:
    twin = twin or TwinConfig()
    return {
        "timing": checks.timing(log),
        "kinematics": checks.kinematics(log, robot),
        "dynamics": checks.dynamics(log, robot, twin.friction, delay=twin.delay),
    }


def twin_for_validation(path: str | Path | None) -> TwinConfig:
    """The twin file's friction and delay (the dynamics check uses both); its [noise] has
    no meaning against a log and is refused."""
    if path is None:
        return TwinConfig()
    twin = load_twin_config(path)
    if twin.noise is not None:
        raise InputError(
            f"twin file {str(path)!r}: [noise] has no meaning against a log (its noise is "
            "the robot's); drop it for validation"
        )
    return twin


def verdict(results: dict[str, CheckResult], limits: dict[tuple[str, str], float]) -> dict:
    """Each threshold: the value, the limit, pass / fail, or why it was not evaluated."""
    rows = []
    for t in THRESHOLDS:
        r = results[t.check]
        row = {"check": t.check, "key": t.key, "limit": limits[(t.check, t.key)], "what": t.what}
        if r.status != "ok":
            row.update(status="not evaluated", reason=r.reason)
        else:
            v = float(t.figure(r.figures))
            row.update(value=v, status="pass" if v <= row["limit"] else "fail")
        rows.append(row)
    failed = [f"{r['check']}.{r['key']}" for r in rows if r["status"] == "fail"]
    skipped = [f"{r['check']}.{r['key']}" for r in rows if r["status"] == "not evaluated"]
    return {
        "within_thresholds": not failed,
        "failed": failed,
        "not_evaluated": skipped,
        "thresholds": rows,
    }


def validate(
    log_path: str | Path,
    out_dir: str | Path,
    thresholds: str | Path | None = None,
    overwrite: bool = False,
    twin: str | Path | None = None,
    payload_mass: float = 0.0,
    calibrate: tuple[str, ...] = (),
    train_fraction: float = 0.7,
) -> dict:
    """Validate the twin against the log at ``log_path``; writes ``out_dir`` whole and
    returns validation.json's content. ``twin``: a twin file whose friction and delay the
    dynamics check and the calibration use (its [noise] is refused); ``payload_mass``: kg
    at tool0 (a point mass); ``calibrate``: targets of
    ``validation.calibration`` (writes ``out_dir/twin.toml``). InputError (nothing
    written) for bad input."""
    from twin.versions import versions
    from validation.report import write_report

    limits = read_thresholds(thresholds)
    twin_config = twin_for_validation(twin)
    if not (is_number(payload_mass) and 0.0 <= payload_mass < 1e3):
        raise InputError(
            f"payload mass (--payload) must be a number of kg in [0, 1000), got {payload_mass!r}"
        )
    folder = ResultFolder(out_dir, overwrite, marker="validation.json", what="validation folder")
    log = read_log(log_path)
    robot = Ur10eDescription(payload_mass=float(payload_mass)).build()
    results = run_checks(log, robot, twin_config)
    kin = results["kinematics"]
    if kin.status == "ok" and not kin.figures["looks_like_ur10e"]:
        rms = kin.figures["after_tcp_offset"]["position_mm"]["rms"]
        raise InputError(
            f"log {str(log_path)!r}: FK of actual_q misses actual_TCP_pose by {rms:.0f} mm RMS "
            "after fitting a TCP offset: it does not look like a UR10e log (or the joint "
            "angles are not in radians)"
        )
    calibration = None
    if calibrate:
        from validation.calibration import calibrate as fit

        desc = Ur10eDescription(payload_mass=float(payload_mass))
        calibration = fit(
            log, desc, twin_config.friction, calibrate, train_fraction, twin_config.delay
        )
    record = {
        "log": {
            "path": str(Path(log_path).resolve()),
            "format": log.format,
            "samples": len(log),
            "columns": sorted(log.columns),
        },
        "twin": {
            "file": None if twin is None else str(Path(twin).resolve()),
            "payload_mass": float(payload_mass),
            **twin_config.to_dict(),
        },
        "checks": {name: r.to_dict() for name, r in results.items()},
        "verdict": verdict(results, limits),
        **({"calibration": calibration} if calibration is not None else {}),
        "versions": versions(),
    }
    staging = folder.open()
    try:
        write_report(staging, record, results)
        if calibration is not None:
            (staging / "twin.toml").write_text(twin_file(calibration, twin_config))
        folder.commit()
    except BaseException:
        folder.discard()
        raise
    return record


def twin_file(calibration: dict, given: TwinConfig) -> str:
    """A twin file (``run --twin``, ``tune --twin``) of the calibrated friction and delay;
    what the format cannot hold yet (payload, armature) is written as comments, with the
    flag that sets the payload mass. Friction below zero (noise around a joint without
    friction) is written as 0, and said so."""
    lines = ["# Calibrated by twin-cosim validate --calibrate; the estimates and their"]
    lines.append("# standard errors are in validation.json.")

    def values(key: str, clamp: bool = False) -> str:
        xs = [e["value"] for e in calibration[key]]
        if clamp and min(xs) < 0:
            lines.append(f"# {key}: negative estimates written as 0 (noise about none)")
            xs = [max(0.0, x) for x in xs]
        return "[" + ", ".join(f"{x:.6g}" for x in xs) + "]"

    if "payload" in calibration:
        p = calibration["payload"]
        com = p["com_m"]["value"]
        where = (
            "centre of mass (" + ", ".join(f"{x * 1e3:.1f}" for x in com) + ") mm in tool0"
            if com is not None
            else "no centre of mass (no payload to speak of)"
        )
        mass = max(0.0, p["mass_kg"]["value"])
        lines += [
            f"# payload: {p['mass_kg']['value']:.3f} kg, {where}",
            f"#   (no [payload] table yet: run/tune --payload {mass:.3f})",
        ]
    if "armature_kg_m2" in calibration:
        lines.append(f"# armature [kg m^2]: {values('armature_kg_m2')} (no table yet)")
    table: list[str] = []
    if "viscous_nm_s_per_rad" in calibration:
        table = [
            "[friction]  # the net friction the log shows",
            f"viscous = {values('viscous_nm_s_per_rad', clamp=True)}",
            f"coulomb = {values('coulomb_nm', clamp=True)}",
            f"smoothing = {calibration['friction_smoothing']:.6g}",
            "compensation = false",
        ]
    elif given.friction is not None:
        f = given.friction
        table = [
            "[friction]  # as given (not calibrated)",
            f"viscous = {list(f.viscous)}",
            f"coulomb = {list(f.coulomb)}",
            f"smoothing = {f.smoothing:.6g}",
            f"compensation = {str(f.compensation).lower()}",
            f"viscous_scale = {list(f.viscous_scale)}",
            f"coulomb_scale = {list(f.coulomb_scale)}",
        ]
    lines += table
    delay = calibration.get("delay_s", {}).get("value", given.delay)
    if delay > 0:
        lines += ["[delay]", f"seconds = {delay:.6g}"]
    return "\n".join(lines) + "\n"

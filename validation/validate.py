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

from dataclasses import asdict, dataclass
from pathlib import Path

from twin.config_files import number, read_mapping
from twin.friction import FrictionParams
from twin.model import RobotModel, Ur10eDescription
from twin.outcome import InputError
from twin.outputs import ResultFolder
from twin.twin_config import load_twin_config
from validation import checks
from validation.checks import CheckResult
from validation.logs import RobotLog, read_log


@dataclass(frozen=True)
class Threshold:
    check: str
    key: str
    default: float
    what: str

    def value(self, result: CheckResult) -> float:
        f = result.figures
        if self.check == "timing" and self.key == "missing_fraction":
            return f["missing_samples"] / max(1, f["samples"] + f["missing_samples"])
        if self.check == "kinematics":
            after = f["after_tcp_offset"]
            if self.key == "position_rms_mm":
                return after["position_mm"]["rms"]
            return after["orientation_mrad"]["rms"]
        if self.check == "dynamics":
            return f["worst_rms_percent_of_limit"]
        return f[self.key]


THRESHOLDS = (
    Threshold("timing", "jitter_max_us", 1000.0, "largest deviation from the period, us"),
    Threshold("timing", "missing_fraction", 0.01, "share of rows lost in gaps"),
    Threshold(
        "kinematics", "position_rms_mm", 1.0, "FK against the TCP pose after the TCP offset, mm"
    ),
    Threshold(
        "kinematics",
        "orientation_rms_mrad",
        2.0,
        "FK against the TCP rotation after the TCP rotation offset, mrad",
    ),
    Threshold(
        "dynamics",
        "rms_percent_of_limit",
        5.0,
        "the worst joint's inverse-dynamics torque residual RMS, % of its torque limit",
    ),
)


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
    log: RobotLog, robot: RobotModel, friction: FrictionParams | None = None
) -> dict[str, CheckResult]:
    return {
        "timing": checks.timing(log),
        "kinematics": checks.kinematics(log, robot),
        "dynamics": checks.dynamics(log, robot, friction),
    }


def twin_for_validation(path: str | Path | None) -> FrictionParams | None:
    """The friction of a twin file; its other tables have no meaning for a log yet."""
    if path is None:
        return None
    twin = load_twin_config(path)
    where = f"twin file {str(path)!r}"
    if twin.delay:
        raise InputError(
            f"{where}: [delay] is not used by validate (the dynamics check finds the "
            "torque's best time shift itself); drop it for validation"
        )
    if twin.noise is not None:
        raise InputError(
            f"{where}: [noise] has no meaning against a log (its noise is the robot's); "
            "drop it for validation"
        )
    return twin.friction


def verdict(results: dict[str, CheckResult], limits: dict[tuple[str, str], float]) -> dict:
    """Each threshold: the value, the limit, pass / fail, or why it was not evaluated."""
    rows = []
    for t in THRESHOLDS:
        r = results[t.check]
        row = {"check": t.check, "key": t.key, "limit": limits[(t.check, t.key)], "what": t.what}
        if r.status != "ok":
            row.update(status="not evaluated", reason=r.reason)
        else:
            v = float(t.value(r))
            row.update(value=v, status="pass" if v <= row["limit"] else "fail")
        rows.append(row)
    failed = [f"{r['check']}.{r['key']}" for r in rows if r["status"] == "fail"]
    return {"within_thresholds": not failed, "failed": failed, "thresholds": rows}


def validate(
    log_path: str | Path,
    out_dir: str | Path,
    thresholds: str | Path | None = None,
    overwrite: bool = False,
    twin: str | Path | None = None,
    payload_mass: float = 0.0,
) -> dict:
    """Validate the twin against the log at ``log_path``; writes ``out_dir`` whole and
    returns validation.json's content. ``twin``: a twin file whose friction the dynamics
    check adds; ``payload_mass``: kg at tool0 (a point mass). InputError (nothing
    written) for bad input."""
    from twin.versions import versions
    from validation.report import write_report

    limits = read_thresholds(thresholds)
    friction = twin_for_validation(twin)
    if not (isinstance(payload_mass, (int, float)) and 0.0 <= payload_mass < 1e3):
        raise InputError(f"payload mass must be a number of kg >= 0, got {payload_mass!r}")
    folder = ResultFolder(out_dir, overwrite, marker="validation.json", what="validation folder")
    log = read_log(log_path)
    robot = Ur10eDescription(payload_mass=float(payload_mass)).build()
    results = run_checks(log, robot, friction)
    kin = results["kinematics"]
    if kin.status == "ok" and not kin.figures["looks_like_ur10e"]:
        rms = kin.figures["after_tcp_offset"]["position_mm"]["rms"]
        raise InputError(
            f"log {str(log_path)!r}: FK of actual_q misses actual_TCP_pose by {rms:.0f} mm RMS "
            "after fitting a TCP offset: it does not look like a UR10e log (or the joint "
            "angles are not in radians)"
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
            "friction": None if friction is None else asdict(friction),
        },
        "checks": {name: r.to_dict() for name, r in results.items()},
        "verdict": verdict(results, limits),
        "versions": versions(),
    }
    staging = folder.open()
    try:
        write_report(staging, record, results)
        folder.commit()
    except BaseException:
        folder.discard()
        raise
    return record

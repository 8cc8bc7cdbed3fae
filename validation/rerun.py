"""The closed-loop check: a log whose task and controller are known, rerun on the twin.

A log from this tool (a run folder: its ``config.json`` holds the task, the parameters
and the MPC settings) is the closed loop of that controller on some robot. The same
task, rerun with the same controller on the twin being validated (its plant, payload,
armature, friction and delay), should track like the log did: the check reports both
tracking errors (tool0 against the reference, mm) and where the two TCP paths part
(twin against log at the same times, mm). The rerun is the ``run`` command's own
``simulate``: one closed loop, not a copy of it.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from twin_cosim.controller.closed_loop import simulate, validate
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import TwinConfig
from twin_cosim.validation.checks import CheckResult, _skip, _stats
from twin_cosim.validation.logs import RobotLog

NEEDS = ("actual_TCP_position or actual_TCP_pose",)


def log_time_at_start(log: RobotLog) -> float:
    """The log's time of the task's start: what deploy recorded (the robot's clock),
    else the log's first row (run folders, logs of the twin)."""
    folder = log.path if log.path.is_dir() else log.path.parent
    try:
        t0 = json.loads((folder / "config.json").read_text())["deploy"]["log_time_at_start"]
        return float(t0) if np.isfinite(t0) else float(log.t[0])
    except (OSError, ValueError, KeyError, TypeError):
        return float(log.t[0])


def task_of(log: RobotLog) -> RunConfig | None:
    """The task a log was recorded on: the config.json of a run folder, or of the deploy
    folder an RTDE log sits in (``deploy`` writes one beside its rtde_log.csv); None for
    a log from elsewhere (its controller is not known). InputError for a config that
    does not read (an incompatible version, or edited by hand)."""
    folder = log.path if log.path.is_dir() else log.path.parent
    path = folder / "config.json"
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        if log.format != "run" and not record.get("deploy"):
            return None
        task = RunConfig.from_dict(record["config"])
        # the task's own fields, before the window and the rerun use them (the plant and
        # twin are the validation's: an FMU path from another machine does not matter)
        validate(replace(task, plant="pinocchio", integrator=None, twin=TwinConfig()))
        return task
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(
            f"{str(path)!r} does not hold a run configuration this version reads ({e}); "
            "rerun the task, or validate the log without it"
        ) from None


def rerun(
    log: RobotLog,
    task: RunConfig | None,
    twin: TwinConfig | None = None,
    plant: str = "pinocchio",
    payload_mass: float = 0.0,
) -> CheckResult:
    """``task`` rerun on ``plant`` with ``twin`` (and ``payload_mass``) for as long as the
    log covers the task, against the log's tool0 path."""
    if task is None:
        return CheckResult(
            "closed_loop", NEEDS, "skipped",
            "the log's task and controller are not known (only a twin-cosim run folder "
            "carries them)",
        )  # fmt: skip
    position = next((c for c in ("actual_TCP_position", "actual_TCP_pose") if log.has(c)), None)
    if position is None:
        return _skip("closed_loop", NEEDS[:1], log)
    t = log.t - log_time_at_start(log)
    # the recording may begin before the task and go on after it (the robot's: the
    # approach, the stop sequence), where the controller was not tracking the path
    end = task.end_time
    keep = (t >= -1e-9) & (t <= end + 1e-9)
    log = replace(log, t=t[keep], columns={k: v[keep] for k, v in log.columns.items()})
    t = log.t
    if not len(t):
        return CheckResult(
            "closed_loop", NEEDS, "skipped",
            f"the log holds no row within the task (0 to {end:g} s after its start)",
        )  # fmt: skip
    span = float(t[-1])
    if span < 0.1:
        return CheckResult("closed_loop", NEEDS, "skipped", f"the log lasts {span:.3f} s")
    twin = twin if twin is not None else TwinConfig()
    # One sample past the log's last: the recorder samples before each step.
    stop = span + float(np.median(np.diff(t)))
    config = replace(task, plant=plant, twin=twin, payload_mass=payload_mass, stop_time=stop)
    result = simulate(config, progress=False)
    cols = result.columns
    ts = result.timeseries
    i = cols.index("p_x")
    p_twin = np.column_stack([np.interp(t, ts[:, 0], ts[:, i + k]) for k in range(3)])
    p_log = log.get(position)[:, :3]
    p_des = (
        log.get("target_TCP_position")
        if log.has("target_TCP_position")
        else validate(config).positions(t)
    )
    inside = t <= ts[-1, 0] + 1e-9  # a twin run that stopped early covers less
    e_log = np.linalg.norm(p_log - p_des, axis=1)[inside] * 1e3
    e_twin = np.linalg.norm(p_twin - p_des, axis=1)[inside] * 1e3
    apart = np.linalg.norm(p_twin - p_log, axis=1)[inside] * 1e3
    figures = {
        "plant": plant,
        "status": result.summary.get("status"),
        "seconds": float(t[inside][-1]),
        "tracking_mm_log": _stats(e_log),
        "tracking_mm_twin": _stats(e_twin),
        "mean_tracking_difference_mm": float(e_twin.mean() - e_log.mean()),
        "tcp_twin_vs_log_mm": _stats(apart),
    }
    notes = [
        f"the task rerun on the twin ({plant}, {figures['seconds']:.1f} s): tracking "
        f"{e_twin.mean():.3f} mm mean ({e_twin.max():.3f} max) against the log's "
        f"{e_log.mean():.3f} ({e_log.max():.3f}); the TCP paths {apart.mean():.3f} mm apart "
        f"on average ({apart.max():.3f} max)"
    ]
    if figures["status"] != "ok":
        notes.append(f"the twin's run ended early: {result.summary.get('status')}")
    series = {"t": t[inside], "tracking_mm_log": e_log, "tracking_mm_twin": e_twin}
    return CheckResult("closed_loop", NEEDS, figures=figures, notes=notes, series=series)

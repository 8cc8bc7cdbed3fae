"""``deploy``: tuned parameters to the UR10e, behind safety gates; without a robot, the
same real-time controller against the twin (the dry run).

    summary = deploy(DeployConfig(params="studies/x/best_params.toml", robot_ip=None))

``params`` is the parameter file, or a ``TunedFile`` read of it (the CLI reads it once).
The task is ``task``, else the one the file was tuned for (its provenance:
``TunedFile.task``), else the default task. In order, before
anything moves:
1. the parameter file's provenance (``TunedFile.check``, ``controller.provenance``): from a
   study, its high-fidelity twin run of the same task ok and unsaturated; ``force``
   overrides what it documents as overridable, and the override is recorded;
2. static checks of the task: every point of the path reachable (inverse kinematics),
   within the arm's reach;
3. the dry run: the task in real time on the realistic twin (the calibrated twin file
   when given, else the FMU with friction and a 4 ms delay) under the same watchdogs;
   it must complete (``skip_dry_run`` is explicit);
4. on the robot: connect, check the start pose (a slow ``moveJ`` to it when it is more
   than ``START_TOLERANCE_RAD`` away, after the user confirms, or with ``yes``), start
   the RTDE recording, run, stop.

The result folder (``out``) holds ``rtde_log.csv`` (the robot's RTDE recording, or the
twin's in the same format), ``loop.parquet`` (every period: lateness, work time, plan
age, state, command, tool0 and reference), ``summary.json`` (tracking error, loop period
p50/p99/max, deadline misses, plan age, MPC solve times, the stop and its reason, the
gates and what was forced, versions), ``config.json`` (what ran: ``validate``'s
closed-loop check reruns it), ``params.toml`` and ``run``'s plots. With a robot, the dry
run's own folder is ``out/dry_run``. A watchdog stop, Ctrl-C and SIGTERM keep all of it:
from a run's end until its result is committed the signals are held (the summary is
written before the plots), and one that came meanwhile is said in the summary
(``interrupted_while_writing``, exit code 130 / 143); whatever else ends a deploy after
something was recorded, that is committed with a summary naming it.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from twin_cosim.controller.provenance import TunedFile
from twin_cosim.controller.realtime import RealtimeResult, prepare, run_realtime
from twin_cosim.controller.robot_io import PERIOD
from twin_cosim.controller.run_config import RunConfig, describe_task, realistic_twin
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.twin.outcome import InputError, classify, deferred_signals, one_line, status_code
from twin_cosim.twin.twin_config import TwinConfig

START_TOLERANCE_RAD = 0.01  # farther than this from the start pose: an approach first
APPROACH_SPEED = 0.2  # rad/s, moveJ to the start pose
APPROACH_ACCELERATION = 0.5  # rad/s^2
REACH_M = 1.3  # UR10e's reach from the shoulder axis
STATIC_MARGIN = 0.8  # the path alone may need this share of a joint's speed / torque limit
MAX_DURATION_S = 3600.0  # one loop of the path; beyond it the checks alone take hours


@dataclass(frozen=True)
class DeployConfig:
    params: Path | TunedFile  # the parameter file, or what a caller read of it
    # None: the task the file was tuned for (its provenance), else RunConfig(); the
    # params are always the file's
    task: RunConfig | None = None
    # where ``task`` came from, said before the run and kept in the summary's gates
    # (default: "as tuned" / "the default task" for task None, "given" otherwise)
    task_source: str | None = None
    robot_ip: str | None = None
    twin: TwinConfig | None = None  # the dry run's twin (default: realistic_twin())
    dry_run_plant: str | None = None  # default: the built FMU, else pinocchio
    out: Path = Path("deploys/latest")
    overwrite: bool = False
    yes: bool = False
    force: bool = False
    skip_dry_run: bool = False
    watchdogs: Watchdogs = field(default_factory=Watchdogs)


def task_to_deploy(c: DeployConfig, tuned: TunedFile) -> tuple[RunConfig, str]:
    """(``c.task``, else the task the file was tuned for, else the default task; where
    it came from)."""
    if c.task is not None:
        return c.task, c.task_source or "given"
    return tuned.task() or RunConfig(), task_source(tuned, [])


def task_source(tuned: TunedFile, flags: list[str]) -> str:
    """Where a task comes from: the file's provenance (or the defaults, where it records
    none that can be read), changed by ``flags``."""
    changed = f", changed by {', '.join(flags)}" if flags else ""
    if tuned.task() is None:
        return f"the default task{changed}: the file records none that can be read"
    missing = tuned.unrecorded_task_fields()
    unrecorded = f" (not recorded, the defaults': {', '.join(missing)})" if missing else ""
    return f"as tuned{unrecorded}{changed}"


def dry_run_config(task: RunConfig, c: DeployConfig) -> RunConfig:
    plant, twin = realistic_twin()
    if c.dry_run_plant is not None:
        plant = c.dry_run_plant
    return replace(task, plant=plant, twin=c.twin or twin)


def static_checks(config: RunConfig) -> list[str]:
    """The task's own limits, before any controller: every pose of the path reachable
    (inverse kinematics along it at 50 Hz, InputError otherwise), within the arm's reach,
    and the joint speeds and torques (RNEA, gravity and payload included) the path itself
    needs within ``STATIC_MARGIN`` of the limits. Returns what was checked."""
    import pinocchio as pin

    from twin_cosim.controller.ik import UnreachableError, solve_ik

    trajectory, robot, q0 = prepare(config)
    if trajectory.duration > MAX_DURATION_S:
        raise InputError(
            f"the task takes {trajectory.duration:g} s once around its path; deploy runs at "
            f"most {MAX_DURATION_S:g} s (give a shorter --duration)"
        )
    if config.stop_time is not None and config.stop_time > MAX_DURATION_S:
        raise InputError(
            f"--stop-time {config.stop_time:g} s: deploy runs at most {MAX_DURATION_S:g} s"
        )
    # 50 Hz, and never fewer than 3 poses (the speeds and accelerations are differences)
    n = max(3, int(np.ceil(trajectory.duration / 0.02)))
    t = np.linspace(0.0, trajectory.duration, n, endpoint=False)
    p, r = trajectory.sample(t)
    shoulder = np.array([0.0, 0.0, 0.1807])  # the shoulder axis' height (DH d1)
    reach = float(np.linalg.norm(p - shoulder, axis=1).max())
    if reach > REACH_M:
        raise InputError(
            f"the task reaches {reach:.2f} m from the shoulder, beyond the UR10e's "
            f"{REACH_M} m; move its --center or shrink its --size"
        )
    q, qs = q0, []
    try:
        for i in range(len(t)):
            q = solve_ik(robot, p[i], r[i], q_seed=q)
            qs.append(q)
    except UnreachableError as e:
        raise InputError(f"the task's path at t = {t[i]:.2f} s: {e}") from None
    qs = np.array(qs)
    v = np.gradient(qs, t, axis=0)
    a = np.gradient(v, t, axis=0)
    data = robot.create_data()
    tau = np.array([pin.rnea(robot.model, data, *x) for x in zip(qs, v, a)])
    speed = float((np.abs(v) / robot.v_max).max())
    torque = float((np.abs(tau) / robot.tau_max).max())
    for what, share in (("speed", speed), ("torque", torque)):
        if share > STATIC_MARGIN:
            raise InputError(
                f"the task's path alone needs {100 * share:.0f}% of a joint's {what} limit "
                f"(over {100 * STATIC_MARGIN:.0f}%); slow it down (--duration) or shrink it"
            )
    return [
        f"path reachable all along (inverse kinematics at 50 Hz, {len(t)} poses)",
        f"path within {reach:.2f} m of the shoulder (reach {REACH_M} m)",
        f"the path needs {100 * speed:.1f}% of the joint speed limits and {100 * torque:.1f}% "
        "of the torque limits (the controller may need more: the dry run's watchdogs)",
    ]


def summarize(result: RealtimeResult, config: RunConfig, where: str) -> dict:
    rows, c = result.rows, result.columns
    col = {name: i for i, name in enumerate(c)}
    p = rows[:, col["p_x"] : col["p_x"] + 3]
    p_des = rows[:, col["p_des_x"] : col["p_des_x"] + 3]
    error = np.linalg.norm(p - p_des, axis=1) * 1e3
    late = rows[:, col["late_s"]] * 1e3
    # A period's length, from the start of the one before: 2 ms plus its lateness.
    period = PERIOD * 1e3 + late[1:]
    age = rows[:, col["plan_age_s"]] * 1e3
    work = rows[:, col["work_s"]] * 1e3
    w = result.watchdogs

    def pct(x: np.ndarray) -> dict | None:
        if len(x) == 0:
            return None
        p50, p99 = np.percentile(x, [50, 99])
        return {"p50": float(p50), "p99": float(p99), "max": float(x.max())}

    calls = result.calls
    return {
        "where": where,
        "plant": config.plant if where == "twin" else "ur10e",
        "stop": {"code": result.stop.code, "reason": result.stop.reason, "t": result.stop.t},
        "completed": result.completed,
        "periods": len(rows),
        "seconds": len(rows) * PERIOD,
        "tracking_error_mm": None
        if len(error) == 0
        else {"mean": float(error.mean()), "max": float(error.max())},
        # Late: how far after its scheduled start each period began (the jitter of the
        # 500 Hz loop); misses: periods over the watchdog's tolerance.
        "period_ms": pct(period),
        "period_start_late_ms": pct(late),
        "deadline_misses": int((late > w.miss_tolerance_s * 1e3).sum()),
        "loop_work_ms": pct(work),
        "plan_age_ms": pct(age),
        "saturated_fraction": float(rows[:, col["saturated"]].mean()) if len(rows) else None,
        "mpc": {
            "calls": len(calls),
            "solve_ms": pct(calls[:, 1] * 1e3) if len(calls) else None,
            "iterations_mean": float(calls[:, 2].mean()) if len(calls) else None,
        },
        "watchdogs": w.to_dict(),
    }


def _write(folder: Path, result: RealtimeResult, config: RunConfig, summary: dict) -> None:
    """The run's files, the summary before the plots (the plots are the slow part, and
    the least to lose)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from twin_cosim.controller.plots import plot_run
    from twin_cosim.twin.versions import versions

    rows = result.rows
    pq.write_table(pa.table({c: rows[:, i] for i, c in enumerate(result.columns)}),
                   folder / "loop.parquet")  # fmt: skip
    deploy = {"where": summary["where"], "log_time_at_start": result.log_time_at_start}
    record = {"config": config.to_dict(), "deploy": deploy, "versions": versions()}
    (folder / "config.json").write_text(json.dumps(record, indent=2) + "\n")
    config.params.save(folder / "params.toml")
    _write_summary(folder / "summary.json", summary)
    if len(rows) > 1:
        col = result.columns.index
        p = rows[:, col("p_x") : col("p_x") + 3]
        err = np.linalg.norm(p - rows[:, col("p_des_x") : col("p_des_x") + 3], axis=1)
        trajectory, _, _ = prepare(config)
        plot_run(folder, trajectory, rows[:, 0], p, err, result.calls)


def run_on(
    io,
    config: RunConfig,
    folder: Path,
    watchdogs: Watchdogs,
    where: str,
    hold: contextlib.ExitStack,
    extra: dict,
) -> dict:
    """One real-time run on ``io`` (connected, at the start pose) into ``folder``; its
    summary (with ``extra`` and ``exit_code``) is written there and returned. Ctrl-C and
    SIGTERM are held on ``hold`` from the loop's end (``run_realtime``): the caller
    closes it once the result is safe."""
    io.start_log(folder / "rtde_log.csv")
    log_problem = None
    try:
        result = run_realtime(config, io, watchdogs, progress=_progress(config), hold=hold)
    finally:
        try:
            io.stop_log()
        except Exception as e:  # the loop's own record is written all the same
            log_problem = one_line(e)
    summary = summarize(result, config, where)
    if log_problem is not None:
        summary["log_problem"] = log_problem
    summary.update(extra)
    summary["exit_code"] = exit_code(summary)
    _write(folder, result, config, summary)
    return summary


def _progress(config: RunConfig):
    total = config.end_time

    def show(t: float) -> None:
        if round(t / PERIOD) % 500 == 0:  # every second
            print(f"\r  {t:5.1f} / {total:.1f} s", end="", file=sys.stderr, flush=True)

    return show


def dry_run(
    config: RunConfig,
    folder: Path,
    watchdogs: Watchdogs,
    hold: contextlib.ExitStack | None = None,
    extra: dict | None = None,
) -> dict:
    """The task in real time on the twin of ``config`` into ``folder``; its summary."""
    from twin_cosim.controller.twin_io import TwinIO

    _, robot, q0 = prepare(config)
    io = TwinIO(config, robot, q0)
    io.connect()
    with contextlib.ExitStack() if hold is None else contextlib.nullcontext(hold) as held:
        try:
            return run_on(io, config, folder, watchdogs, "twin", held, extra or {})
        finally:
            io.close()


def deploy(c: DeployConfig, confirm=input) -> dict:
    """Every gate, the dry run, and (with ``robot_ip``) the robot; returns the summary of
    the last run (the robot's, else the dry run's), with ``exit_code``. ``confirm``: asks
    the user before the approach move (``yes`` skips it).

    What was recorded is kept, whatever ends the deploy: a Ctrl-C or SIGTERM that lands
    while the result is written is held until it is committed, then said in the summary
    (``interrupted_while_writing``, exit code 130 / 143) and the summary returned; an
    exception after something was recorded commits it too, with a summary naming it,
    and goes on up."""
    from twin_cosim.twin.outputs import ResultFolder

    if c.skip_dry_run and c.robot_ip is None:
        raise InputError("--skip-dry-run without --robot-ip leaves nothing to run; drop it")
    tuned = TunedFile.of(c.params)
    params, provenance = tuned.params, tuned.provenance
    task, source = task_to_deploy(c, tuned)
    task = replace(task, params=params)
    if task.payload_mass and c.twin is not None and c.twin.payload is not None:
        raise InputError(
            f"the payload is given twice: {task.payload_mass:g} kg by the task ({source}) "
            "and by the --twin file's [payload]; give it once (--payload 0, with --force "
            "if it was tuned with one, or a twin file without [payload])"
        )
    # the gate sees the payload a --twin file adds (the task's own is a task field)
    gated = replace(task, twin=c.twin or TwinConfig())
    forced = tuned.check(gated, c.force, c.watchdogs)
    config = dry_run_config(task, c)
    checks = static_checks(config)
    folder = ResultFolder(c.out, c.overwrite, marker="summary.json", what="deploy folder")
    robot_io = None
    if c.robot_ip is not None:
        from twin_cosim.controller.ur_rtde_io import UrRtdeIO

        robot_io = UrRtdeIO(c.robot_ip)  # its arguments checked before anything is written
    gates = {
        "task": {"source": source, "description": describe_task(task)},
        "provenance": provenance,
        "forced": forced,
        "static_checks": checks,
    }
    staging = folder.open()
    summary: dict | None = None
    try:
        with contextlib.ExitStack() as hold:  # signals held from the last loop's end on
            try:
                summary = _deploy(c, config, task, staging, gates, confirm, robot_io, hold)
            except BaseException as e:
                # What was recorded is kept: the robot's log above all.
                summary = _ended_by(staging, gates, e, robot_io is not None)
                if summary is None:
                    folder.discard()
                    raise
                folder.commit()
                if not isinstance(e, KeyboardInterrupt):
                    raise
                return summary
            folder.commit()
    except KeyboardInterrupt as e:  # held while the result was written, now committed
        if summary is None:
            raise
        summary = _interrupted_while_writing(folder.final / "summary.json", summary, e)
    return summary


def _ended_by(staging: Path, gates: dict, e: BaseException, robot: bool) -> dict | None:
    """The summary of a deploy that ``e`` ended, written into ``staging``: the one the
    run wrote, marked, or a short one naming ``e`` (a dry run's is kept beside it);
    None when nothing was recorded."""
    if not any(p.is_file() for p in staging.rglob("*")):
        return None
    code, message = classify(e)
    path = staging / "summary.json"
    if path.is_file():  # the run's own: ``e`` came while its result was written
        summary = json.loads(path.read_text())
        if isinstance(e, KeyboardInterrupt):
            summary["interrupted_while_writing"] = message
        else:
            summary["error_while_writing"] = message
        summary["exit_code"] = int(code)
    else:
        dry = staging / "dry_run" / "summary.json"
        kind = {130: "interrupted", 143: "terminated"}.get(int(code), "error")
        where = "robot" if robot else "twin"
        run = "the robot's run" if robot else "the dry run's result was written"
        summary = {
            "where": where,
            "stop": {"code": kind, "reason": f"{message} before {run}", "t": None},
            "completed": False,
            "gates": gates,
            "dry_run": json.loads(dry.read_text()) if dry.is_file() else None,
            "exit_code": int(code),
        }
    _write_summary(path, summary)
    return summary


def _interrupted_while_writing(path: Path, summary: dict, e: KeyboardInterrupt) -> dict:
    """``summary``, committed at ``path``, saying that ``e`` came while it was written."""
    code, message = classify(e)
    summary["interrupted_while_writing"] = message
    summary["exit_code"] = int(code)
    # (a further signal now would only cut this short: the job is stopping already)
    with contextlib.suppress(KeyboardInterrupt), deferred_signals():
        _write_summary(path, summary)
    return summary


def one_core_warning() -> str | None:
    """What to say when this process may run on one core only: the MPC's process and the
    500 Hz loop then share it, and the plan the loop applies ages (on this project's
    machine, ``taskset -c 1``: plan age p99 12 ms against 6 ms on two cores, and the
    dry run of tuned gains stopped by a watchdog at 0.1 s)."""
    cores = len(os.sched_getaffinity(0))
    if cores >= 2:
        return None
    return (
        "warning: this process may run on 1 core; the MPC's process and the 500 Hz loop "
        "share it and the plan ages (watchdogs may stop the run): give deploy 2 cores"
    )


def _deploy(c, config, task, staging, gates, confirm, robot_io, hold) -> dict:
    print(f"task: {gates['task']['description']} ({gates['task']['source']})", file=sys.stderr)
    warning = one_core_warning()
    if warning is not None:
        print(warning, file=sys.stderr)
        gates["warnings"] = [warning]
    dry = None
    if not c.skip_dry_run:
        where = staging / "dry_run" if robot_io is not None else staging
        where.mkdir(exist_ok=True)
        print(f"dry run on the twin ({config.plant}), in real time:", file=sys.stderr)
        dry = dry_run(config, where, c.watchdogs, hold, {"gates": gates})
        print(file=sys.stderr)
        if robot_io is None:
            return dry
        if not dry["completed"]:
            top = {**dry, "robot": "not moved: the dry run did not complete"}
            _write_summary(staging / "summary.json", top)
            return top
        # The dry run is written: Ctrl-C and SIGTERM act again (a held one, here).
        hold.close()
    # On the arm the plant is the arm: what the controller's model carries of the twin
    # file (payload, armature, kinematics) stays, its friction, delay and noise do not.
    t = c.twin or TwinConfig()
    robot_twin = TwinConfig(payload=t.payload, armature=t.armature, kinematics=t.kinematics)
    robot_task = replace(task, plant="pinocchio", twin=robot_twin)
    extra = {"gates": gates, "dry_run": dry}
    return _on_robot(robot_io, robot_task, staging, c, confirm, hold, extra)


def _on_robot(io, config: RunConfig, folder: Path, c: DeployConfig, confirm, hold, extra) -> dict:
    _, _, q0 = prepare(config)
    io.connect()
    try:
        q, v = np.zeros(6), np.zeros(6)
        io.read(q, v)
        far = float(np.abs(q - q0).max())
        if far > START_TOLERANCE_RAD:
            ask = (
                f"the robot is {far:.3f} rad from the start pose of the task "
                f"({describe_task(config)}); "
                f"move there with moveJ at {APPROACH_SPEED} rad/s? [y/N] "
            )
            if not c.yes and confirm(ask).strip().lower() not in ("y", "yes"):
                raise InputError("the approach to the start pose was declined; nothing moved")
            io.move_to(q0, APPROACH_SPEED, APPROACH_ACCELERATION)
        return run_on(io, config, folder, c.watchdogs, "robot", hold, extra)
    finally:
        io.close()


def exit_code(summary: dict) -> int:
    """0 completed; 130 / 143 Ctrl-C / SIGTERM; 6 a watchdog stopped it."""
    return int(status_code(summary["stop"]["code"]))


def _write_summary(path: Path, summary: dict) -> None:
    path.write_text(json.dumps(summary, indent=2, default=str) + "\n")

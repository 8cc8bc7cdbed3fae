"""``twin-cosim deploy``: parses, then calls ``controller.deploy.deploy``."""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path

from twin_cosim.cli import DefaultsHelpFormatter
from twin_cosim.cli.task_args import add_task_arguments, flags_of, task_fields
from twin_cosim.twin.outcome import InputError


def add_deploy_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "deploy",
        help="run tuned gains on the UR10e through ur_rtde (without --robot-ip: the same "
        "real-time controller against the twin)",
        description=(
            "Runs the torque MPC (in its own process) and the 500 Hz feedback in real time: "
            "on a UR10e through ur_rtde with --robot-ip, else against the twin (the dry "
            "run). The task is the one the parameters were tuned for (the file's "
            "[provenance]); a task flag that changes it is refused unless --force. Before "
            "anything moves: the parameter file's provenance (a study's high-fidelity twin "
            "run of the same task; --force overrides what may be), "
            "static checks of the task, and the dry run on the realistic twin (the "
            "calibrated --twin file, else the built FMU with friction and a 4 ms delay; "
            "--friction/--delay/--noise change it), "
            "which must pass the watchdogs (--skip-dry-run to go without). Writes "
            "rtde_log.csv, loop.parquet, summary.json, config.json, params.toml and plots "
            "into --out; with a robot, the dry run's into --out/dry_run. Exit codes: 0 the "
            "task ran to its end; 6 a watchdog stopped it (summary.json says which and "
            "why; everything kept); 2 bad input or a gate refused (nothing moved); 130 / "
            "143 Ctrl-C / SIGTERM (the robot stopped, everything kept)."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--params", type=Path, required=True, help="the parameter file (STUDY/best_params.toml)"
    )
    p.add_argument("--robot-ip", default=None, help="the UR10e; without it: the dry run only")
    add_task_arguments(p, defaults=False, default_text="default: as tuned")
    p.add_argument("--out", type=Path, default=Path("deploys/latest"), help="output folder")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier deploy there")
    p.add_argument(
        "--yes", action="store_true", help="approach the start pose without asking (scripts)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="deploy a parameter file without (or with a mismatched) provenance; recorded",
    )
    p.add_argument(
        "--skip-dry-run", action="store_true", help="go to the robot without the dry run"
    )
    p.add_argument(
        "--watchdogs",
        type=Path,
        default=None,
        metavar="FILE",
        help="TOML/YAML/JSON: the watchdogs' bounds ("
        + ", ".join(f.name for f in fields(_watchdogs()))
        + ")",
    )
    p.set_defaults(func=cmd_deploy)


def _watchdogs():
    from twin_cosim.controller.watchdogs import Watchdogs

    return Watchdogs


def cmd_deploy(a: argparse.Namespace) -> int:

    from twin_cosim.controller.deploy import DeployConfig, deploy, task_source
    from twin_cosim.controller.provenance import TunedFile
    from twin_cosim.controller.run_config import REALISTIC_TWIN, RunConfig

    # --friction / --delay / --noise change the dry run's realistic twin (--twin FILE
    # replaces it): a gate must not lose friction to a --delay
    given = task_fields(a, base_twin=REALISTIC_TWIN)
    plant, twin = given.pop("plant", None), given.pop("twin", None)
    # The task the parameters were tuned for, unless a flag changes it (and the gate then
    # refuses the mismatch unless --force): what was checked on the twin is what moves.
    tuned = TunedFile.read(a.params)
    task = (tuned.task() or RunConfig()).with_fields(**given)
    config = DeployConfig(
        params=tuned,
        task=task,
        task_source=task_source(tuned, flags_of(given)),
        robot_ip=a.robot_ip,
        twin=twin,
        dry_run_plant=plant,
        out=a.out,
        overwrite=a.overwrite,
        yes=a.yes,
        force=a.force,
        skip_dry_run=a.skip_dry_run,
        watchdogs=_watchdogs().load(a.watchdogs),
    )
    if plant is not None and a.robot_ip is not None and a.skip_dry_run:
        raise InputError("--plant names the dry run's plant; with --skip-dry-run it has none")
    s = deploy(config)
    for note in s.get("gates", {}).get("forced") or []:
        print(f"forced: {note}", file=sys.stderr)
    err = s.get("tracking_error_mm") or {}
    print(
        f"{s['where']}: {s['stop']['reason']} after {s['seconds']:.2f} s; tracking "
        f"{err.get('mean', float('nan')):.3f} mm mean ({err.get('max', float('nan')):.3f} "
        f"max); loop period p99 {s['period_ms']['p99']:.3f} ms, "
        f"{s['deadline_misses']} deadline misses; plan age p99 {s['plan_age_ms']['p99']:.1f} ms"
        if s.get("period_ms")
        else f"{s['where']}: {s['stop']['reason']}"
    )
    if s.get("interrupted_while_writing"):
        print(f"{s['interrupted_while_writing']} while the results were written: kept whole")
    print(f"results: {a.out}")
    return int(s["exit_code"])

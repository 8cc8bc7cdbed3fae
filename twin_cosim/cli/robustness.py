"""``twin-cosim robustness``: parses, then calls ``tuning.robustness.run_robustness``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from twin_cosim.cli import DefaultsHelpFormatter
from twin_cosim.cli.task_args import add_task_arguments, flags_of, task_fields
from twin_cosim.twin.outcome import InputError

MAX_TWINS = 10_000  # a typo guard: each twin is two runs


def add_robustness_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "robustness",
        help="run tuned and default parameters on perturbed twins: tracking error "
        "spread, divergences, the improvement kept",
        description=(
            "Runs the task with the tuned parameters (--params, the best_params.toml a "
            "study wrote) and with the defaults on the nominal twin and on "
            "--twins perturbed twins: a Latin hypercube from --seed over payload 0-5 kg, "
            "friction x0.5-x2, actuation delay 2-8 ms (whole 2 ms periods) and armature "
            "x0.5-x2 (the nominal twin file's [uncertainty] table where it has one; --ranges "
            "FILE to change them). The task, plant, nominal twin and MPC "
            "latency are those the parameters were tuned with (the file's [provenance]); "
            "the task and twin flags given change them (--delay alone changes that twin's "
            "delay; --twin FILE replaces it). For a file without provenance: the flags, "
            "else the hexagon on the realistic twin (the built FMU with friction and a 4 ms "
            "delay). Writes robustness.json (what it ran "
            "with), runs.jsonl (each run as it finishes), summary.json, report.md, "
            "robustness.png and twins/*.toml into --out, whole. Exit codes: 0 every run "
            "ran (diverged runs are results: summary.json counts them); 2 bad input "
            "(nothing written); 130 / 143 Ctrl-C / SIGTERM (the runs that finished kept: "
            "--resume OUT goes on with the others)."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--params", type=Path, default=None, help="the parameter file (STUDY/best_params.toml)"
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="OUT",
        help="go on with the check in OUT (stopped by Ctrl-C, or the OUT.partial-PID folder "
        "a killed one left): the runs not yet in its runs.jsonl, with what it ran with; "
        "only --workers and --quiet may be given with it",
    )
    add_task_arguments(p, defaults=False, default_text="default: as tuned")
    p.add_argument(
        "--twins", type=int, default=None, metavar="N", help="perturbed twins (default: 16)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the twins' Latin hypercube (default: 0); a study tuned with tune "
        "--robust drew its twins the same way from its own --seed: check it with another "
        "seed (bench/ uses 100), on twins it was not tuned on",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="runs at a time, one process each (default: every core; a resumed check: its own)",
    )
    p.add_argument(
        "--executor",
        default=None,
        help="where the runs go, as tune's: local (default), ray (a local Ray instance) or "
        "ray://HOST:PORT (a resumed check: its own)",
    )
    p.add_argument(
        "--ranges",
        type=Path,
        default=None,
        metavar="FILE",
        help="TOML/YAML/JSON: [low, high] of payload_kg, friction_scale, delay_s, "
        "armature_scale (any of them; the others keep their defaults); replaces the "
        "twin file's [uncertainty]",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: robustness/STUDY for STUDY/best_params.toml, else "
        "robustness/<params file's stem>)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an earlier robustness check there"
    )
    p.add_argument(
        "--mpc-latency",
        default=None,
        metavar="measured|SECONDS",
        help="the MPC's computation latency in every run, as in tune (default: the one the "
        "parameters were tuned with, from their provenance; else measured on this machine)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_robustness)


def default_out(params: Path) -> Path:
    """robustness/STUDY for a study's best_params file, else robustness/<stem>."""
    name = params.stem
    if name == "best_params" and params.resolve().parent.name:
        name = params.resolve().parent.name
    return Path("robustness") / name


def cmd_robustness(a: argparse.Namespace) -> int:
    from twin_cosim.controller.provenance import TunedFile
    from twin_cosim.tuning.robustness import (
        DEFAULT_RANGES,
        load_ranges,
        nominal_run,
        run_robustness,
    )
    from twin_cosim.tuning.space import check_seed

    if a.workers is not None and a.workers < 1:
        raise InputError(f"--workers must be at least 1, got {a.workers}; e.g. --workers 2")
    if a.resume is not None:
        return _resume(a)
    if a.params is None:
        raise InputError(
            "give --params FILE (a study's best_params.toml), or --resume OUT to go on with "
            "an earlier check"
        )
    a.workers = a.workers or os.cpu_count() or 1
    a.twins = 16 if a.twins is None else a.twins
    a.seed = 0 if a.seed is None else a.seed
    check_seed(a.seed)  # the twins' draw takes what a study's generators take
    if not 1 <= a.twins <= MAX_TWINS:
        raise InputError(
            f"--twins must be between 1 and {MAX_TWINS}, got {a.twins}; e.g. --twins 16"
        )
    # What the parameters were tuned on (their provenance) is the nominal run unless a
    # flag changes it; the --friction / --delay / --noise flags change the tuned twin.
    params_file = TunedFile.read(a.params) if a.params.is_file() else None  # else: said below
    tuned = params_file.tuned_run() if params_file is not None else None
    given = task_fields(a, base_twin=tuned.config.twin if tuned is not None else None)
    flags = flags_of({k: v for k, v in given.items() if k != "payload_mass"})
    task, conditions = nominal_run(params_file, given, a.seed, a.mpc_latency, flags)
    # the box: --ranges, else the nominal twin's own [uncertainty], else the defaults
    ranges = load_ranges(a.ranges) if a.ranges is not None else task.twin.uncertainty
    ranges = DEFAULT_RANGES if ranges is None else ranges
    out = a.out if a.out is not None else default_out(a.params)
    s = run_robustness(
        params_file or a.params,
        task,
        out,
        twins=a.twins,
        seed=a.seed,
        ranges=ranges,
        workers=a.workers,
        executor=a.executor or "local",
        overwrite=a.overwrite,
        progress=not a.quiet,
        conditions=conditions,
    )
    return _said(s)


def _said(s: dict) -> int:
    """Print the summary (and how to go on after an interruption); the exit code."""
    print_summary(s)
    if s["status"] == "interrupted":
        print(
            f"twin-cosim robustness: interrupted; partial results in {s['out']}; go on with: "
            f"twin-cosim robustness --resume {s['out']}",
            file=sys.stderr,
        )
    return int(s["exit_code"])


def _resume(a: argparse.Namespace) -> int:
    from twin_cosim.tuning.robustness import resume_robustness

    kept = ("command", "func", "resume", "workers", "executor", "quiet")  # the rest: the record
    given = [
        f"--{k.replace('_', '-')}"
        for k, v in vars(a).items()
        if k not in kept and not (v is None or v is False or v == [])  # 0 is given
    ]
    if given:
        raise InputError(
            f"--resume goes on with what the check ran with (its robustness.json): "
            f"{', '.join(given)} cannot apply; leave {'them' if len(given) > 1 else 'it'} out, "
            "or start a new check into another --out"
        )
    s = resume_robustness(a.resume, workers=a.workers, executor=a.executor, progress=not a.quiet)
    if s["resumed"] == 0 and s["status"] == "complete":  # nothing was left
        print(f"{a.resume}: every run was done; nothing was left to run")
    elif s["resumed"]:
        kept = s["runs"]["done"] - s["resumed"]
        print(f"resumed {a.resume}: {kept} runs kept, {s['resumed']} run now")
    return _said(s)


def print_summary(s: dict) -> None:
    def mm(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    inp = s["inputs"]
    lines = [
        f"plant {inp['plant']}: nominal twin + {inp['n_twins']} perturbed twins (seed "
        f"{inp['seed']}), {s['runs']['done']} of {s['runs']['total']} runs"
    ]
    for ps, p in s["params"].items():
        nominal = p["nominal"]
        if nominal is None:
            nom = "not run"
        else:
            nom = f"{mm(nominal['mean_mm'])} mm" if nominal["status"] == "ok" else nominal["status"]
        e = p["mean_error_mm"]
        lines.append(
            f"{ps:>7}: nominal {nom}; perturbed mean error median {mm(e['median'])}, "
            f"worst {mm(e['worst'])} mm, max {mm(p['max_error_mm']['worst'])} mm; "
            f"{p['failed']} of {p['runs']} failed ({p['diverged']} diverged)"
            + (
                f"; deploy's watchdogs would stop {p['watchdog_stops']} of the rest"
                if p.get("watchdogs_unknown", p["ok"]) < p["ok"]
                else ""
            )
        )
    imp = s["improvement"]
    if imp["nominal"] is not None:
        line = f"improvement (1 - tuned / default): {100 * imp['nominal']:.0f}% on the nominal twin"
        p = imp["perturbed"]
        if p["median"] is not None:
            line += (
                f"; on the perturbed twins median {100 * p['median']:.0f}%, "
                f"worst {100 * p['worst']:.0f}%"
            )
        if imp["kept"]["median"] is not None:
            line += (
                f" (kept: median {100 * imp['kept']['median']:.0f}%, "
                f"worst {100 * imp['kept']['worst']:.0f}%)"
            )
        lines.append(f"{line}; tuned better on {imp['tuned_better']} of {imp['compared']}")
    latency = s["inputs"].get("mpc_latency")
    if latency is not None:
        lines.append(f"MPC latency in every run: {latency * 1e3:.3f} ms")
    if s["inputs"].get("conditions"):
        lines.append(f"task, plant, twin and latency: {s['inputs']['conditions']}")
    lines.append(f"results: {s['out']}/report.md")
    print("\n".join(lines))

"""``twin-cosim run``: one closed-loop run, a thin shell over
``controller.closed_loop.simulate``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twin_cosim.cli import DefaultsHelpFormatter, summary
from twin_cosim.cli.task_args import add_task_arguments, run_config_from_args


def add_run_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help=summary("run"),
        description=(
            "Track a task-space trajectory with the torque MPC (Crocoddyl FDDP) and the "
            "500 Hz feedback on a plant of the twin. Writes timeseries.parquet, "
            "mpc_calls.parquet, summary.json, config.json, params.toml and PNG plots into "
            "--out, whole: the folder appears when the run ends (also when it diverged or "
            "was interrupted); a folder holding an earlier run is replaced only with "
            "--overwrite."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    add_task_arguments(p)
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        help="controller parameters (TOML/YAML/JSON; the file `tune` writes)",
    )
    p.add_argument(
        "--out",
        "--output-dir",
        dest="out",
        type=Path,
        default=Path("runs/latest"),
        help="output folder",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier run in --out (without it such a folder is refused)",
    )
    p.add_argument(
        "--mpc-threads",
        type=int,
        default=1,
        metavar="N",
        help="Crocoddyl's OpenMP threads for the MPC (1: 2 are 28%% faster on an idle "
        "2-core machine and 6x slower when another job holds a core; bench/README.md)",
    )
    p.add_argument(
        "--mpc-latency",
        default="0",
        metavar="measured|SECONDS",
        help="the MPC's computation latency: the plan computed from x(t) acts from t + "
        "latency, the previous one until then (as on the robot); 'measured': the median "
        "solve time of 100 solves on this machine, recorded in config.json",
    )
    p.add_argument("--seed", type=int, default=0, help="seed for every random block")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)


def cmd_run(a: argparse.Namespace) -> int:
    from twin_cosim.controller.closed_loop import simulate

    # simulate() checks every input (plant, FMU, IK along the path, the output folder)
    # before it writes anything.
    config = with_mpc_latency(run_config_from_args(a), a.mpc_latency)
    result = simulate(config, out_dir=a.out, progress=not a.quiet, overwrite=a.overwrite)
    print_summary(result.summary, a.out)
    s = result.summary
    if s["status"] in ("diverged", "error"):
        # stdout has the summary; the failure itself is a user-facing error: one line
        # on stderr, like every other.
        print(f"twin-cosim run: {s['status']}: {s['reason']}", file=sys.stderr)
    elif s["status"] == "interrupted":
        print(f"twin-cosim run: interrupted; partial results in {a.out}", file=sys.stderr)
    return result.exit_code


def print_summary(s: dict, out: Path) -> None:
    e, m = s["tracking_error_mm"], s["mpc"]
    st = m["solve_time_ms"]
    lines = [f"status: {s['status']}" + (f" ({s['reason']})" if s["reason"] else "")]
    if e["mean"] is not None:
        lines.append(
            f"tracking error: {e['mean']:.2f} +- {e['std']:.2f} mm average, {e['max']:.2f} mm max"
            "   (paper, default parameters: 2.29 +- 0.15 / 3.81 mm)"
        )
    if st["median"] is not None:
        lines.append(
            f"MPC: {m['calls']} calls at {m['rate_hz']:g} Hz, solve median {st['median']:.3f} ms, "
            f"p99 {st['p99']:.3f} ms, {m['iterations_mean']:.3f} iterations per call"
        )
    if s["real_time_factor"]:
        lines.append(
            f"simulated {s['simulated_time']:.2f} s in {s['wall_time']:.2f} s "
            f"(real-time factor {s['real_time_factor']:.1f})"
        )
    lines.append(f"results: {out}/summary.json")
    print("\n".join(lines))


def with_mpc_latency(config, text: str):
    """``config`` with ``--mpc-latency`` (seconds, or 'measured' on this machine)."""
    from dataclasses import replace

    from twin_cosim.controller.closed_loop import resolve_mpc_latency

    return replace(config, mpc_latency=resolve_mpc_latency(config, text, where="--mpc-latency"))

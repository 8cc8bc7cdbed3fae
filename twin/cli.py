"""``twin-cosim``: a thin command-line shell over the Python API.

Every command calls one public function (``controller.closed_loop.simulate`` for
``run``, ``twin.fmu_build`` for ``fmu``, ...). Exit codes: 0 success, 2 bad input,
3 the run diverged, 4 a component failed, 130 interrupted (partial results kept).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

EXIT_BAD_INPUT = 2


class CliError(Exception):
    """Bad input: printed as one line, exit code 2."""


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise CliError(f"{what} must be {n} numbers like 'x,y,z', got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise CliError(f"{what} must be {n} finite numbers like 'x,y,z', got {text!r}")
    return vals


def _start_values(items: list[str]) -> tuple[tuple[str, float], ...]:
    out = []
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise CliError(f"--start-value expects NAME=VALUE, got {item!r}")
        try:
            out.append((name.strip(), float(value)))
        except ValueError:
            raise CliError(f"--start-value {name}: {value!r} is not a number") from None
    return tuple(out)


def add_task_arguments(p: argparse.ArgumentParser, defaults: bool = True) -> None:
    """The flags that describe a closed-loop task, shared by ``run`` and ``tune``.
    defaults=False leaves them None, so that a command can tell what was given."""
    from controller.closed_loop import MPC_RATES
    from controller.trajectories import DEFAULT_CENTER, PLANES, TRAJECTORY_KINDS

    def d(value):
        return value if defaults else None

    p.add_argument(
        "--plant",
        default=d("pinocchio"),
        help="the robot model stepped by the master: 'pinocchio', 'exudyn' or the path "
        "of an FMI 2.0 co-simulation FMU (e.g. fmus/ur10e.fmu)",
    )
    p.add_argument(
        "--trajectory",
        default=d("hexagon"),
        choices=TRAJECTORY_KINDS,
        help="reference path shape (default hexagon)",
    )
    p.add_argument(
        "--size",
        type=float,
        default=d(0.10),
        help="side length [m] of a square or hexagon, radius [m] of a circle (default 0.10)",
    )
    p.add_argument(
        "--center",
        nargs="+",
        metavar="X Y Z",
        default=d([f"{c:g}" for c in DEFAULT_CENTER]),
        help="centre of the path in the robot's base frame [m], as 'X Y Z' or 'X,Y,Z' "
        f"(default {' '.join(f'{c:g}' for c in DEFAULT_CENTER)})",
    )
    p.add_argument(
        "--plane",
        default=d("xy"),
        choices=sorted(PLANES),
        help="plane of the path (default xy: horizontal)",
    )
    p.add_argument(
        "--tilt",
        type=float,
        default=d(0.0),
        help="alternate the tool orientation at the vertices by +-TILT degrees",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=d(30.0),
        help="time to go once around the path [s] (phi = t / duration; default 30)",
    )
    p.add_argument(
        "--stop-time", type=float, default=None, help="simulated time [s] (default: the duration)"
    )
    p.add_argument(
        "--mpc-rate",
        type=float,
        default=d(250.0),
        choices=MPC_RATES,
        help="MPC update rate [Hz] (default 250); feedback and plant run at 500 Hz",
    )
    p.add_argument(
        "--plan",
        dest="plan_mode",
        default=d("interpolate"),
        choices=("interpolate", "hold"),
        help="how the feedback reads the plan between MPC updates",
    )
    p.add_argument("--payload", type=float, default=d(0.0), help="payload mass on tool0 [kg]")
    p.add_argument(
        "--twin",
        type=Path,
        default=None,
        metavar="FILE",
        help="twin file (TOML) with [friction], [delay], [noise] tables",
    )
    p.add_argument(
        "--friction",
        action="store_true",
        default=None,
        help="joint friction on (twin/friction.py's coefficients unless --twin gives others)",
    )
    p.add_argument(
        "--delay",
        type=float,
        default=None,
        metavar="SECONDS",
        help="actuation delay, a multiple of 2 ms (e.g. 0.004)",
    )
    p.add_argument(
        "--noise",
        action="store_true",
        default=None,
        help="Gaussian noise on the measured q and v (seeded by --seed)",
    )
    p.add_argument(
        "--start-value",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="FMU start value (repeatable), e.g. --start-value internal_step=0.0005",
    )


def add_run_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="simulate the torque MPC on the twin and report tracking and solve times",
        description=(
            "Track a task-space trajectory with the torque MPC (Crocoddyl FDDP) and the "
            "500 Hz feedback on a plant of the twin. Writes timeseries.parquet, "
            "mpc_calls.parquet, summary.json, config.json, params.toml and PNG plots into "
            "--out."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
    p.add_argument("--seed", type=int, default=0, help="seed for every random block")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)


def task_fields(a: argparse.Namespace) -> dict:
    """RunConfig fields for the task flags that were given (None means not given)."""
    raw = {
        "plant": a.plant,
        "trajectory": a.trajectory,
        "size": a.size,
        "center": None if a.center is None else _floats(",".join(a.center), 3, "--center"),
        "duration": a.duration,
        "stop_time": a.stop_time,
        "plane": a.plane,
        "tilt_deg": a.tilt,
        "mpc_rate": a.mpc_rate,
        "plan_mode": a.plan_mode,
        "start_values": _start_values(a.start_value) or None,
        "payload_mass": a.payload,
        "twin": twin_config_from_args(a),
    }
    return {k: v for k, v in raw.items() if v is not None}


def twin_config_from_args(a: argparse.Namespace):
    """--twin FILE, then --friction / --delay / --noise on top; None if none given."""
    from dataclasses import replace

    from twin.friction import FrictionParams
    from twin.twin_config import NoiseParams, TwinConfig, load_twin_config

    if a.twin is None and a.friction is None and a.delay is None and a.noise is None:
        return None
    cfg = load_twin_config(a.twin) if a.twin is not None else TwinConfig()
    if a.friction and cfg.friction is None:
        cfg = replace(cfg, friction=FrictionParams())
    if a.delay is not None:
        cfg = replace(cfg, delay=a.delay)
    if a.noise and cfg.noise is None:
        cfg = replace(cfg, noise=NoiseParams())
    return cfg


def run_config_from_args(a: argparse.Namespace):
    """The RunConfig a parsed ``run`` command line describes."""
    from controller.closed_loop import RunConfig
    from controller.params import MpcParams, load_params

    params = load_params(a.params) if a.params is not None else MpcParams()
    return RunConfig(**task_fields(a), params=params, seed=a.seed)


def cmd_run(a: argparse.Namespace) -> int:
    from controller.closed_loop import simulate

    # simulate() checks every input (and IK along the path) before it writes anything.
    result = simulate(run_config_from_args(a), out_dir=a.out, progress=not a.quiet)
    print_summary(result.summary, a.out)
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


def build_parser() -> argparse.ArgumentParser:
    from twin import __version__

    parser = argparse.ArgumentParser(
        prog="twin-cosim",
        description="Co-simulation digital twin of a UR10e for torque-level MPC.",
    )
    parser.add_argument("--version", action="version", version=f"twin-cosim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_run_command(sub)
    _optional_commands(sub)
    return parser


def _optional_commands(sub: argparse._SubParsersAction) -> None:
    """Commands whose modules live beside their code; each registers its own parser."""
    from tuning.cli import add_tune_commands
    from twin.fmu_cli import add_fmu_commands

    add_fmu_commands(sub)
    add_tune_commands(sub)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    try:
        return int(a.func(a) or 0)
    except (CliError, ValueError, FileNotFoundError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"twin-cosim {a.command}: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"twin-cosim {a.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The flags that describe a closed-loop task, shared by ``run``, ``tune``, ``deploy``
and ``robustness``, and their translation into ``RunConfig`` fields."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from pathlib import Path

from twin_cosim.controller.trajectories import MAX_TILT_DEG
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.plants import check_start_values
from twin_cosim.twin.timebase import MAX_STOP_TIME
from twin_cosim.twin.twin_config import MAX_DELAY, MAX_PAYLOAD_KG


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"{what} must be {n} numbers like 'x,y,z', got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{what} must be {n} finite numbers like 'x,y,z', got {text!r}")
    return vals


def _start_values(items: list[str]) -> tuple[tuple[str, float], ...]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"--start-value expects NAME=VALUE, got {item!r}")
        try:
            number = float(value)
        except ValueError:
            raise InputError(f"--start-value {name}: {value!r} is not a number") from None
        if not math.isfinite(number):
            raise InputError(f"--start-value {name}: must be a finite number, got {value!r}")
        if name in out:
            # The FMU would silently take the last one; the user meant one of them.
            raise InputError(f"--start-value {name} is given twice; give each name once")
        out[name] = number
    return tuple(out.items())


# (flag, Namespace attribute, the test a finite value must pass, the rule, an example).
# argparse's float() takes 'nan', 'inf' and any sign; a NaN would only show up later as a
# diverged run, a tilt of 400 degrees not at all.
NUMBER_RULES: tuple[tuple[str, str, Callable[[float], bool], str, str], ...] = (
    ("--size", "size", lambda x: x > 0,
     "trajectory size must be > 0 m (side of a square or hexagon, radius of a circle)", "0.10"),
    ("--duration", "duration", lambda x: x > 0,
     "duration must be > 0 s (one lap of the path)", "30"),
    ("--stop-time", "stop_time", lambda x: 0 < x < MAX_STOP_TIME,
     f"stop time must be > 0 and < {MAX_STOP_TIME:g} s", "5"),
    ("--payload", "payload", lambda x: 0 <= x <= MAX_PAYLOAD_KG,
     f"payload mass must be in [0, {MAX_PAYLOAD_KG:g}] kg", "2.5"),
    ("--tilt", "tilt", lambda x: abs(x) < MAX_TILT_DEG,
     f"tilt must be between -{MAX_TILT_DEG:g} and {MAX_TILT_DEG:g} degrees "
     "(neighbouring vertices differ by twice it)", "10"),
    ("--delay", "delay", lambda x: 0 <= x <= MAX_DELAY,
     f"delay must be in [0, {MAX_DELAY:g}] s", "0.004"),
)  # fmt: skip


def check_task_numbers(a: argparse.Namespace) -> None:
    """Range checks of the numeric task flags that were given, naming the flag."""
    for flag, attribute, test, rule, example in NUMBER_RULES:
        value = getattr(a, attribute)
        if value is not None and not (math.isfinite(value) and test(value)):
            raise InputError(f"{flag}: {rule}, got {value:g}; e.g. {flag} {example}")
    if a.trajectory == "circle" and a.tilt:
        # A circle has no vertices to alternate the orientation at: it would do nothing.
        raise InputError("--tilt applies to the vertices of a square or hexagon; a circle has none")


def add_task_arguments(
    p: argparse.ArgumentParser, defaults: bool = True, default_text: str | None = None
) -> None:
    """The flags that describe a closed-loop task, shared by ``run`` and ``tune``.
    defaults=False leaves them None, so that a command can tell what was given;
    ``default_text`` replaces the defaults the help states, for a command whose defaults
    come from elsewhere (robustness: the task the parameters were tuned on)."""
    first = len(p._actions)
    _add_task_arguments(p, defaults)
    if default_text is not None:
        for action in p._actions[first:]:
            if action.help:
                action.help = _STATED_DEFAULT.sub(rf"\1{default_text}", action.help)


_STATED_DEFAULT = re.compile(r"([(;] ?)default:? [^);]+(?=\))")


def _add_task_arguments(p: argparse.ArgumentParser, defaults: bool) -> None:
    from twin_cosim.controller.run_config import MPC_RATES
    from twin_cosim.controller.trajectories import DEFAULT_CENTER, PLANES, TRAJECTORY_KINDS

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
        help="alternate the tool orientation at the vertices of a square or hexagon by "
        f"+-TILT degrees (|TILT| < {MAX_TILT_DEG:g}; default 0)",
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
        help="how the feedback reads the plan between MPC updates (default interpolate)",
    )
    p.add_argument(
        "--payload", type=float, default=d(0.0), help="payload mass on tool0 [kg] (default 0)"
    )
    p.add_argument(
        "--twin",
        type=Path,
        default=None,
        metavar="FILE",
        help="twin file (TOML): any of [payload], [armature], [kinematics], [friction], "
        "[delay], [noise] (validate --calibrate writes one)",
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
        help="Gaussian noise on the measured q and v (seeded by --seed; deploy: by 0)",
    )
    p.add_argument(
        "--start-value",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="start value of a parameter of an FMU plant (repeatable; FMU plants only), "
        "e.g. --start-value internal_step=0.0005",
    )


def task_fields(a: argparse.Namespace, base_twin=None) -> dict:
    """RunConfig fields for the task flags that were given (None means not given).
    ``base_twin``: the twin that --friction / --delay / --noise change when no --twin
    file is given (default: the ideal twin). Raises InputError, naming the flag, for a
    value no run can use."""
    check_task_numbers(a)
    start_values = _start_values(a.start_value)
    check_start_values(a.plant, start_values)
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
        "start_values": start_values or None,
        "payload_mass": a.payload,
        "twin": twin_config_from_args(a, base_twin),
    }
    return {k: v for k, v in raw.items() if v is not None}


_FLAG_OF = {"tilt_deg": "--tilt", "plan_mode": "--plan", "start_values": "--start-value",
            "payload_mass": "--payload", "twin": "--twin/--friction/--delay/--noise"}  # fmt: skip


def flags_of(fields: dict) -> list[str]:
    """The flags that gave these ``task_fields``, for saying what changed a task."""
    return [_FLAG_OF.get(k, "--" + k.replace("_", "-")) for k in fields]


def twin_config_from_args(a: argparse.Namespace, base=None):
    """--twin FILE (else ``base``, else the ideal twin), then --friction / --delay /
    --noise on top; None if none given."""
    from dataclasses import replace

    from twin_cosim.twin.friction import FrictionParams
    from twin_cosim.twin.twin_config import (
        NoiseParams,
        TwinConfig,
        check_delay_period,
        load_twin_config,
    )

    if a.twin is None and a.friction is None and a.delay is None and a.noise is None:
        return None
    if a.twin is not None:
        cfg = load_twin_config(a.twin)
    else:
        cfg = base if base is not None else TwinConfig()
    if a.friction and cfg.friction is None:
        cfg = replace(cfg, friction=FrictionParams())
    if a.delay is not None:
        check_delay_period(a.delay, "--delay")  # a twin file's is checked as it is read
        cfg = replace(cfg, delay=a.delay)
    if a.noise and cfg.noise is None:
        cfg = replace(cfg, noise=NoiseParams())
    return cfg


def run_config_from_args(a: argparse.Namespace):
    """The RunConfig a parsed ``run`` command line describes."""
    from twin_cosim.controller.closed_loop import RunConfig
    from twin_cosim.controller.mpc_config import MpcConfig
    from twin_cosim.controller.params import MpcParams, load_params

    check_seed(a.seed)
    params = load_params(a.params) if a.params is not None else MpcParams()
    mpc = MpcConfig(nthreads=a.mpc_threads)
    return RunConfig(params=params, mpc=mpc, seed=a.seed).with_fields(**task_fields(a))


def check_seed(seed: int | None, flag: str = "--seed") -> None:
    """numpy refuses a negative seed deep inside a run, without naming the flag."""
    if seed is not None and seed < 0:
        raise InputError(f"{flag} must be a non-negative integer, got {seed}; e.g. {flag} 0")

"""``twin-cosim fmu build | validate | info``: the FMU commands, over ``twin.fmu``.

Exit codes (``twin.outcome.ExitCode``): 0 done / valid; 1 problems found (``validate``,
or the build's own check of what it built, or the build failed: compiler, model); 2 bad
input: a missing path, a folder given as the FMU, an output path that cannot be written
or does not end in ``.fmu`` (raised as ``InputError`` and printed as one line by
``twin_cosim.cli.main``).
"""

from __future__ import annotations

import argparse
import sys

from twin_cosim.cli import DefaultsHelpFormatter, summary
from twin_cosim.twin.outcome import ExitCode


def _build(args: argparse.Namespace) -> int:
    from twin_cosim.twin.fmu import FmuBuildError
    from twin_cosim.twin.fmu.inspection import validate_fmu
    from twin_cosim.twin.fmu.pack import build_fmu

    twin = None
    if args.twin is not None:
        from twin_cosim.twin.twin_config import load_twin_config

        twin = load_twin_config(args.twin)
    try:
        path = build_fmu(args.output, twin=twin)
    except FmuBuildError as e:  # multi-line (the compiler's output): printed whole
        print(f"twin-cosim fmu build: error: {e}", file=sys.stderr)
        return ExitCode.PROBLEMS
    problems = validate_fmu(path)
    for p in problems:
        print(f"problem: {p}", file=sys.stderr)
    print(f"built {path}")
    return ExitCode.PROBLEMS if problems else ExitCode.OK


def _validate(args: argparse.Namespace) -> int:
    from twin_cosim.twin.fmu.inspection import validate_fmu

    problems = validate_fmu(args.path)  # InputError (exit 2) for a missing path, a folder
    for p in problems:
        print(f"problem: {p}")
    print(f"{args.path}: {len(problems)} problem(s)" if problems else f"{args.path}: valid")
    return ExitCode.PROBLEMS if problems else ExitCode.OK


def _info(args: argparse.Namespace) -> int:
    from twin_cosim.twin.fmu.inspection import fmu_info

    print(fmu_info(args.path))  # FmuError (exit 2) for a missing, broken or unusable file
    return ExitCode.OK


def add_fmu_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``fmu build [--output PATH]``, ``fmu validate PATH``, ``fmu info PATH``.
    Each sub-command sets ``func`` (called with the parsed namespace, returns the exit
    code)."""
    from twin_cosim.twin.fmu.locations import DEFAULT_OUTPUT

    p = subparsers.add_parser(
        "fmu",
        help=summary("fmu"),
        description="The UR10e plant as a native FMI 2.0 Co-Simulation FMU (C).",
    )
    sub = p.add_subparsers(dest="fmu_command", metavar="SUBCOMMAND")
    sub.required = True
    b = sub.add_parser(
        "build",
        help="generate the headers from the model, compile with gcc, pack the .fmu",
        description="Build the UR10e FMU. The default output is fmus/ur10e.fmu in a "
        "checkout, ~/.cache/twin-cosim/ur10e.fmu (XDG_CACHE_HOME) in an installed package.",
        formatter_class=DefaultsHelpFormatter,
    )
    b.add_argument(
        "--output", default=str(DEFAULT_OUTPUT), help="FMU file to write (a name ending in .fmu)"
    )
    b.add_argument(
        "--twin",
        metavar="FILE",
        help="a twin file (e.g. validate --calibrate's twin.toml): its payload, armature, "
        "friction, delay and noise become the FMU's start values, for other FMI tools "
        "(twin-cosim's runs set them from their own --twin)",
    )
    b.set_defaults(func=_build)
    v = sub.add_parser(
        "validate",
        help="check an FMU (archive, description, binary: loaded in a child process); "
        "exit 0 valid, 1 problems found, 2 bad input",
    )
    v.add_argument("path", help="the .fmu file")
    v.set_defaults(func=_validate)
    i = sub.add_parser("info", help="print an FMU's model info and variables")
    i.add_argument("path", help="the .fmu file")
    i.set_defaults(func=_info)
    return p

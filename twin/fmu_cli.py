"""``twin-cosim fmu build | validate | info``: the FMU commands, over ``twin.fmu_build``."""

from __future__ import annotations

import argparse
import sys

MAX_EXIT_PROBLEMS = 125


def _build(args: argparse.Namespace) -> int:
    from twin.fmu_build import FmuBuildError, build_fmu, validate_fmu

    try:
        path = build_fmu(args.output)
    except FmuBuildError as e:
        print(f"twin-cosim fmu build: error: {e}", file=sys.stderr)
        return 1
    problems = validate_fmu(path)
    for p in problems:
        print(f"problem: {p}", file=sys.stderr)
    print(f"built {path}")
    return min(len(problems), MAX_EXIT_PROBLEMS)


def _validate(args: argparse.Namespace) -> int:
    from twin.fmu_build import validate_fmu

    problems = validate_fmu(args.path)
    for p in problems:
        print(f"problem: {p}")
    print(f"{args.path}: {len(problems)} problem(s)" if problems else f"{args.path}: valid")
    return min(len(problems), MAX_EXIT_PROBLEMS)


def _info(args: argparse.Namespace) -> int:
    from pathlib import Path

    from twin.fmu_build import fmu_info

    if not Path(args.path).is_file():
        raise FileNotFoundError(f"{args.path}: no such file")
    print(fmu_info(args.path))
    return 0


def add_fmu_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``fmu build [--output PATH]``, ``fmu validate PATH``, ``fmu info PATH``.
    Each sub-command sets ``func`` (called with the parsed namespace, returns the exit
    code)."""
    from twin.fmu_build import DEFAULT_OUTPUT

    p = subparsers.add_parser(
        "fmu",
        help="build, validate or inspect the UR10e FMI 2.0 co-simulation FMU",
        description="The UR10e plant as a native FMI 2.0 Co-Simulation FMU (C).",
    )
    sub = p.add_subparsers(dest="fmu_command", metavar="SUBCOMMAND")
    sub.required = True
    b = sub.add_parser(
        "build",
        help="generate the headers from the model, compile with gcc, pack the .fmu",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    b.add_argument("--output", default=str(DEFAULT_OUTPUT), help="FMU file to write")
    b.set_defaults(func=_build)
    v = sub.add_parser(
        "validate",
        help="check an FMU with fmpy's validation; exit code = number of problems",
    )
    v.add_argument("path", help="the .fmu file")
    v.set_defaults(func=_validate)
    i = sub.add_parser("info", help="print an FMU's model info and variables")
    i.add_argument("path", help="the .fmu file")
    i.set_defaults(func=_info)
    return p


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m twin.fmu_cli fmu validate X.fmu``)."""
    parser = argparse.ArgumentParser(prog="twin-cosim")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_fmu_commands(sub)
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

"""``twin-cosim``: a thin command-line shell over the Python API, one module per command.

Each command parses its flags and calls one public function (``run``:
``controller.closed_loop.simulate``; ``fmu``: ``twin.fmu.pack.build_fmu``,
``twin.fmu.inspection.validate_fmu`` / ``fmu_info``; ``tune``:
``tuning.run_study`` / ``tuning.resume_study``; ``report``: ``tuning.report.make_report``;
``validate``: ``validation.validate.validate``; ``deploy``: ``controller.deploy.deploy``;
``serve``: ``twin.serve.serve``; ``robustness``: ``tuning.robustness.run_robustness``).
Only the command being run is imported (``COMMANDS``). Every failure ends here, is
classified once (``twin.outcome.classify``) and printed as one line on stderr with the
exit code of ``twin.outcome.ExitCode``.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import sys
import traceback

from twin_cosim.twin.outcome import ExitCode, classify, stop_on_first_interrupt


class OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line on stderr (``twin-cosim run: error: ...``), exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(ExitCode.BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``(default: X)`` after a flag's help only where it says something: not for a flag
    whose help already names its default, nor for None, False or [] (the flag's absence,
    whose meaning the help states; argparse's own class prints ``(default: None)``)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        d = action.default
        # by identity: 0 and 0.0 compare equal to False, and a default of 0 says something
        if "default" in text or d is None or d is False or d == [] or d is argparse.SUPPRESS:
            return text
        return super()._get_help_string(action)


# The commands, in the order --help lists them: (module, function that adds its parser,
# one-line summary). Only the command being run is imported: each pulls in its own
# libraries (the solver, the surrogates, the log checks), and --help needs none of them.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": (
        "twin_cosim.cli.run",
        "add_run_command",
        "simulate the torque MPC on the twin and report tracking and solve times",
    ),
    "fmu": (
        "twin_cosim.cli.fmu",
        "add_fmu_commands",
        "build, validate or inspect the UR10e FMI 2.0 co-simulation FMU",
    ),
    "tune": (
        "twin_cosim.cli.tune",
        "add_tune_command",
        "tune the MPC weights and feedback gains on the twin (Bayesian optimisation)",
    ),
    "report": (
        "twin_cosim.cli.report",
        "add_report_command",
        "plots and the paper's table from one or more studies",
    ),
    "validate": (
        "twin_cosim.cli.validate",
        "add_validate_command",
        "hold the twin against a log recorded on the robot (ur_rtde / RTDE record.py)",
    ),
    "deploy": (
        "twin_cosim.cli.deploy",
        "add_deploy_command",
        "run tuned gains on the UR10e through ur_rtde (without --robot-ip: the same "
        "real-time controller against the twin)",
    ),
    "serve": (
        "twin_cosim.cli.serve",
        "add_serve_command",
        "run the twin in real time behind the robot's RTDE interface (port 30004)",
    ),
    "robustness": (
        "twin_cosim.cli.robustness",
        "add_robustness_command",
        "run tuned and default parameters on perturbed twins: tracking error spread, "
        "divergences, the improvement kept",
    ),
}


def summary(command: str) -> str:
    """The one-line help of ``command`` (its module's parser and --help share it)."""
    return COMMANDS[command][2]


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole CLI's parser; with ``only``, that command's flags in full and every
    other command by name and summary alone (nothing of theirs imported)."""
    import importlib

    from twin_cosim import __version__

    parser = OneLineParser(
        prog="twin-cosim",
        description="Co-simulation digital twin of a UR10e for torque-level MPC.",
    )
    parser.add_argument("--version", action="version", version=f"twin-cosim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module, adder, text) in COMMANDS.items():
        if only is None or name == only:
            getattr(importlib.import_module(module), adder)(sub)
        else:
            sub.add_parser(name, help=text)
    return parser


def _command_parser(parser: argparse.ArgumentParser, a: argparse.Namespace):
    """The (sub)parser of the command ``a`` is for (``fmu build``: two levels down)."""
    for dest in ("command", "fmu_command"):
        action = next(
            (x for x in parser._actions if isinstance(x, argparse._SubParsersAction)), None
        )
        if action is None or getattr(a, dest, None) is None:
            break
        parser = action.choices[getattr(a, dest)]
    return parser


def _refuse_unrecognized(parser: argparse.ArgumentParser, extra: list[str]) -> None:
    """One line naming the command, what it does not know, and the flag meant if one is close."""
    flags = [o for action in parser._actions for o in action.option_strings]
    hints = []
    for x in extra:
        close = difflib.get_close_matches(x.split("=")[0], flags, n=1) if x.startswith("-") else []
        if close:
            hints.append(f"{x}: did you mean {close[0]}?")
    s = "s" if len(extra) > 1 else ""
    parser.error(f"unrecognized argument{s} {' '.join(extra)}" + "".join(f"; {h}" for h in hints))


# The library's messages name its parameters (``InputError.names``); the CLI says them
# as the flags that set them.
FLAG_OF = {
    "method": "--method", "n_init": "--init", "iterations": "--iterations",
    "patience": "--patience", "alpha": "--alpha", "seed": "--seed", "fidelity": "--fidelity",
    "promote_after": "--promote-after", "promote_top": "--promote-top",
    "high_share": "--high-share", "nuts_warmup": "--nuts-warmup",
    "nuts_samples": "--nuts-samples", "nuts_thinning": "--nuts-thinning",
    "refit_every": "--refit-every", "propose_ahead": "--propose-ahead",
    "workers": "--workers", "executor": "--executor", "preset": "--preset", "cost": "--cost",
    "nthreads": "--mpc-threads",
}  # fmt: skip


def in_flags(message: str, names: tuple[str, ...]) -> str:
    """``message`` with the parameters it names (``names``) said as their flags."""
    for name in names:
        if name in FLAG_OF:
            message = re.sub(rf"(?<![\w-]){re.escape(name)}(?![\w-])", FLAG_OF[name], message)
    return message


def entry() -> None:
    """The ``twin-cosim`` program: ``main``, then exit with its code. Where a call into
    ur_rtde is still running past its deadline (a robot that went away: deploy wrote
    its results and stopped waiting), the process ends without the interpreter's
    shutdown, which would free the library under that thread (a crash, seen once as
    SIGSEGV after a lost robot)."""
    code = main()
    io = sys.modules.get("twin_cosim.controller.ur_rtde_io")
    if io is not None and io.calls_left_running():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    parser = build_parser(only=args[0] if args and args[0] in COMMANDS else "")
    a, extra = parser.parse_known_args(argv)
    if extra:
        _refuse_unrecognized(_command_parser(parser, a), extra)
    name = " ".join(x for x in (a.command, getattr(a, "fmu_command", None)) if x)
    # SIGTERM as Ctrl-C; a second signal while the command stops is ignored, said once
    with stop_on_first_interrupt():
        try:
            return int(a.func(a) or 0)
        except Exception as e:
            code, msg = classify(e)
            msg = in_flags(msg, getattr(e, "names", ()))
            print(f"twin-cosim {name}: error: {msg}", file=sys.stderr)
            if os.environ.get("TWIN_COSIM_DEBUG"):
                traceback.print_exc()
            return int(code)
        except KeyboardInterrupt as e:
            code, msg = classify(e)
            print(f"twin-cosim {name}: {msg}", file=sys.stderr)
            return int(code)

"""``twin-cosim``: a thin command-line shell over the Python API, one module per command.

Each command parses its flags and calls one public function (``run``:
``controller.closed_loop.simulate``; ``fmu``: ``twin.fmu_build``; ``tune``:
``tuning.run_study`` / ``tuning.resume_study``; ``report``: ``tuning.report.make_report``;
``validate``: ``validation.validate.validate``; ``deploy``: ``controller.deploy.deploy``;
``serve``: ``twin.serve.serve``; ``robustness``: ``tuning.robustness.run_robustness``). Every
failure ends here, is
classified once (``twin.outcome.classify``) and printed as one line on stderr with the
exit code of ``twin.outcome.ExitCode``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback

from twin.outcome import ExitCode, classify, install_sigterm_handler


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


def build_parser() -> argparse.ArgumentParser:
    from twin import __version__
    from twin_cosim.cli.deploy import add_deploy_command
    from twin_cosim.cli.fmu import add_fmu_commands
    from twin_cosim.cli.report import add_report_command
    from twin_cosim.cli.robustness import add_robustness_command
    from twin_cosim.cli.run import add_run_command
    from twin_cosim.cli.serve import add_serve_command
    from twin_cosim.cli.tune import add_tune_command
    from twin_cosim.cli.validate import add_validate_command

    parser = OneLineParser(
        prog="twin-cosim",
        description="Co-simulation digital twin of a UR10e for torque-level MPC.",
    )
    parser.add_argument("--version", action="version", version=f"twin-cosim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_run_command(sub)
    add_fmu_commands(sub)
    add_tune_command(sub)
    add_report_command(sub)
    add_validate_command(sub)
    add_deploy_command(sub)
    add_serve_command(sub)
    add_robustness_command(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    name = " ".join(x for x in (a.command, getattr(a, "fmu_command", None)) if x)
    previous = signal.getsignal(signal.SIGTERM)
    try:
        install_sigterm_handler()
    except ValueError:  # not the main thread: leave SIGTERM alone
        previous = None
    try:
        return int(a.func(a) or 0)
    except Exception as e:
        code, msg = classify(e)
        print(f"twin-cosim {name}: error: {msg}", file=sys.stderr)
        if os.environ.get("TWIN_COSIM_DEBUG"):
            traceback.print_exc()
        return int(code)
    except KeyboardInterrupt as e:
        code, msg = classify(e)
        print(f"twin-cosim {name}: {msg}", file=sys.stderr)
        return int(code)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)

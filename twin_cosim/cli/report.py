"""``twin-cosim report``: plots and the paper's table from studies, over
``tuning.report.make_report``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_report_command(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "report",
        help="plots and the paper's table from one or more studies",
        description="Plots (best cost, methods compared, parameter importance, tracking "
        "error default against tuned) and a table of average / maximum tracking error; "
        "given several seeds of a method, one band and one table row per method (best J "
        "mean, spread and worst seed, both errors, trials to 95% of the final "
        "improvement, wall time).",
    )
    r.add_argument("studies", type=Path, nargs="+", help="study folders")
    r.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: the first study); report.md and the plots there are "
        "rewritten each time (a view of the studies, redrawn as they grow)",
    )
    r.add_argument(
        "--no-runs",
        action="store_true",
        help="do not re-simulate default and tuned for the tracking plot",
    )
    r.set_defaults(func=cmd_report)


def cmd_report(a: argparse.Namespace) -> int:
    from twin_cosim.tuning.report import make_report

    path = make_report(a.studies, a.out or a.studies[0], runs=not a.no_runs)
    print(path.read_text())
    print(f"report: {path}", file=sys.stderr)
    return 0

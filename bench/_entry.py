"""The one way a bench script ends: its exit code, or 130 and one line on Ctrl-C.

A benchmark stopped halfway is normal (they run for minutes to hours); a traceback from
wherever the interrupt landed says nothing the user needs. Scripts that store as they go
(bench_synthetic, bench_propose_memory, ...) say so in their own docstrings."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path


def run(main: Callable[[], int | None]) -> None:
    try:
        code = main()
    except KeyboardInterrupt:
        print(f"{Path(sys.argv[0]).name}: interrupted", file=sys.stderr)
        code = 130
    raise SystemExit(code or 0)


def stop_if_interrupted(summary: dict) -> dict:
    """``summary`` unless its run was stopped by Ctrl-C or SIGTERM: a closed-loop run
    catches those to record what it ran (``controller.closed_loop.simulate``), so a loop
    over runs has to stop itself, or one Ctrl-C would end one row and the rest go on."""
    if summary["status"] == "interrupted":
        raise KeyboardInterrupt
    return summary

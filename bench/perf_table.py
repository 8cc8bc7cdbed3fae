"""Issue 8's whole performance table in one command.

    .venv/bin/python bench/perf_table.py [--repeats 3] [--baseline DIR]
        [--study-init 10 --study-iterations 10] [--studies STUDY ...] [--skip PART ...]

Parts (each a markdown table on stdout):

- ``loop``: the paper's task (hexagon 10 cm, 30 s, defaults) on each plant, one
  Crocoddyl thread: real-time factor, solve, MPC set-up per call, feedback / plant /
  observers per tick (``bench/bench_loop.py``; ``--baseline`` adds another checkout's
  rows, measured in the same sitting);
- ``threads``: the FMU plant with 1 and 2 Crocoddyl threads, idle and with one core busy;
- ``study``: a new MAP-SAAS study at two fidelities on two workers
  (``--study-init`` LHS + ``--study-iterations`` BO trials; 100 + 200 is the paper's size,
  about 20-30 minutes here), and every ``--studies`` folder already run, each with its
  wall time split into simulating, fitting, proposing and idle workers (``result.json``).

The machine should be otherwise idle: check ``ps`` first.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _entry import run

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("loop", "threads", "study")


def bench_loop(*args: str) -> None:
    subprocess.run([sys.executable, str(ROOT / "bench" / "bench_loop.py"), *args], check=True)


def study_rows(folders: list[Path]) -> None:
    head = (
        "study | trials | refit every | ahead | wall min | simulate s | fit s | propose s | "
        "waited s | proposals waited / ahead | worker idle | best J"
    )
    print("| " + head + " |")
    print("|" + "---|" * len(head.split("|")))
    for folder in folders:
        result = json.loads((folder / "result.json").read_text())
        settings = json.loads((folder / "study.json").read_text())
        tm = result["timing"]
        best = result["best"]["J"] if result["best"] else float("nan")
        cells = [
            folder.name,
            str(result["trials"]),
            str(settings.get("refit_every")),
            "on" if settings.get("propose_ahead") else "off",
            f"{tm['wall_s'] / 60:.1f}",
            f"{tm['simulate_s']:.0f}",
            f"{tm['fit_s']:.0f}",
            f"{tm['propose_s']:.0f}",
            f"{tm.get('critical_s', float('nan')):.0f}",
            f"{tm.get('proposals_critical', '-')} / {tm.get('proposals_ahead', '-')}",
            f"{100 * tm['worker_idle_fraction']:.0f}%",
            f"{best:.4f} ({result['best_fidelity']})",
        ]
        print("| " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to measure")
    ap.add_argument("--study-init", type=int, default=10)
    ap.add_argument("--study-iterations", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--studies", type=Path, nargs="*", default=[], help="studies already run")
    ap.add_argument("--skip", nargs="*", choices=PARTS, default=[])
    a = ap.parse_args()
    for folder in a.studies:
        if not (folder / "result.json").is_file():
            ap.error(f"{str(folder)!r} holds no finished study (no result.json)")
    base = ["--baseline", str(a.baseline)] if a.baseline else []
    reps = ["--repeats", str(a.repeats)]
    if "loop" not in a.skip:
        print("\n### Closed loop per plant (1 thread, idle)\n", flush=True)
        bench_loop(*reps, "--plants", "fmu", "pinocchio", "exudyn", *base)
    if "threads" not in a.skip:
        print("\n### Crocoddyl threads, idle and one core busy (FMU)\n", flush=True)
        bench_loop(*reps, "--plants", "fmu", "--threads", "1", "2", "--loaded")
    if "study" not in a.skip:
        folders = list(a.studies)
        with tempfile.TemporaryDirectory() as tmp:
            if a.study_iterations > 0:
                new = Path(tmp) / f"map-{a.study_init}+{a.study_iterations}-seed{a.seed}"
                cmd = [
                    str(Path(sys.executable).with_name("twin-cosim")),
                    "tune",
                    "--init",
                    str(a.study_init),
                    "--iterations",
                    str(a.study_iterations),
                    "--workers",
                    "2",
                    "--seed",
                    str(a.seed),
                    "--study",
                    str(new),
                    "--quiet",
                ]
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
                folders.append(new)
            print("\n### Where a study's wall time goes (2 workers)\n", flush=True)
            study_rows(folders)


if __name__ == "__main__":
    run(main)

"""Does the study's schedule cost optimisation quality? The every-trial refit with
proposals on the critical path (``--refit-every 1 --propose-ahead off``) against the
default schedule (``--refit-every 10 --propose-ahead on``), over several seeds, on the
synthetic problem (12-D, two active dimensions; the optimum is J = 0.8 / 3.6 + 0.2 = 0.4222).

    .venv/bin/python bench/bench_schedule_quality.py [--seeds 0 1 2 3 4] [--init 30]
        [--iterations 60] [--delay 0.3] [--method saasbo-map]

Each trial sleeps ``--delay`` seconds (two workers), so that proposals made ahead really
run while trials are in flight. Prints, per schedule, the best J of every seed, their
worst and median, and the median wall time; studies go to a temporary folder.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from _entry import run

from twin_cosim.tuning import StudySettings, SyntheticProblem, run_study

SCHEDULES = {
    "every-trial refit, no ahead": {"refit_every": 1, "propose_ahead": False},
    "refit every 10, ahead (default)": {"refit_every": 10, "propose_ahead": True},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--init", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--delay", type=float, default=0.3)
    ap.add_argument("--method", default="saasbo-map")
    a = ap.parse_args()
    problem = SyntheticProblem(delay=a.delay)
    print(f"{a.method}, {a.init} LHS + {a.iterations} BO, 2 workers, trials of {a.delay} s")
    print("| schedule | best J per seed | worst | median | wall s (median) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, schedule in SCHEDULES.items():
            best, wall = [], []
            for seed in a.seeds:
                settings = StudySettings(
                    method=a.method,
                    n_init=a.init,
                    iterations=a.iterations,
                    patience=a.iterations,
                    seed=seed,
                    fidelity="low",
                    workers=2,
                    **schedule,
                )
                folder = Path(tmp) / f"{schedule['refit_every']}-{seed}"
                result = run_study(settings, problem, folder)
                best.append(result["best"]["J"])
                wall.append(result["timing"]["wall_s"])
            cells = " ".join(f"{b:.4f}" for b in best)
            print(
                f"| {name} | {cells} | {max(best):.4f} | {statistics.median(best):.4f} | "
                f"{statistics.median(wall):.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    run(main)

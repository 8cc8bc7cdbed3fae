"""A constrained study's surrogate on its own stored trials: fit and proposal times.

    .venv/bin/python bench/bench_propose.py [--study bench/results/issue25-constrained/seed0]
        [--sizes 120 150 180] [--repeats 3]

For each size n: the study's first n trials as the training data and trial n as the one
still running (a pending point, as with two workers), then with fresh surrogates (one
torch thread, as a study's main process beside its two workers): the full fit of the
objective's GP and of the constraints' GP, the first proposal at the fidelity the study
was then at (which builds the GPs'
prediction caches) and a second one on the same fit. Prints medians over ``--repeats``.
In another tree (a ``git worktree`` of an earlier commit), through ``bench/in_tree.py``:

    cd /tmp/base && PYTHONPATH=/tmp/base /work/main/.venv/bin/python \\
        /work/main/bench/in_tree.py bench/bench_propose.py --study /work/main/bench/...
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from _entry import run

from twin_cosim.tuning.api import stored_settings
from twin_cosim.tuning.objective import problem_from_description
from twin_cosim.tuning.proposers import make_proposer
from twin_cosim.tuning.store import StudyError, StudyStore
from twin_cosim.tuning.study import Study

DEFAULT_STUDY = Path(__file__).parent / "results" / "issue25-constrained" / "seed0"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--study", default=str(DEFAULT_STUDY))
    ap.add_argument("--sizes", type=int, nargs="+", default=[120, 150, 180])
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    if a.repeats < 1:
        raise SystemExit(f"bench_propose: --repeats {a.repeats}: give 1 or more")
    try:
        store = StudyStore.open(a.study)  # a folder, a study.json and trials that read
    except StudyError as e:
        raise SystemExit(f"bench_propose: {e}") from None
    stored = store.settings()
    settings = stored_settings(stored)
    study = Study(settings, problem_from_description(stored["problem"]), store, None)
    every = list(study.trials)
    if not settings.n_init < min(a.sizes) <= max(a.sizes) < len(every):
        raise SystemExit(
            f"bench_propose: --sizes {' '.join(map(str, a.sizes))}: the study has "
            f"{settings.n_init} design trials and {len(every)} in all; give sizes between"
        )
    if not study.constrained:
        raise SystemExit(f"bench_propose: {a.study} is not a constrained study")
    print(f"{a.study}: method {settings.method}, {len(every)} trials; medians of {a.repeats}")
    print(f"{'n':>5} {'fidelity':>8} {'fit s':>7} {'1st proposal s':>15} {'2nd proposal s':>15}")
    for n in a.sizes:
        # the fidelity the study was proposing at then: its last BO trial's
        fidelity = next((t["fidelity"] for t in reversed(every[:n]) if t["kind"] == "bo"), "low")
        rows = []
        for _ in range(a.repeats):
            study.trials, study.running = every[:n], {0: every[n]}
            study.proposer = make_proposer(settings.method, refit_every=1)
            t0 = time.perf_counter()
            study.proposer.fit(study)
            t1 = time.perf_counter()
            study.proposer.propose(study, fidelity)
            t2 = time.perf_counter()
            study.proposer.propose(study, fidelity)
            rows.append((t1 - t0, t2 - t1, time.perf_counter() - t2))
        fit, first, second = (statistics.median(c) for c in zip(*rows))
        print(f"{n:>5} {fidelity:>8} {fit:>7.2f} {first:>15.2f} {second:>15.2f}", flush=True)
    return 0


if __name__ == "__main__":
    run(main)

"""Which cheap fidelity to keep: cost ratio and rank correlation of J against the full
realistic task, over a study's initial design (issue 12, section 1).

    .venv/bin/python bench/bench_fidelities.py [--points 30] [--seed 0] [--workers 2]
        [--fractions 0.1667 0.3333 0.5] [--out bench/results/fidelities]

The first ``--points`` points of the Latin-hypercube design a study with ``--seed``
draws, run on the realistic twin (the built FMU, friction, 4 ms delay: ``high``) over the
whole 30 s hexagon and over the first part of it (each ``--fractions``), and on the ideal
twin over the whole task. J at each is relative to the default parameters at the same
fidelity (alpha 0.8, as tune). Prints, per cheap candidate, the median wall time per
trial, the cost ratio against ``high``, Spearman's rho of J with ``high`` (failed trials
ranked last, J = 10) and on the trials that ran at both, and the failures. Trials are
stored one JSON line each in ``--out``/trials.jsonl (a rerun resumes); the table goes to
``--out``/table.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np
from _entry import run
from scipy.stats import spearmanr

from twin_cosim.controller.run_config import RunConfig
from twin_cosim.tuning.executors import LocalExecutor
from twin_cosim.tuning.objective import (
    FIDELITIES,
    Fidelity,
    TwinProblem,
    objective,
    run_trial,
)
from twin_cosim.tuning.space import latin_hypercube

ALPHA = 0.8


def _fidelities(fractions: list[float]) -> tuple[Fidelity, ...]:
    high = FIDELITIES["high"]
    cheap = tuple(replace(high, name=f"first {f:.3f}", task_fraction=f) for f in fractions)
    return (high, FIDELITIES["ideal"], *cheap)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fractions", type=float, nargs="+", default=[1 / 6, 1 / 3, 1 / 2])
    ap.add_argument("--out", type=Path, default=Path("bench/results/fidelities"))
    a = ap.parse_args()
    problem = TwinProblem(task=RunConfig(seed=a.seed), fidelities=_fidelities(a.fractions))
    problem.check()
    design = latin_hypercube(a.points, problem.dim, a.seed)
    jobs = [("reference", problem.reference_x())] + [
        (f"design:{i}", x) for i, x in enumerate(design)
    ]
    a.out.mkdir(parents=True, exist_ok=True)
    store = a.out / "trials.jsonl"
    done = {}
    if store.exists():
        for line in store.read_text().splitlines():
            t = json.loads(line)
            if "metrics" not in t:  # a line of the first version: the metrics flat
                t = {"key": t["key"], "fidelity": t["fidelity"], "wall": t["wall"], "metrics": t}
            done[(t["key"], t["fidelity"])] = t
    todo = [(k, x, f.name) for k, x in jobs for f in problem.fidelities if (k, f.name) not in done]
    print(f"{len(done)} trials stored, {len(todo)} to run on {a.workers} workers", flush=True)
    # the study's workers: they ignore Ctrl-C (the parent stops them), so an interrupted
    # run is never stored as a trial
    with LocalExecutor(a.workers) as pool, store.open("a") as fh:
        pending = {
            pool.submit(run_trial, problem, list(map(float, x)), f): (k, f) for k, x, f in todo
        }
        while pending:
            for token, m in pool.wait(list(pending)):
                k, f = pending.pop(token)
                t = {"key": k, "fidelity": f, "wall": m["wall"], "metrics": m}
                done[(k, f)] = t
                fh.write(json.dumps(t) + "\n")
                fh.flush()
                print(f"  [{len(todo) - len(pending)}/{len(todo)}] {k} at {f}: "
                      f"{t['metrics'].get('status')} {t['wall']:.1f} s", flush=True)  # fmt: skip
    table = _table(problem, jobs, done)
    (a.out / "table.md").write_text(table + "\n")
    print(table)


def _table(problem, jobs, done) -> str:
    names = [f.name for f in problem.fidelities]
    J = {}
    wall = {}
    for f in names:
        ref = done[("reference", f)]["metrics"]
        J[f] = np.array([objective(done[(k, f)]["metrics"], ref, ALPHA) for k, _ in jobs[1:]])
        wall[f] = statistics.median(done[(k, f)]["wall"] for k, _ in jobs)
    high = J["high"]
    ok_high = high < 10.0
    rows = [
        "| fidelity | median wall / trial [s] | cost vs high | Spearman rho (all) | "
        "rho (ran at both) | failed | failed where high ran |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in names:
        both = ok_high & (J[f] < 10.0)
        rho_all = spearmanr(J[f], high).statistic
        rho_both = spearmanr(J[f][both], high[both]).statistic if both.sum() > 2 else float("nan")
        rows.append(
            f"| {f} | {wall[f]:.2f} | {wall[f] / wall['high']:.2f} | {rho_all:.3f} | "
            f"{rho_both:.3f} | {int((J[f] >= 10).sum())} / {len(high)} | "
            f"{int(((J[f] >= 10) & ok_high).sum())} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    run(main)

"""Does the solve-cost term move, and how noisy is it? (issue 12, section 5)

    .venv/bin/python bench/bench_time_term.py [--repeats 5] [--points 8] [--load 0|1]

Runs the default parameters ``--repeats`` times and the first ``--points`` points of
seed 0's design once each, one after the other in this process, on the cheap fidelity
(the realistic twin, the first 10 s of the hexagon), with ``--load`` busy processes
spinning beside it. For each candidate S (FDDP iterations per call, the solve's wall
time, its CPU time on its thread) prints the noise (coefficient of variation over the
repeats of the same parameters), the signal (relative spread over the design points, the
ones that ran) and their ratio: a term worth optimising moves much more between
parameters than between repeats.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import signal
import time

import numpy as np
from _entry import run, stop_if_interrupted

from twin_cosim.controller.run_config import RunConfig
from twin_cosim.tuning.objective import TwinProblem
from twin_cosim.tuning.space import latin_hypercube


def _spin(stop) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops it; no traceback
    while not stop.is_set():
        pass


def _terms(problem: TwinProblem, x) -> dict | None:
    r = problem.simulate(problem.space.params(x), "low")
    s = stop_if_interrupted(r.summary)
    if s["status"] != "ok":
        return None
    return {
        "iterations": s["mpc"]["iterations_mean"],
        "wall ms": float(np.mean(r.calls[:, 1])) * 1e3,
        "cpu ms": float(np.mean(r.calls[:, 4])) * 1e3,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside the runs")
    a = ap.parse_args()
    problem = TwinProblem(task=RunConfig())
    problem.check(("low",))
    stop = mp.Event()
    spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(a.load)]
    for p in spinners:
        p.start()
    t0 = time.perf_counter()
    try:
        repeats = [_terms(problem, problem.reference_x()) for _ in range(a.repeats)]
        points = [_terms(problem, x) for x in latin_hypercube(a.points, problem.dim, 0)]
    finally:
        stop.set()
        for p in spinners:
            p.join(2)
    points = [p for p in points if p is not None]
    print(
        f"{a.repeats} repeats of the defaults, {len(points)} of {a.points} design points ran; "
        f"{a.load} busy processes beside; {time.perf_counter() - t0:.0f} s"
    )
    print(f"  {'S':<12}{'defaults':>12}{'noise CV':>11}{'signal':>10}{'signal/noise':>14}")
    for k in ("iterations", "wall ms", "cpu ms"):
        r = np.array([x[k] for x in repeats])
        p = np.array([x[k] for x in points])
        noise = r.std(ddof=1) / r.mean()
        signal = p.std(ddof=1) / p.mean()
        ratio = signal / noise if noise > 0 else float("inf")
        print(f"  {k:<12}{r.mean():>12.4f}{noise:>11.4f}{signal:>10.4f}{ratio:>14.1f}")


if __name__ == "__main__":
    run(main)

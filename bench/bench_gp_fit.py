"""Surrogate fit time by method and training-set size (12-D, the tuner's data shape).

    .venv/bin/python bench/bench_gp_fit.py [--sizes 50 100 200 300] [--nuts-sizes 50 100]
        [--nuts-warmup 256 --nuts-samples 128] [--repeats 3]
    .venv/bin/python bench/bench_gp_fit.py --schedule [--sizes 100 200 300] [--repeats 3]

Data: Latin-hypercube points of the synthetic problem (two active dimensions), y =
-log J standardised, as the study feeds them. Prints the median fit time per method
(``gp``, the default; ``vanilla``; ``saasbo-map``) and size, and the ratio to NUTS
(against MAP-SAAS) where both ran; NUTS is timed once per size (it is the
slow one; NOTES.md's figures for larger n come from the same call).

``--schedule``: what one BO trial costs the study's main process with MAP-SAAS, by
training-set size: a full fit (hyperparameters inferred), a conditioned fit (held
hyperparameters, new data: what ``--refit-every k`` does on k - 1 of k fits), and one
proposal (log EI maximised with two pending points, as with two workers); then the
average per trial for k = 1, 5, 10, 20, to set against the interval between two trial
completions (a trial's wall time over the number of workers). Then one proposal at the
largest size with torch on 1 and 2 threads, idle and with both cores held by busy loops
(as a study's two local workers hold them): wall and CPU seconds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from _entry import run

from twin_cosim.tuning.objective import SyntheticProblem
from twin_cosim.tuning.space import latin_hypercube
from twin_cosim.tuning.surrogates import make_surrogate


def data(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    p = SyntheticProblem(fail_above=1.0)
    X = latin_hypercube(n, 12, n)
    y = -np.log([p.evaluate(x, "low")["L"] for x in X])
    y = (y - y.mean()) / y.std(ddof=1)
    return torch.tensor(X), torch.tensor(y).unsqueeze(-1)


def schedule(sizes: list[int], repeats: int) -> None:
    from twin_cosim.tuning.acquisition import propose

    print(f"MAP-SAAS, per BO trial [s], median of {repeats}")
    ks = (1, 5, 10, 20)
    head = " ".join(f"{'k=' + str(k):>7}" for k in ks)
    print(f"{'n':>5} {'full fit':>9} {'conditioned':>12} {'proposal':>9} | per trial: {head}")
    for n in sizes:
        X, y = data(n)
        full, cond, prop = [], [], []
        for r in range(repeats):
            s = make_surrogate("saasbo-map", refit_every=10**9)
            s.fit(X[:-1], y[:-1], seed=r)  # the held hyperparameters come from here
            full.append(s.last.seconds)
            s.fit(X, y, seed=r)
            assert not s.last.full_fit
            cond.append(s.last.seconds)
            pending = torch.rand(2, X.shape[1], dtype=torch.double)
            t0 = time.perf_counter()
            propose(s.model, float(y.max()), X.shape[1], pending, seed=r)
            prop.append(time.perf_counter() - t0)
        f, c, p = (statistics.median(v) for v in (full, cond, prop))
        per = " ".join(f"{(f + (k - 1) * c) / k + p:>7.2f}" for k in ks)
        print(f"{n:>5} {f:>9.2f} {c:>12.3f} {p:>9.2f} | {'':>10} {per}")
    threads_under_load(s, X, y, repeats)


def threads_under_load(surrogate, X, y, repeats: int) -> None:
    import subprocess
    import sys

    from twin_cosim.tuning.acquisition import propose

    print(f"\none proposal at n = {len(X)} [s], median of {repeats}")
    print(f"{'cores busy':>10} {'threads':>8} {'wall':>6} {'cpu':>6}")
    pending = torch.rand(2, X.shape[1], dtype=torch.double)
    for busy in (0, 2):
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
        try:
            for threads in (1, 2):
                torch.set_num_threads(threads)
                wall, cpu = [], []
                for r in range(repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    propose(surrogate.model, float(y.max()), X.shape[1], pending, seed=r)
                    wall.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
                w, c = statistics.median(wall), statistics.median(cpu)
                print(f"{busy:>10} {threads:>8} {w:>6.2f} {c:>6.2f}", flush=True)
        finally:
            for h in hogs:
                h.kill()
                h.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200, 300])
    ap.add_argument("--nuts-sizes", type=int, nargs="+", default=[50, 100])
    ap.add_argument("--nuts-warmup", type=int, default=256)
    ap.add_argument("--nuts-samples", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--schedule", action="store_true", help="the per-BO-trial table")
    a = ap.parse_args()
    torch.set_num_threads(2)
    if a.schedule:
        schedule(a.sizes, a.repeats)
        return
    print(
        f"fit time [s], median of {a.repeats} (NUTS: one fit, {a.nuts_warmup} warm-up / "
        f"{a.nuts_samples} samples, thinning 16)"
    )
    print(
        f"{'n':>5} {'gp':>7} {'vanilla':>9} {'saasbo-map':>11} {'saasbo (NUTS)':>14} "
        f"{'NUTS / MAP':>11}"
    )
    for n in sorted(set(a.sizes) | set(a.nuts_sizes)):
        X, y = data(n)
        row = {}
        for method in ("gp", "vanilla", "saasbo-map"):
            times = []
            for r in range(a.repeats):
                s = make_surrogate(method)
                t0 = time.perf_counter()
                s.fit(X, y, seed=r)
                times.append(time.perf_counter() - t0)
            row[method] = statistics.median(times)
        if n in a.nuts_sizes:
            s = make_surrogate("saasbo", a.nuts_warmup, a.nuts_samples, 16)
            t0 = time.perf_counter()
            s.fit(X, y)
            row["saasbo"] = time.perf_counter() - t0
        nuts = row.get("saasbo")
        print(
            f"{n:>5} {row['gp']:>7.2f} {row['vanilla']:>9.2f} {row['saasbo-map']:>11.2f} "
            f"{nuts if nuts is not None else float('nan'):>14.1f} "
            f"{(nuts / row['saasbo-map']) if nuts else float('nan'):>11.0f}"
        )


if __name__ == "__main__":
    run(main)

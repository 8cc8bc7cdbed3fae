"""The tuner apart from the twin: simple regret on synthetic functions embedded in 12-D.

    .venv/bin/python bench/bench_synthetic.py [--functions branin2 hartmann6]
        [--embeddings 0 1] [--methods saasbo-map ax-default ax-saasbo] [--seeds 0 1 2]
        [--init 10] [--iterations 30] [--out bench/results/synthetic]
    .venv/bin/python bench/bench_synthetic.py --table [--out DIR]

The SAASBO paper's kind of problem (Eriksson & Jankowiak 2021): a standard function of a
few variables hidden in a 12-D unit cube (the tuner's dimension), the other variables
inert. Functions (BoTorch's test functions, scaled from [0, 1] to their usual domains):

- ``branin2``:   Branin (2 active variables), optimum 0.397887;
- ``hartmann6``: Hartmann-6 (6 active variables), optimum -3.32237;
- ``levy4``:     Levy-4 on [-10, 10]^4 (4 active variables, many local minima), optimum 0.

The active variables sit at indices drawn once per embedding e
(``numpy.random.default_rng(1234 + e)`` permutation of 0..11, its first k; ``--embeddings``,
default 0), the same for every method and seed: another embedding is another problem
for a model whose lengthscales or design favour some dimensions.

Every method gets the same Latin-hypercube design (``tuning.space.latin_hypercube``, seed
s) and then proposes one point at a time, sequentially, minimising the raw function value:

- ``saasbo-map``, ``gp`` and ``vanilla``: ``tuning.surrogates`` +
  ``tuning.acquisition.propose`` on the standardised negated values, as ``Study`` feeds
  them (``--refit-every``, the study's default ``auto``);
- ``ax-default``: Ax's default generation strategy for this experiment
  (``tuning.ax_strategy.ax_propose(generator="default")``: ``Client.
  configure_generation_strategy(method="fast")`` without its own initialisation);
- ``ax-saasbo``: Ax's SAASBO node (NUTS 256 / 128 / 16 by default, ``--nuts``).

Torch runs on ``--threads`` threads (default 1) for every method: with more, its OpenMP
threads spin-wait for each other as soon as anything else runs on the machine.
Simple regret after trial t = min f over trials 1..t minus the optimum. Wall time = the
proposals' seconds (fit + acquisition), the function evaluations cost nothing here.
Each finished (function, method, seed) run is one JSON line in ``OUT/runs.jsonl`` (or
``--runs NAME``, for two runs of the bench side by side); a rerun skips the runs already
in any ``OUT/*.jsonl`` (resumable). ``--table`` prints median / worst / mean regret and
wall time per function and method from them all.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from _entry import run

DIM = 12
ACTIVE_SEED = 1234

FUNCTIONS = {
    # name: (BoTorch class name, kwargs, active variables, optimum)
    "branin2": ("Branin", {}, 2, 0.397887),
    "hartmann6": ("Hartmann", {"dim": 6}, 6, -3.32237),
    "levy4": ("Levy", {"dim": 4}, 4, 0.0),
}
METHODS = ("saasbo-map", "gp", "vanilla", "ax-default", "ax-saasbo")


class EmbeddedFunction:
    """f(x) for x in [0, 1]^12: a BoTorch test function of the active variables."""

    def __init__(self, name: str, embedding: int = 0) -> None:
        import botorch.test_functions.synthetic as synthetic

        cls, kwargs, k, optimum = FUNCTIONS[name]
        self.name, self.optimum, self.embedding = name, optimum, embedding
        self.f = getattr(synthetic, cls)(**kwargs)
        rng = np.random.default_rng(ACTIVE_SEED + embedding)
        self.active = np.sort(rng.permutation(DIM)[:k])
        self.low, self.high = (self.f.bounds[i].numpy() for i in (0, 1))

    def __call__(self, x: np.ndarray) -> float:
        import torch

        z = self.low + (self.high - self.low) * np.asarray(x)[self.active]
        return float(self.f.evaluate_true(torch.tensor(z).unsqueeze(0))[0])


def our_proposer(method: str, refit_every: int | str):
    """The tuner's proposal as ``tuning.proposers.SurrogateProposer`` makes it, on
    standardised -f."""
    import torch

    from twin_cosim.tuning.acquisition import propose
    from twin_cosim.tuning.surrogates import make_surrogate

    surrogate = make_surrogate(method, refit_every=refit_every)

    def next_x(X: np.ndarray, f: np.ndarray, seed: int) -> np.ndarray:
        y = -torch.tensor(f).unsqueeze(-1)
        y = (y - y.mean()) / y.std()
        Xt = torch.tensor(X)
        surrogate.fit(Xt, y, seed=seed)
        return propose(surrogate.model, float(y.max()), DIM, seed=seed).numpy()

    return next_x


def ax_proposer(generator: str, nuts: tuple[int, int, int]):
    from twin_cosim.tuning.ax_strategy import ax_propose

    def next_x(X: np.ndarray, f: np.ndarray, seed: int) -> np.ndarray:
        x, _ = ax_propose(X, f, None, seed, *nuts, generator, log_objective=False)
        return x

    return next_x


def run_one(fn: EmbeddedFunction, method: str, seed: int, args) -> dict:
    from importlib.metadata import version

    from twin_cosim.tuning.space import latin_hypercube
    from twin_cosim.twin.versions import versions

    if method.startswith("ax-"):
        next_x = ax_proposer(method[3:], tuple(args.nuts))
    else:
        next_x = our_proposer(method, args.refit_every)
    X = latin_hypercube(args.init, DIM, seed)
    f = np.array([fn(x) for x in X])
    seconds = []
    for i in range(args.iterations):
        t0 = time.perf_counter()
        x = np.clip(next_x(X, f, seed * 1000 + len(f)), 0.0, 1.0)
        seconds.append(time.perf_counter() - t0)
        X, f = np.vstack([X, x]), np.append(f, fn(x))
        regret = f.min() - fn.optimum
        print(
            f"\r{fn.name}/e{fn.embedding} {method} seed {seed}: BO {i + 1}/{args.iterations} "
            f"regret {regret:.4g} ({seconds[-1]:.1f} s)   ",
            end="", file=sys.stderr, flush=True,
        )  # fmt: skip
    print(file=sys.stderr)
    best = np.minimum.accumulate(f) - fn.optimum
    return {
        "function": fn.name,
        "method": method,
        "seed": seed,
        "init": args.init,
        "iterations": args.iterations,
        "refit_every": args.refit_every if not method.startswith("ax-") else None,
        "nuts": list(args.nuts) if method == "ax-saasbo" else None,
        "embedding": fn.embedding,
        "active": fn.active.tolist(),
        "regret": float(best[-1]),
        "regret_curve": best.tolist(),
        "wall_s": float(sum(seconds)),
        "proposal_s": seconds,
        "torch_threads": args.threads,
        "versions": {**versions(), **{p: version(p) for p in ("torch", "botorch", "ax-platform")}},
    }


def stored_runs(out: Path) -> list[dict]:
    return [json.loads(line) for path in sorted(out.glob("*.jsonl")) for line in path.open()]


def _key(r: dict) -> tuple[str, int, str, int]:
    return r["function"], r.get("embedding", 0), r["method"], r["seed"]


def table(out: Path) -> None:
    """Per problem (function, embedding) and method; then, for the methods that ran on
    every problem, the median and the worst over the whole set of each run's regret
    divided by the median regret of those methods on its problem (so that no function's
    scale weighs more than another's)."""
    runs = stored_runs(out)
    print(
        "| function | embedding | method | seeds | regret median | worst | mean | wall median [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    order = list(FUNCTIONS)
    problems = sorted({_key(r)[:2] for r in runs}, key=lambda p: (order.index(p[0]), p[1]))
    for name, e in problems:
        for method in METHODS:
            rs = [r for r in runs if _key(r)[:3] == (name, e, method)]
            if not rs:
                continue
            reg = [r["regret"] for r in rs]
            wall = [r["wall_s"] for r in rs]
            print(
                f"| {name} | {e} | {method} | {len(rs)} | {statistics.median(reg):.4g} | "
                f"{max(reg):.4g} | {statistics.fmean(reg):.4g} | {statistics.median(wall):.1f} |"
            )
    everywhere = [
        m for m in METHODS if all(any(_key(r)[:3] == (*p, m) for r in runs) for p in problems)
    ]
    if len(everywhere) < 2:
        return
    scaled: dict[str, list[float]] = {m: [] for m in everywhere}
    for p in problems:
        here = [r for r in runs if _key(r)[:2] == p and r["method"] in everywhere]
        scale = statistics.median(r["regret"] for r in here) or 1.0
        for r in here:
            scaled[r["method"]].append(r["regret"] / scale)
    names = ", ".join(everywhere)
    print(f"\nOver the {len(problems)} problems, regret / the problem's median of {names}:\n")
    print("| method | runs | median | worst | mean |")
    print("|---|---|---|---|---|")
    for method, xs in scaled.items():
        print(
            f"| {method} | {len(xs)} | {statistics.median(xs):.3g} | {max(xs):.3g} | "
            f"{statistics.fmean(xs):.3g} |"
        )


def _refit(text: str) -> int | str:
    return text if text == "auto" else int(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--functions", nargs="+", default=["branin2", "hartmann6"],
                    choices=list(FUNCTIONS))  # fmt: skip
    ap.add_argument("--methods", nargs="+", default=["saasbo-map", "ax-default", "ax-saasbo"],
                    choices=METHODS)  # fmt: skip
    ap.add_argument("--embeddings", nargs="+", type=int, default=[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--init", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--refit-every", type=_refit, default="auto", help="auto (the default) or K")
    ap.add_argument("--nuts", nargs=3, type=int, default=[256, 128, 16],
                    metavar=("WARMUP", "SAMPLES", "THINNING"))  # fmt: skip
    ap.add_argument("--threads", type=int, default=1, help="torch threads (all methods)")
    ap.add_argument("--out", type=Path, default=Path("bench/results/synthetic"))
    ap.add_argument("--runs", default="runs.jsonl", help="the file in OUT to append to")
    ap.add_argument("--table", action="store_true", help="print the table of OUT's runs")
    args = ap.parse_args(argv)
    path = args.out / args.runs
    if args.table:
        table(args.out)
        return 0
    import torch

    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    done = {_key(r) for r in stored_runs(args.out)}
    for seed in args.seeds:
        for name in args.functions:
            for e in args.embeddings:
                fn = EmbeddedFunction(name, e)
                for method in args.methods:
                    if (name, e, method, seed) in done:
                        continue
                    result = run_one(fn, method, seed, args)
                    with path.open("a") as fh:
                        fh.write(json.dumps(result) + "\n")
    table(args.out)
    return 0


if __name__ == "__main__":
    run(main)

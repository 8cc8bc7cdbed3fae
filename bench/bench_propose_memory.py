"""Peak memory and time of one proposal on a fully Bayesian SAAS GP, with and without the
chunked evaluation of the raw points (``tuning.acquisition.init_batch_limit``).

    .venv/bin/python bench/bench_propose_memory.py [--n 240] [--samples 64] [--repeats 1]

The model carries --samples GP hyperparameter draws (the paper's NUTS 1024 / 1024 /
thinning 16 keeps 64), loaded from fixed random values (no NUTS run: the proposal's cost
does not depend on where the draws came from), on n random points in 12-D. Each proposal
runs in a fresh process, so its peak resident memory (ru_maxrss) is its own. Prints
the peak and the time of each, their medians and ratios, and whether both chose the
same candidate.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

from _entry import run

CHILD = r"""
import json, math, resource, sys, time, warnings
warnings.simplefilter("ignore")
import torch
from botorch.models.fully_bayesian import SaasFullyBayesianSingleTaskGP
import twin_cosim.tuning.acquisition as acquisition
n, S, chunked = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
if not chunked:
    acquisition.CHUNK_BYTES = math.inf
g = torch.Generator().manual_seed(0)
d = 12
X = torch.rand(n, d, generator=g, dtype=torch.double)
y = torch.randn(n, 1, generator=g, dtype=torch.double)
m = SaasFullyBayesianSingleTaskGP(X, y, train_Yvar=torch.full_like(y, 1e-4))
m.load_mcmc_samples({
    "lengthscale": torch.rand(S, d, generator=g, dtype=torch.double) + 0.5,
    "outputscale": torch.ones(S, dtype=torch.double),
    "mean": torch.zeros(S, dtype=torch.double),
    "noise": torch.full((S,), 1e-4, dtype=torch.double),
})
m.eval()
t = time.perf_counter()
x = acquisition.propose(m, float(y.max()), d, seed=0)
print(json.dumps({"s": time.perf_counter() - t, "peak_gb":
    resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, "x": x.tolist()}))
"""


def _one(n: int, samples: int, chunked: bool) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(n), str(samples), "1" if chunked else "0"],
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        sys.exit(f"a proposal failed (exit {out.returncode}): {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=240, help="training points (default 240)")
    ap.add_argument("--samples", type=int, default=64, help="GP draws (default 64)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each (default 1)")
    a = ap.parse_args()
    if a.n < 2 or a.samples < 1 or a.repeats < 1:
        ap.error("--n needs >= 2, --samples and --repeats >= 1")
    from twin_cosim.tuning.acquisition import init_batch_limit

    limit = init_batch_limit(a.samples, a.n, 256)
    runs = {True: [], False: []}
    for r in range(a.repeats):
        for chunked in (True, False):
            res = _one(a.n, a.samples, chunked)
            runs[chunked].append(res)
            label = f"chunks of {limit}" if chunked else "unchunked"
            print(f"run {r + 1}: {label:>15}: {res['peak_gb']:.2f} GB peak, {res['s']:.1f} s")
    med = {
        c: (
            statistics.median(r["peak_gb"] for r in runs[c]),
            statistics.median(r["s"] for r in runs[c]),
        )
        for c in runs
    }
    same = all(a_["x"] == b["x"] for a_, b in zip(runs[True], runs[False], strict=True))
    print(
        f"n = {a.n}, {a.samples} GP draws, 256 raw points: median peak {med[False][0]:.2f} GB "
        f"unchunked, {med[True][0]:.2f} GB in chunks of {limit} "
        f"({med[False][0] / med[True][0]:.1f}x less); median time {med[False][1]:.1f} s "
        f"against {med[True][1]:.1f} s ({med[False][1] / med[True][1]:.2f}x); "
        f"same candidate: {'yes' if same else 'NO'}"
    )


if __name__ == "__main__":
    run(main)

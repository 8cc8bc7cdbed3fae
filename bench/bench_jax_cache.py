"""A NUTS fit of the SAAS GP with JAX's compilation cache empty and filled
(``tuning.runtime.use_jax_compilation_cache``).

    .venv/bin/python bench/bench_jax_cache.py [--n 50] [--warmup 256] [--samples 128]
        [--repeats 3]

Each fit runs in a fresh process (as each ``tune`` is one), on the synthetic problem's
Latin-hypercube points in 12-D (the tuner's data shape), with its own cache folder:
"cold" into an empty folder, "warm" into the folder a cold fit of the same size
filled, and "off" with the cache turned off (JAX_ENABLE_COMPILATION_CACHE=false), each
--repeats times. Prints every fit's wall time, the medians, and warm / cold; and
whether the warm fit's lengthscales equal the off fit's to the last bit (a cached
program must be the one a compile gives).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

from _entry import run

CHILD = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
import numpy as np, torch
from twin_cosim.tuning.objective import SyntheticProblem
from twin_cosim.tuning.space import latin_hypercube
from twin_cosim.tuning.surrogates import make_surrogate
n, warmup, samples = (int(x) for x in sys.argv[1:4])
p = SyntheticProblem(fail_above=1.0)
X = latin_hypercube(n, 12, n)
y = -np.log([p.evaluate(x, "low")["L"] for x in X])
y = (y - y.mean()) / y.std(ddof=1)
s = make_surrogate("saasbo", warmup=warmup, samples=samples, thinning=16)
t = time.perf_counter()
s.fit(torch.tensor(X), torch.tensor(y).unsqueeze(-1))
print(json.dumps({"s": time.perf_counter() - t, "ls": s.lengthscales().tolist()}))
"""


def fit(a: argparse.Namespace, env: dict) -> dict:
    args = [sys.executable, "-c", CHILD, str(a.n), str(a.warmup), str(a.samples)]
    base = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    out = subprocess.run(
        args, env={**base, **env}, capture_output=True, text=True, check=True, timeout=1800
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=256)
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    print(f"NUTS {a.warmup} / {a.samples}, {a.n} points in 12-D, {a.repeats} repeats")
    times: dict[str, list[float]] = {"off": [], "cold": [], "warm": []}
    same = []
    for r in range(a.repeats):
        with tempfile.TemporaryDirectory(prefix="jax-cache-") as folder:
            env = {"JAX_COMPILATION_CACHE_DIR": folder}
            off = fit(a, {"JAX_ENABLE_COMPILATION_CACHE": "false"})
            cold = fit(a, env)
            warm = fit(a, env)
        for name, f in (("off", off), ("cold", cold), ("warm", warm)):
            times[name].append(f["s"])
        same.append(warm["ls"] == off["ls"])
        print(
            f"repeat {r}: off {off['s']:.2f} s, cold {cold['s']:.2f} s, warm {warm['s']:.2f} s",
            flush=True,
        )
    med = {k: statistics.median(v) for k, v in times.items()}
    print(
        f"median: off {med['off']:.2f} s, cold {med['cold']:.2f} s, warm {med['warm']:.2f} s; "
        f"warm / cold {med['warm'] / med['cold']:.2f}, warm / off {med['warm'] / med['off']:.2f}"
    )
    print(f"warm lengthscales equal to the uncached fit's, bit for bit: {all(same)}")


if __name__ == "__main__":
    run(main)

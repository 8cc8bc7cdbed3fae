"""The closed loop's speed, where it goes, and Crocoddyl's threads idle and loaded.

Each measurement is one run of the paper's task (hexagon, 10 cm, default parameters) in
a fresh Python process, from this checkout or from another one (``--baseline DIR``, a
``git worktree`` of an earlier commit), so that both are measured by the same script on
the same machine in the same sitting. Prints medians over ``--repeats`` runs:

- real-time factor, wall time, the Crocoddyl solve (median, p99);
- MPC set-up per call: the MPC component's time minus Crocoddyl's solve (references,
  warm-start shift and rollout, conversions);
- feedback, plant and observers per 2 ms tick, and the master's own time outside them
  (its loop and dispatch: with the compiled chain, the call that runs it);
- wall time over Crocoddyl's summed solve time (1.0 would be a loop that only solves);
- with ``--loaded``, the same while a busy loop holds one of the two cores (as a tuning
  study's worker would);
- with ``--python-path``, this tree's rows again on the Python path
  (``TWIN_COSIM_COMPILED=0``), the reference the compiled one replaces;
- with ``--twin delayed``, on a twin with a 4 ms actuation delay and the default
  measurement noise (the robustness twins' blocks, timed in their own column).

    .venv/bin/python bench/bench_loop.py --repeats 3 --plants fmu pinocchio exudyn
    .venv/bin/python bench/bench_loop.py --repeats 3 --plants fmu --threads 1 2 --loaded
    .venv/bin/python bench/bench_loop.py --repeats 3 --plants fmu --baseline /tmp/base
    .venv/bin/python bench/bench_loop.py --repeats 5 --plants fmu pinocchio --python-path
    .venv/bin/python bench/bench_loop.py --repeats 3 --plants fmu --twin delayed --python-path
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from _entry import run

ROOT = Path(__file__).resolve().parents[1]
PLANTS = {"pinocchio": "pinocchio", "exudyn": "exudyn", "fmu": str(ROOT / "fmus" / "ur10e.fmu")}

ONE_RUN = """
import json, os, sys
sys.path.insert(0, BENCH)
from in_tree import point_at
point_at(os.getcwd())  # the tree asked for, not the one the install was made from
from twin_cosim.controller.closed_loop import RunConfig, simulate
from twin_cosim.controller.mpc_config import MpcConfig
from twin_cosim.twin.twin_config import NoiseParams, TwinConfig
plant, threads, duration = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
twin = TwinConfig(delay=0.004, noise=NoiseParams()) if sys.argv[4] == "delayed" else TwinConfig()
cfg = RunConfig(plant=plant, stop_time=duration, mpc=MpcConfig(nthreads=threads), twin=twin)
r = simulate(cfg, progress=False)
s = r.summary
ct = s["wall_time_by_component"]
ticks = duration * 500.0
plant_key = [k for k in ct if k not in ("mpc", "feedback", "observers", "noise", "delay")][0]
print(json.dumps({
    "rtf": s["real_time_factor"], "wall": s["wall_time"],
    "wall_over_solve": s["wall_time"] / r.calls[:, 1].sum(),
    "solve_median_ms": s["mpc"]["solve_time_ms"]["median"],
    "solve_p99_ms": s["mpc"]["solve_time_ms"]["p99"],
    "setup_us": (ct["mpc"] - r.calls[:, 1].sum()) / s["mpc"]["calls"] * 1e6,
    "feedback_us": ct["feedback"] / ticks * 1e6,
    "plant_us": ct[plant_key] / ticks * 1e6,
    "blocks_us": (ct.get("noise", 0.0) + ct.get("delay", 0.0)) / ticks * 1e6,
    "observers_us": ct["observers"] / ticks * 1e6,
    "loop_us": (s["wall_time"] - sum(ct.values())) / ticks * 1e6,
    "error_mean_mm": s["tracking_error_mm"]["mean"],
    "iterations": s["mpc"]["iterations_mean"],
}))
""".replace("BENCH", repr(str(Path(__file__).resolve().parent)))

COLUMNS = (
    ("rtf", "RTF", 2),
    ("wall", "wall s", 2),
    ("wall_over_solve", "wall / solve", 3),
    ("solve_median_ms", "solve median ms", 3),
    ("solve_p99_ms", "solve p99 ms", 3),
    ("setup_us", "MPC set-up us/call", 1),
    ("feedback_us", "feedback us/tick", 1),
    ("plant_us", "plant us/tick", 1),
    ("blocks_us", "blocks us/tick", 1),
    ("observers_us", "observers us/tick", 1),
    ("loop_us", "master us/tick", 1),
    ("error_mean_mm", "error mean mm", 6),
    ("iterations", "iterations/call", 4),
)


# ignores Ctrl-C (it reaches the whole group): the parent kills it, without a traceback
BUSY_LOOP = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN)\nwhile True: pass"


def one_run(
    tree: Path, plant: str, threads: int, duration: float, compiled: str, twin: str
) -> dict:
    # The tree's own packages first: ``python -c`` puts the working folder on sys.path
    # ahead of everything, the editable install's finder after it.
    env = {**os.environ, "PYTHONPATH": str(tree), "TWIN_COSIM_COMPILED": compiled}
    out = subprocess.run(
        [sys.executable, "-c", ONE_RUN, plant, str(threads), str(duration), twin],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--plants", nargs="+", choices=sorted(PLANTS), default=["fmu"])
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--loaded", action="store_true", help="also with one core held busy")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to measure")
    ap.add_argument("--python-path", action="store_true", help="also this tree on its Python path")
    ap.add_argument(
        "--twin",
        choices=["ideal", "delayed"],
        default="ideal",
        help="delayed: 4 ms actuation delay and the default measurement noise",
    )
    a = ap.parse_args()
    if a.baseline is not None and not (a.baseline / "controller" / "closed_loop.py").is_file():
        ap.error(
            f"--baseline {a.baseline}: not a checkout of this project (git worktree add DIR REV)"
        )
    trees = [("this", ROOT, "1")]
    trees += [("this, Python path", ROOT, "0")] if a.python_path else []
    trees += [("baseline", a.baseline.resolve(), "1")] if a.baseline else []
    loads = [False, True] if a.loaded else [False]
    header = ["tree", "plant", "threads", "load", *(c[1] for c in COLUMNS)]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for loaded in loads:
        # A separate process, killed in ``finally``: one core busy for the loaded rows only.
        hog = subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) if loaded else None
        try:
            for plant in a.plants:
                for threads in a.threads:
                    # Interleave the trees run by run: drift (another job taking a core
                    # for a while) hits both alike.
                    runs: dict[str, list[dict]] = {name: [] for name, _, _ in trees}
                    for _ in range(a.repeats):
                        for name, tree, compiled in trees:
                            runs[name].append(
                                one_run(tree, PLANTS[plant], threads, a.duration, compiled, a.twin)
                            )
                    for name, _, _ in trees:
                        med = {
                            k: statistics.median(r.get(k, float("nan")) for r in runs[name])
                            for k, _, _ in COLUMNS
                        }
                        cells = [f"{med[k]:.{d}f}" for k, _, d in COLUMNS]
                        load = "1 core busy" if loaded else "idle"
                        row = [name, plant, str(threads), load, *cells]
                        print("| " + " | ".join(row) + " |", flush=True)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()


if __name__ == "__main__":
    run(main)

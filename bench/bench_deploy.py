"""The dry run of ``deploy`` in real time: the 500 Hz loop's period and lateness, its work
per period (the controller's; the twin's step, done while the loop waits, is timed on a
line of its own), deadline misses, the plan's age, against ``run`` on the same plant and
twin.

    .venv/bin/python bench/bench_deploy.py [--duration 30] [--plant fmus/ur10e.fmu]
        [--params bench/results/issue12-gp/seed0/best_params.toml]
    # another checkout (a git worktree), measured with this environment:
    cd /tmp/base && PYTHONPATH=/tmp/base /work/main/.venv/bin/python \\
        /work/main/bench/in_tree.py bench/bench_deploy.py --duration 30

The paper's hexagon (10 cm, 30 s) on the realistic twin (the FMU with friction and a
4 ms delay), with tuned gains that stay within deploy's watchdogs (the default
parameters pass 0.9 of the wrists' speed limit about 0.05 s in, and deploy's watchdog
stops them there, as it should; the bound cannot be relaxed past the limit itself). The
deadline watchdog only counts (its misses are reported); every other is at its default.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _entry import run, stop_if_interrupted

from twin_cosim.controller.closed_loop import simulate
from twin_cosim.controller.deploy import summarize
from twin_cosim.controller.params import load_params
from twin_cosim.controller.realtime import prepare, run_realtime
from twin_cosim.controller.run_config import RunConfig, realistic_twin
from twin_cosim.controller.twin_io import TwinIO
from twin_cosim.controller.watchdogs import Watchdogs

TUNED = Path(__file__).parent / "results" / "issue12-gp" / "seed0" / "best_params.toml"


def _timed(twin) -> list[float]:
    """The twin's step, timed: the physics the dry run does while the controller waits
    (outside ``loop_work``, as the arm moves outside the robot controller's work)."""
    times: list[float] = []
    step = twin.step

    def timed(k, tau):
        t0 = time.perf_counter()
        step(k, tau)
        times.append(time.perf_counter() - t0)

    twin.step = timed
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--plant", default=None)
    ap.add_argument("--params", default=str(TUNED))
    a = ap.parse_args()
    plant, twin = realistic_twin()
    config = RunConfig(
        plant=a.plant or plant, twin=twin, stop_time=a.duration, params=load_params(a.params)
    )
    _, robot, q0 = prepare(config)
    io = TwinIO(config, robot, q0)
    io.connect()
    twin_steps = _timed(io.twin)
    t0 = time.perf_counter()
    try:
        # Every period measured: no deadline stop either (the misses are counted).
        w = Watchdogs(max_misses=10**9)
        result = run_realtime(config, io, w)
    finally:
        io.close()
    if result.stop.code in ("interrupted", "terminated"):  # it catches Ctrl-C to record
        raise KeyboardInterrupt
    wall = time.perf_counter() - t0
    s = summarize(result, config, "twin")
    ref = stop_if_interrupted(simulate(config, progress=False).summary)["tracking_error_mm"]
    stop = s["stop"]["reason"]
    print(f"dry run: {config.plant}, friction + {twin.delay * 1e3:g} ms delay, "
          f"{s['seconds']:.1f} s task in {wall:.1f} s wall; stop: {stop}")  # fmt: skip
    for key in ("period_ms", "period_start_late_ms", "loop_work_ms", "plan_age_ms"):
        v = s[key]
        print(f"  {key:22s} p50 {v['p50']:.4f}  p99 {v['p99']:.4f}  max {v['max']:.4f}")
    step = np.array(twin_steps) * 1e3
    print(f"  {'twin step (in the wait)':22s} p50 {np.median(step):.4f}  "
          f"p99 {np.percentile(step, 99):.4f}  max {step.max():.4f}")  # fmt: skip
    late = int((result.rows[:, 1] > 2e-4).sum())
    tolerance = Watchdogs().miss_tolerance_s * 1e3
    print(f"  deadline misses (> {tolerance:g} ms late): {s['deadline_misses']} of "
          f"{s['periods']}; late > 0.2 ms: {late}")  # fmt: skip
    m = s["mpc"]
    solve = m["solve_ms"]
    print(f"  MPC: {m['calls']} calls, solve p50 {solve['p50']:.3f} ms p99 {solve['p99']:.3f} "
          f"ms, {m['iterations_mean']:.3f} iterations/call")  # fmt: skip
    e = s["tracking_error_mm"]
    print(f"  tracking: real time {e['mean']:.4f} mm mean / {e['max']:.4f} max; run (same "
          f"plant, no latency) {ref['mean']:.4f} / {ref['max']:.4f}; difference "
          f"{e['mean'] - ref['mean']:+.4f} mm mean")  # fmt: skip
    print(
        f"  max |v| / limit per joint: "
        f"{np.round(np.abs(result.rows[:, 11:17]).max(axis=0) / robot.v_max, 2).tolist()}"
    )


if __name__ == "__main__":
    run(main)

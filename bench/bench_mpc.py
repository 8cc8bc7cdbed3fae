"""MPC solver settings on the paper's task: Newton steps per call, solve time, tracking.

Runs the closed loop (Pinocchio plant) for each setting and prints one row each:
median / p99 solve time, mean FDDP iterations (Newton steps) per call, tracking error,
real-time factor. Usage: python bench/bench_mpc.py [--duration 30] [--th-stop 1e-5 1e-3 ...]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from _entry import run, stop_if_interrupted

from twin_cosim.controller.closed_loop import RunConfig, simulate
from twin_cosim.controller.mpc_config import MpcConfig
from twin_cosim.controller.task import Task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--th-stop", type=float, nargs="+", default=[1e-9, 1e-5, 1e-3, 1e-1])
    ap.add_argument("--max-iter", type=int, nargs="+", default=[10])
    ap.add_argument("--nthreads", type=int, nargs="+", default=[2])
    a = ap.parse_args()
    print(f"hexagon 10 cm, {a.duration:g} s, MPC 250 Hz, Pinocchio plant")
    print(
        f"{'th_stop':>8} {'maxit':>5} {'thr':>3} | {'med ms':>7} {'p99 ms':>7}"
        f" {'iters':>6} | {'err mean':>8} {'err max':>8} | {'RTF':>5}"
    )
    for th in a.th_stop:
        for mi in a.max_iter:
            if True:
                for nt in a.nthreads:
                    cfg = RunConfig(task=Task(duration=a.duration))
                    cfg = replace(cfg, mpc=MpcConfig(th_stop=th, max_iter=mi, nthreads=nt))
                    s = stop_if_interrupted(simulate(cfg, out_dir=None, progress=False).summary)
                    m, e = s["mpc"], s["tracking_error_mm"]
                    st = m["solve_time_ms"]
                    print(
                        f"{th:8.0e} {mi:5d} {nt:3d} | {st['median']:7.3f} {st['p99']:7.3f}"
                        f" {m['iterations_mean']:6.3f} | {e['mean']:8.3f} {e['max']:8.3f} |"
                        f" {s['real_time_factor']:5.2f}  {s['status']}"
                    )


if __name__ == "__main__":
    run(main)

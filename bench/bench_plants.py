"""The paper's task (hexagon 10 cm, 30 s, default parameters) on each plant: real-time
factor, wall time per component, tracking error. Usage:
python bench/bench_plants.py [--duration 30] [--plants pinocchio fmus/ur10e.fmu exudyn]
"""

from __future__ import annotations

import argparse

from _entry import run, stop_if_interrupted

from twin_cosim.controller.closed_loop import RunConfig, simulate
from twin_cosim.controller.task import Task
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.twin_config import TwinConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--plants", nargs="+", default=["pinocchio", "fmus/ur10e.fmu", "exudyn"])
    ap.add_argument("--realistic", action="store_true", help="also with friction and 4 ms delay")
    a = ap.parse_args()
    twins = [("ideal", TwinConfig())]
    if a.realistic:
        twins.append(("friction+delay", TwinConfig(friction=FrictionParams(), delay=0.004)))
    print(f"hexagon 10 cm, {a.duration:g} s, MPC 250 Hz, feedback and plant 500 Hz")
    print(
        f"{'plant':>16} {'twin':>15} | {'RTF':>5} {'wall s':>6} | {'mpc':>5} {'fb':>5} "
        f"{'plant':>5} {'obs':>5} | {'err mean':>8} {'err max':>7}"
    )
    for plant in a.plants:
        for name, twin in twins:
            cfg = RunConfig(task=Task(duration=a.duration), plant=plant, twin=twin)
            s = stop_if_interrupted(simulate(cfg, progress=False).summary)
            w = s["wall_time_by_component"]
            plant_s = sum(v for k, v in w.items() if k not in ("mpc", "feedback", "observers"))
            e = s["tracking_error_mm"]
            print(
                f"{plant:>16} {name:>15} | {s['real_time_factor']:5.2f} {s['wall_time']:6.2f} | "
                f"{w['mpc']:5.2f} {w['feedback']:5.2f} {plant_s:5.2f} {w['observers']:5.2f} | "
                f"{e['mean']:8.3f} {e['max']:7.3f}"
            )


if __name__ == "__main__":
    run(main)

"""Per-step cost of ExudynPlant against PinocchioPlant: one 2 ms communication step with
1 ms internal steps, the same integration scheme, a fresh small torque every step.

    .venv/bin/python bench/bench_exudyn.py [--steps 2000] [--repeats 5]

Prints the median cost of one step (the torque write excluded), the ratio, and the cost
per simulated second (500 steps). Blocks of the two plants alternate, so that load on a
shared machine hits both alike.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from twin.friction import FrictionParams
from twin.model import Ur10eDescription
from twin.plants.exudyn_plant import ExudynPlant
from twin.plants.pinocchio_plant import PinocchioPlant

Q0 = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])
DT_NS = 2_000_000
AMP = np.array([4.0, 4.0, 2.5, 0.8, 0.8, 0.3])
FREQ = np.array([0.5, 0.7, 0.9, 1.1, 1.3, 1.7])


def block(plant, steps: int, out: list[float]) -> None:
    plant.setup(0)
    tau = plant.inputs["tau"]
    clock = time.perf_counter_ns
    for k in range(steps):
        tau[:] = AMP * np.sin(2 * np.pi * FREQ * k * DT_NS * 1e-9)
        t0 = clock()
        plant.step(k * DT_NS, DT_NS)
        out.append((clock() - t0) * 1e-3)  # us


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps per block")
    ap.add_argument("--repeats", type=int, default=5, help="blocks per plant")
    args = ap.parse_args()
    robot = Ur10eDescription().build()
    per_s = round(1e9 / DT_NS)

    print(
        f"one {DT_NS / 1e6:g} ms communication step, internal step 1 ms, "
        f"{args.repeats} x {args.steps} steps per plant; median [us]"
    )
    print(
        f"{'scheme':<24}{'exudyn':>10}{'pinocchio':>12}{'exu/pin':>9}"
        f"{'exudyn ms/sim s':>17}{'pin ms/sim s':>14}"
    )
    for scheme in ("explicit-euler", "rk4"):
        ex = ExudynPlant(robot, Q0, integrator=scheme)
        pp = PinocchioPlant(robot, Q0, integrator=scheme)
        te: list[float] = []
        tp: list[float] = []
        block(ex, 200, [])  # warm-up
        block(pp, 200, [])
        for _ in range(args.repeats):
            block(ex, args.steps, te)
            block(pp, args.steps, tp)
        me, mp = statistics.median(te), statistics.median(tp)
        print(
            f"{scheme:<24}{me:>10.1f}{mp:>12.1f}{me / mp:>9.2f}"
            f"{me * per_s / 1e3:>17.1f}{mp * per_s / 1e3:>14.1f}"
        )

    # Friction: Exudyn only (PinocchioPlant has none).
    for scheme in ("explicit-euler", "rk4"):
        ex = ExudynPlant(robot, Q0, integrator=scheme, friction=FrictionParams())
        te = []
        block(ex, 200, [])
        for _ in range(args.repeats):
            block(ex, args.steps, te)
        me = statistics.median(te)
        print(
            f"{scheme + '+friction':<24}{me:>10.1f}{'-':>12}{'-':>9}"
            f"{me * per_s / 1e3:>17.1f}{'-':>14}"
        )


if __name__ == "__main__":
    main()

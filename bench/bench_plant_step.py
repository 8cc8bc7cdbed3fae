"""Per-step cost from Python of every plant: one 2 ms communication step with 1 ms
internal steps, a fresh small torque every step, for each integration scheme a plant
offers, with and without friction.

    .venv/bin/python bench/bench_plant_step.py [--steps 2000] [--repeats 5] [--fmu PATH]

Prints the median cost of one ``step`` (the torque write excluded), its ratio to the
Pinocchio plant with the same scheme, and the cost per simulated second (500 steps);
then where the FMU step's time goes: the three FMI calls alone (bare C pointers, as
FmuPlant makes them) and fmpy's high-level ``FMU2Slave`` for comparison. Blocks of the
plants alternate, so that load on a shared machine hits all alike. Builds the FMU into a
temporary folder unless --fmu is given.
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from _entry import run

from twin_cosim.twin.fmu_build import build_fmu
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.integrators import INTEGRATORS
from twin_cosim.twin.model import Ur10eDescription
from twin_cosim.twin.plants.exudyn_plant import ExudynPlant
from twin_cosim.twin.plants.factory import friction_start_values
from twin_cosim.twin.plants.fmu_plant import FmuPlant
from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant

Q0 = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])
DT_NS = 2_000_000
AMP = np.array([4.0, 4.0, 2.5, 0.8, 0.8, 0.3])
FREQ = np.array([0.5, 0.7, 0.9, 1.1, 1.3, 1.7])
CODES = {n: r.fmu_code for n, r in INTEGRATORS.items()}


def block(plant, steps: int, out: list[float]) -> None:
    plant.setup(0)
    tau = plant.inputs["tau"]
    clock = time.perf_counter_ns
    try:
        for k in range(steps):
            tau[:] = AMP * np.sin(2 * np.pi * FREQ * k * DT_NS * 1e-9)
            t0 = clock()
            plant.step(k * DT_NS, DT_NS)
            out.append((clock() - t0) * 1e-3)  # us
    finally:
        plant.teardown()


def fmi_calls(fmu_path: Path, steps: int, repeats: int) -> dict[str, float]:
    """Median per-call cost [us] of the FMI calls, timed over blocks of ``steps`` calls."""
    fp = FmuPlant(fmu_path, Q0)
    fp.setup(0)
    c, dbl, one = fp._c, ctypes.c_double, ctypes.c_int(1)
    res: dict[str, list[float]] = {"setReal(6)": [], "doStep": [], "getReal(18)": []}
    t = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            fp._set_real(c, fp._vr_in, fp._n_in_c, fp._in)
        res["setReal(6)"].append((time.perf_counter_ns() - t0) * 1e-3 / steps)
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            fp._do_step(c, dbl(t), dbl(0.002), one)
            t += 0.002
        res["doStep"].append((time.perf_counter_ns() - t0) * 1e-3 / steps)
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            fp._get_real(c, fp._vr_out, fp._n_out_c, fp._out)
        res["getReal(18)"].append((time.perf_counter_ns() - t0) * 1e-3 / steps)
    fmu = fp._fmu
    vr_in, vr_out = list(fp._vr_in), list(fp._vr_out)
    tau = [0.0] * 6
    hl = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(steps):
            fmu.setReal(vr_in, tau)
            fmu.doStep(t, 0.002)
            fmu.getReal(vr_out)
            t += 0.002
        hl.append((time.perf_counter_ns() - t0) * 1e-3 / steps)
    fp.teardown()
    out = {k: statistics.median(v) for k, v in res.items()}
    out["fmpy FMU2Slave set+doStep+get"] = statistics.median(hl)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps per block")
    ap.add_argument("--repeats", type=int, default=5, help="blocks per plant")
    ap.add_argument("--fmu", type=Path, default=None, help="FMU to time (default: build one)")
    args = ap.parse_args()
    robot = Ur10eDescription().build()
    friction = FrictionParams()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.fmu or build_fmu(Path(tmp) / "ur10e.fmu")

        def fmu(scheme: str, f: FrictionParams | None):
            sv = {"integrator": CODES[scheme], **(friction_start_values(f) if f else {})}
            return FmuPlant(path, Q0, start_values=sv)

        def makers(scheme: str, f: FrictionParams | None) -> dict:
            out = {
                "pinocchio": lambda: PinocchioPlant(robot, Q0, integrator=scheme, friction=f),
                "fmu": lambda: fmu(scheme, f),
            }
            if scheme != "semi-implicit-euler":  # Exudyn's solvers have no such scheme
                out["exudyn"] = lambda: ExudynPlant(robot, Q0, integrator=scheme, friction=f)
            return out

        rows = [(s, f is not None, makers(s, f)) for s in CODES for f in (None, friction)]
        print(
            f"one 2 ms communication step, internal step 1 ms, {args.repeats} x {args.steps} "
            "steps per plant; median us per step (ratio to pinocchio, same scheme)"
        )
        print(f"{'scheme':<20}{'friction':>9}{'pinocchio':>11}{'fmu':>15}{'exudyn':>15}")
        for scheme, fr, makers in rows:
            times: dict[str, list[float]] = {k: [] for k in makers}
            for make in makers.values():
                block(make(), 200, [])  # warm-up
            for _ in range(args.repeats):
                for name, make in makers.items():
                    block(make(), args.steps, times[name])
            med = {k: statistics.median(v) for k, v in times.items()}
            cells = [f"{med['pinocchio']:>11.1f}"]
            for name in ("fmu", "exudyn"):
                m = med.get(name)
                cells.append(f"{m:>8.1f} ({med['pinocchio'] / m:4.1f}x)" if m else f"{'-':>15}")
            print(f"{scheme:<20}{'on' if fr else 'off':>9}{''.join(cells)}")
        print("\nFMU calls alone (median per call over blocks) [us]")
        for name, m in fmi_calls(path, args.steps, args.repeats).items():
            print(f"  {name:<32}{m:>8.2f}")


if __name__ == "__main__":
    run(main)

"""How long ``validate --calibrate`` takes on a 60 s, 500 Hz log, and what it recovers.

    .venv/bin/python bench/bench_calibration.py [--duration 60] [--repeats 3]

The log is generated (``validation.generator``: a robot with a known payload, armature,
friction and 4 ms delay, noisy, jittered, with dropped rows) and written as ur_rtde's
CSV.gz, outside the timing; then the median wall time of reading it and calibrating
(all targets), and the estimates against the truth.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from twin.model import Ur10eDescription
from validation.calibration import calibrate
from validation.generator import LogSpec, RobotTruth, generate, write_ur_rtde
from validation.logs import read_log

TRUTH = RobotTruth(
    payload_mass=3.0,
    payload_com=(0.02, -0.01, 0.05),
    armature=(0.12, 0.12, 0.08, 0.03, 0.03, 0.03),
    viscous=(5.0, 5.0, 3.0, 1.0, 1.0, 1.0),
    coulomb=(3.0, 3.0, 2.0, 0.5, 0.5, 0.5),
    delay=0.004,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    spec = LogSpec(
        duration=a.duration, seed=1, truth=TRUTH, q_noise=1e-5, qd_noise=1e-4,
        torque_noise=0.05, clock_jitter=2e-5, drop_fraction=0.002,
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "robot.csv.gz"
        write_ur_rtde(generate(spec), path)
        times, result = [], None
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            log = read_log(path)
            result = calibrate(log, Ur10eDescription(), None)
            times.append(time.perf_counter() - t0)
    c = result

    def worst(key: str, truth: tuple[float, ...]) -> float:
        est = np.array([e["value"] for e in c[key]])
        return float(np.max(np.abs(est / np.array(truth) - 1)) * 100)

    com = np.array(c["payload"]["com_m"]["value"])
    runs = ", ".join(f"{x:.2f}" for x in times)
    print(f"{a.duration:g} s log, {len(log)} rows: read + calibrate median "
          f"{statistics.median(times):.2f} s ({runs})")  # fmt: skip
    print(f"payload mass {c['payload']['mass_kg']['value']:.4f} kg (truth 3.0), centre of "
          f"mass error {np.linalg.norm(com - TRUTH.payload_com) * 1e3:.2f} mm")  # fmt: skip
    print(f"delay {c['delay_s']['value'] * 1e3:.2f} ms (truth 4.0)")
    print(f"worst errors: armature {worst('armature_kg_m2', TRUTH.armature):.1f}%, viscous "
          f"{worst('viscous_nm_s_per_rad', TRUTH.viscous):.1f}%, Coulomb "
          f"{worst('coulomb_nm', TRUTH.coulomb):.1f}%")  # fmt: skip
    h = c["held_back"]
    print(f"held-back residual {h['rms_nm_all_before']:.3f} -> {h['rms_nm_all_after']:.3f} N m RMS")


if __name__ == "__main__":
    main()

"""How long validation.logs.read_log takes on a one-hour 500 Hz ur_rtde log (goal: <= 10 s).

Writes a synthetic ur_rtde recording (timestamp + 16 six-vectors + 6 scalars = 103 columns,
smooth signals at ur_rtde's 6 decimals) into a temporary folder, plain and .csv.gz, and
prints the median read time over --repeats for all columns and for the four vectors a
validation check reads, with the file sizes.

    .venv/bin/python bench/bench_log_read.py [--rows 1800000] [--repeats 3] [--no-gz]
"""

from __future__ import annotations

import argparse
import gzip
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _entry import run

from twin_cosim.validation.logs import read_log

VECTORS = [
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "joint_temperatures",
    "actual_joint_voltage",
]
SCALARS = [
    "speed_scaling",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "actual_execution_time",
    "actual_main_voltage",
]
CHECK = ["actual_q", "actual_qd", "target_moment", "actual_TCP_pose"]


def synthetic(rows: int) -> pa.Table:
    """A log's worth of smooth signals (sines of differing period per column), rounded as
    ur_rtde writes them, so that size and compressibility are those of a real log."""
    rng = np.random.default_rng(0)
    t = np.round(np.arange(rows) * 0.002, 3)
    cols: dict[str, np.ndarray] = {"timestamp": t}
    names = [f"{v}_{i}" for v in VECTORS for i in range(6)] + SCALARS
    for name in names:
        a, w, phase = rng.uniform(0.1, 2.0), rng.uniform(0.05, 2.0), rng.uniform(0, 6)
        x = a * np.sin(w * t + phase) + 1e-4 * rng.standard_normal(rows)
        cols[name] = np.round(x, 6)
    return pa.table(cols)


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_800_000, help="rows (500 Hz: 1.8 M = 1 h)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-gz", action="store_true", help="skip the .csv.gz file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_log_read_") as tmp:
        start = time.perf_counter()
        table = synthetic(args.rows)
        plain = Path(tmp) / "robot_data.csv"
        pacsv.write_csv(table, plain)
        files = [plain]
        if not args.no_gz:
            gz = Path(tmp) / "robot_data.csv.gz"
            # Level 1: pyarrow's own gzip stream writes at ~3 MB/s here; the level changes
            # the size a little and the read time hardly (inflate costs the same).
            with gzip.open(gz, "wb", compresslevel=1) as out:
                pacsv.write_csv(table, out)
            files.append(gz)
        del table
        print(
            f"{args.rows} rows x {len(VECTORS) * 6 + len(SCALARS) + 1} columns, "
            f"written in {time.perf_counter() - start:.1f} s; median of {args.repeats}:"
        )
        for path in files:
            size = path.stat().st_size / 1024**2
            t_all = median_time(lambda p=path: read_log(p), args.repeats)
            t_check = median_time(lambda p=path: read_log(p, columns=CHECK), args.repeats)
            print(
                f"  {path.name:18s} {size:8.0f} MiB   all columns {t_all:6.2f} s   "
                f"{len(CHECK)} vectors ({', '.join(CHECK)}) {t_check:6.2f} s"
            )
    return 0


if __name__ == "__main__":
    run(main)

"""Plots of one run: path against reference, tracking error over time, solve times."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin_cosim.controller.trajectories import PLANES, Trajectory


def plot_run(
    out: Path,
    traj: Trajectory,
    t: np.ndarray,
    p: np.ndarray,
    error: np.ndarray,
    calls: np.ndarray,
) -> list[Path]:
    """t (n,), true tool0 positions p (n, 3), tracking error (n,) [m], MPC calls."""
    ref, _ = traj.sample(np.linspace(0.0, traj.duration, 2000))
    a, b = PLANES[traj.plane]
    labels = "xyz"
    paths = []

    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(ref[:, a] * 1e3, ref[:, b] * 1e3, "k--", lw=1, label="reference")
    ax.plot(p[:, a] * 1e3, p[:, b] * 1e3, lw=1.2, label="tool0")
    ax.set_xlabel(f"{labels[a]} [mm]")
    ax.set_ylabel(f"{labels[b]} [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{traj.name}: task-space path")
    ax.legend()
    paths.append(_save(fig, out / "path.png"))

    err = error * 1e3
    p_des, _ = traj.sample(t)
    comp = (p - p_des) * 1e3
    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.plot(t, err, lw=1.0, color="k", label="|e|")
    for k, axis in enumerate("xyz"):
        ax.plot(t, comp[:, k], lw=0.6, alpha=0.8, label=f"e_{axis}")
    ax.axhline(err.mean(), color="k", ls="--", lw=0.8, label=f"mean |e| {err.mean():.2f} mm")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error [mm]")
    ax.legend(fontsize=8, ncol=5, loc="upper center")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "tracking_error.png"))

    if len(calls):
        st = calls[:, 1] * 1e3
        fig, ax = plt.subplots(figsize=(6, 3.2))
        ax.hist(st, bins=60, color="C2")
        ax.axvline(np.median(st), color="k", ls="--", lw=1, label=f"median {np.median(st):.2f} ms")
        ax.axvline(
            np.percentile(st, 99),
            color="C3",
            ls=":",
            lw=1,
            label=f"p99 {np.percentile(st, 99):.2f} ms",
        )
        ax.set_xlabel("MPC solve time [ms]")
        ax.set_ylabel("calls")
        ax.legend()
        paths.append(_save(fig, out / "solve_time.png"))
    return paths


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

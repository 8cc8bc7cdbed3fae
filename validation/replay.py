"""Replay: the logged torques fed open loop into the twin's plants, from the logged state.

Each window starts a plant at the logged (q, qd) of one row and drives it, every sample
period, with the logged joint torque; the drift of its joints and of tool0 from the log
after each window length says how well the plant's dynamics predict the robot's with no
feedback to hide the difference (a wrong payload, armature or friction grows as t^2).

Torque. ``target_moment`` is the full joint torque, gravity included (as the dynamics
check compares it); a plant's input ``tau`` excludes gravity, each plant adding g(q) of
its own state at the step start. So the plant at tick k gets u_log[k] - g(q_plant,k)
(g of the twin's robot, Pinocchio), which nets the logged torque. The twin's delay shifts
it by round(delay / period) samples, as ``twin.blocks.DelayBlock`` does; its friction is
the plant's own (``make_plant``); noise is refused (the replay compares noise-free
states). Windows start at up to ``max_starts`` evenly spaced rows where the longest
window, and the delay's earlier torques, fit in one gap-free stretch (``checks``' gaps):
a replay never crosses a gap.

Cost. The Pinocchio and Exudyn plants are made once and started again per window by
their ``setup``, which resets the state to their ``q0``/``v0`` (measured bit-identical to
a fresh plant; an Exudyn tree costs ~70 ms to build). The FMU takes its start velocity
at instantiation, so it is made afresh per window: ~6 ms each, the binary probe being
cached.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from numbers import Integral
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from twin_cosim.controller.metrics import tool_positions
from twin_cosim.twin.component import Component
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.model import RobotModel
from twin_cosim.twin.plants import PLANT_NAMES, describe_plant
from twin_cosim.twin.plants.factory import make_plant
from twin_cosim.twin.timebase import to_ns
from twin_cosim.twin.twin_config import TwinConfig
from twin_cosim.validation.checks import MIN_SAMPLES, CheckResult, _skip, _stretches, sample_period
from twin_cosim.validation.logs import RobotLog

NEEDS = ("actual_q", "actual_qd", "target_moment")
INTERNAL_STEP = 0.001  # s: the plants' default internal step, as in a run
# A plant that replays the log exactly (a log of its own run) drifts 0: drawn here, on a
# log scale, instead of not at all.
PLOT_FLOOR_MM = 1e-9


def replay(
    log: RobotLog,
    robot: RobotModel,
    plants: Sequence[str] = ("pinocchio",),
    twin: TwinConfig | None = None,
    windows: Sequence[float] = (0.05, 0.1, 0.25, 0.5),
    max_starts: int = 20,
    torque: str = "target_moment",
) -> CheckResult:
    """Open-loop drift of each plant (``make_plant`` specs: pinocchio, exudyn, an .fmu
    path) against the log, per window length [s]. Joint drift of a window: the largest
    |q_plant - q_log| over the joints [rad]; TCP drift: |p_plant - p_log| of tool0 [mm].
    ``torque``: the log's torque column (the caller gives a twin without delay for a
    torque that acts now, as ``checks.CURRENT_TORQUE``)."""
    needs = (*NEEDS[:2], torque)
    skipped = _skip("replay", needs, log)
    if skipped is not None:
        return skipped
    twin = twin if twin is not None else TwinConfig()
    if twin.noise is not None:
        raise ValueError(
            "replay compares noise-free plant states with the log: give a twin without noise"
        )
    specs = list(dict.fromkeys(plants))
    if not specs:
        raise ValueError("replay needs at least one plant")
    if not (isinstance(max_starts, Integral) and max_starts >= 1):
        raise ValueError(f"max_starts must be an integer >= 1, got {max_starts!r}")
    lengths = _window_lengths(windows)
    if len(log) < MIN_SAMPLES:
        return CheckResult("replay", needs, "skipped", f"{len(log)} samples: too few")
    t = log.t
    period = sample_period(t)
    steps = _window_steps(lengths, period)
    shift = round(twin.delay / period)
    starts = _starts(t, period, steps[-1], shift, max_starts)
    if len(starts) == 0:
        return CheckResult(
            "replay", needs, "skipped",
            f"no gap-free stretch holds a {lengths[-1]:g} s window"
            + (f" and the {shift} samples of delay before it" if shift else ""),
        )  # fmt: skip
    q, v, u = (log.get(c) for c in needs)
    ends = starts[:, None] + np.asarray(steps)[None, :]  # (starts, windows): log rows
    p_log = tool_positions(robot, q[ends.ravel()]).reshape(*ends.shape, 3)
    run = _Run(t, q, v, u, starts, steps, shift, period)
    per_plant = {}
    for spec in specs:
        t0 = time.perf_counter()
        q_end = _replay_plant(spec, robot, twin.friction, run)
        wall = time.perf_counter() - t0
        p_end = tool_positions(robot, q_end.reshape(-1, q.shape[1])).reshape(p_log.shape)
        per_plant[describe_plant(spec)] = (q_end - q[ends], p_end - p_log, wall)
    return _result(robot, twin, lengths, steps, starts, t, period, shift, per_plant, needs)


class _Run:
    """The log's part a replay reads, and where its windows lie."""

    def __init__(self, t, q, v, u, starts, steps, shift, period) -> None:
        self.t, self.q, self.v, self.u = t, q, v, u
        self.starts, self.steps, self.shift = starts, steps, shift
        self.dt_ns = to_ns(period)


def _window_lengths(windows: Sequence[float]) -> list[float]:
    lengths = sorted({float(w) for w in windows})
    if not lengths or not all(np.isfinite(w) and w > 0 for w in lengths):
        raise ValueError(f"windows must be window lengths > 0 s, got {list(windows)!r}")
    return lengths


def _window_steps(lengths: list[float], period: float) -> list[int]:
    steps = [round(w / period) for w in lengths]
    if steps[0] < 1:
        raise ValueError(
            f"window {lengths[0]:g} s is under half the log's sample period ({period:g} s)"
        )
    return steps


def _starts(t: np.ndarray, period: float, n: int, shift: int, max_starts: int) -> np.ndarray:
    """Rows s with rows s .. s + n and the torques from s - shift on in one stretch, at
    most ``max_starts`` of them, evenly spaced over the candidates."""
    candidates = [
        np.arange(lo + shift, hi - n) for lo, hi in _stretches(t, period) if hi - n > lo + shift
    ]
    rows = np.concatenate(candidates) if candidates else np.zeros(0, dtype=int)
    if len(rows) <= max_starts:
        return rows
    return rows[np.unique(np.round(np.linspace(0, len(rows) - 1, max_starts)).astype(int))]


# --- the plants --------------------------------------------------------------------------


def _replay_plant(
    spec: str, robot: RobotModel, friction: FrictionParams | None, run: _Run
) -> np.ndarray:
    """q of the plant at each window's end: (starts, windows, nq)."""

    def at(s: int) -> Component:
        return make_plant(
            spec, robot, run.q[s].copy(), INTERNAL_STEP, friction=friction, v0=run.v[s].copy()
        )

    # make_plant first, for every spec: a spec it refuses raises its own error unchanged.
    made = at(run.starts[0])
    if spec not in PLANT_NAMES:
        _check_fmu_velocity(made)
    data = robot.create_data()
    out = np.empty((len(run.starts), len(run.steps), robot.nq))
    plant: Component | None = None
    try:
        for i, s in enumerate(run.starts):
            plant = _started(spec, made, run, s, plant, at)
            out[i] = _drive(plant, robot.model, data, run, s)
    finally:
        if plant is not None:
            plant.teardown()
    return out


def _started(spec, made, run: _Run, s: int, previous, at) -> Component:
    """The plant set up at the logged state of row s."""
    if spec in PLANT_NAMES:
        # setup() resets the state to q0 / v0 (a fresh plant's, to the bit): reuse it.
        made.q0, made.v0 = run.q[s].copy(), run.v[s].copy()
        plant = made
    else:  # an FMU takes its start state at instantiation: a new one (~6 ms)
        if previous is not None:
            previous.teardown()
        plant = made if previous is None else at(s)
    plant.setup(to_ns(run.t[s]))
    return plant


def _check_fmu_velocity(made) -> None:
    names = {v.name for v in made.model_description.modelVariables}
    missing = [f"v0[{i + 1}]" for i in range(len(made.q0)) if f"v0[{i + 1}]" not in names]
    if missing:
        # Without them FmuPlant would start the FMU at rest, silently: not the logged state.
        raise ValueError(
            f"FMU {str(made.path)!r} has no start velocity {missing[0]}: it cannot be "
            "replayed from the logged state; give an FMU with v0[i] parameters"
        )


def _drive(plant: Component, model: pin.Model, data: pin.Data, run: _Run, s: int) -> np.ndarray:
    """Step the plant open loop from row s; q at each window's end (windows, nq)."""
    tau, qp = plant.inputs["tau"], plant.outputs["q"]
    u, dt_ns, t0_ns = run.u, run.dt_ns, to_ns(run.t[s])
    out = np.empty((len(run.steps), model.nq))
    j = 0
    for k in range(run.steps[-1]):
        # The plant adds g of its own state: take it off, so the net torque is the log's.
        tau[:] = u[s + k - run.shift] - pin.computeGeneralizedGravity(model, data, qp)
        plant.step(t0_ns + k * dt_ns, dt_ns)
        while j < len(run.steps) and run.steps[j] == k + 1:
            out[j] = qp
            j += 1
    return out


# --- figures -----------------------------------------------------------------------------


def _window_figures(dq: np.ndarray, dp: np.ndarray, names: list[str]) -> dict:
    """One plant, one window length: dq (starts, nq) rad, dp (starts, 3) m."""
    joint = np.abs(dq).max(axis=1)
    tcp = np.linalg.norm(dp, axis=1) * 1e3
    ok = np.isfinite(joint) & np.isfinite(tcp)  # a window that diverged has no drift
    figures = {"windows": int(ok.sum()), "diverged": int((~ok).sum())}
    if not ok.any():
        return figures | {"joint_rad": None, "tcp_mm": None}
    per_joint = np.abs(dq[ok]).max(axis=0)
    figures["joint_rad"] = {
        "median": float(np.median(joint[ok])),
        "max": float(joint[ok].max()),
        "per_joint_max": dict(zip(names, per_joint.tolist())),
    }
    figures["tcp_mm"] = {"median": float(np.median(tcp[ok])), "max": float(tcp[ok].max())}
    return figures


def _key(w: float) -> str:
    return f"{w:g}"


def _note(label: str, lengths: list[float], plant: dict, starts: int) -> str:
    parts = []
    for w in lengths:
        f = plant["windows"][_key(w)]
        if f["tcp_mm"] is None:
            parts.append(f"every window diverged by {w:g} s")
            continue
        tcp = f["tcp_mm"]
        part = f"{tcp['median']:.3g} mm median ({tcp['max']:.3g} max) after {w:g} s"
        parts.append(part + (f" ({f['diverged']} windows diverged)" if f["diverged"] else ""))
    return (
        f"{label}, open loop from the logged state over {starts} windows: the TCP drifts "
        + ", ".join(parts)
    )


def _result(robot, twin, lengths, steps, starts, t, period, shift, per_plant, needs) -> CheckResult:
    names = robot.joint_names
    plants: dict = {}
    series: dict[str, np.ndarray] = {"window_s": np.asarray(lengths)}
    for label, (dq, dp, wall) in per_plant.items():
        win = {_key(w): _window_figures(dq[:, j], dp[:, j], names) for j, w in enumerate(lengths)}
        plants[label] = {"wall_s": wall, "windows": win}
        # Per window too: the signed joint error (starts, windows, nq) rad, so that plants
        # can be compared state for state, and the TCP drift (starts, windows) mm.
        series[f"joint_rad/{label}"] = dq
        series[f"tcp_mm/{label}"] = np.linalg.norm(dp, axis=2) * 1e3
        nan = {"median": np.nan, "max": np.nan}
        for stat in ("median", "max"):
            series[f"tcp_{stat}_mm/{label}"] = np.array(
                [(win[_key(w)]["tcp_mm"] or nan)[stat] for w in lengths]
            )
    figures = {
        "windows_s": lengths,
        "window_steps": steps,
        "starts": len(starts),
        "start_times_s": (t[starts] - t[0]).tolist(),
        "sample_period_ms": period * 1e3,
        "twin_delay_s": twin.delay,
        "delay_samples": shift,
        "twin_friction": twin.friction is not None,
        "plants": plants,
    }
    notes = [_note(label, lengths, p, len(starts)) for label, p in plants.items()]
    return CheckResult("replay", needs, figures=figures, notes=notes, series=series)


def replay_plot(out: Path, result: CheckResult) -> str:
    """``replay_drift.png``: TCP drift against window length, per plant (median solid,
    max dashed, log scale); returns the file name."""
    w = result.series["window_s"]
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for i, label in enumerate(result.figures["plants"]):
        # Plants that agree draw on top of each other: hollow markers of their own keep
        # each one visible.
        style = {"color": f"C{i}", "marker": "osD^v"[i % 5], "mfc": "none", "ms": 9 - 1.5 * (i % 5)}
        for kind, line, name in (("median", "-", label), ("max", "--", f"{label} max")):
            drift = np.maximum(result.series[f"tcp_{kind}_mm/{label}"], PLOT_FLOOR_MM)
            ax.plot(w, drift, line, label=name, **style)
    ax.set_yscale("log")
    ax.set_xlabel("open-loop window [s]")
    ax.set_ylabel(f"TCP drift from the log [mm] (>= {PLOT_FLOOR_MM:g})")
    ax.set_title(f"replay of the logged torque ({result.figures['starts']} windows)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = "replay_drift.png"
    fig.savefig(Path(out) / name, dpi=110)
    plt.close(fig)
    return name

"""Do tuned gains survive the twin's uncertainty? The tuned and the default parameters
on the nominal twin and on a set of perturbed twins, side by side.

A twin is calibrated, not known: the payload on the flange changes from job to job, the
friction from the fitted values with temperature and wear, the actuation delay with the
network, the armature is an estimate. Gains tuned on one twin can be overfit to it: they
beat the defaults there and lose to them, or diverge, on a twin a little different.
Before they go to a robot, ``run_robustness`` runs the task with both parameter sets on
the nominal twin and on ``n`` perturbed ones and reports, per parameter set, the
distribution of the tracking error (the mean error of each run: median, quantiles,
worst; the max error too), the runs that diverged or failed, and how much of the
nominal improvement the tuned gains keep on the perturbed twins.

``perturbed_twins`` draws the twins: a Latin hypercube (``tuning.space.latin_hypercube``,
from the seed only) over four factors, each drawn independently per twin:

===================  =========  =====================================================
 factor               default    what it does to the base twin
===================  =========  =====================================================
 ``payload_kg``       0 - 5      the mass of the twin's ``[payload]`` (a point mass at
                                 the base twin's payload CoM, else at the flange);
                                 uniform
 ``friction_scale``   0.5 - 2    multiplies the viscous and Coulomb coefficients of the
                                 base twin's friction (the UR controller's compensated
                                 shares stay); log-uniform, so x0.5 and x2 are as likely
 ``delay_s``          2 - 8 ms   the actuation delay, a whole number of 2 ms control
                                 periods (``twin.twin_config.check_delay_period``),
                                 each period count in the range equally likely
 ``armature_scale``   0.5 - 2    multiplies the base twin's armature (else the UR10e
                                 description's 0.1 kg m^2 per joint); log-uniform
===================  =========  =====================================================

Each perturbed twin is a whole ``TwinConfig``: the payload is in its ``[payload]``
table, so ``RunConfig.payload_mass`` stays 0 (``RunConfig.robot_description`` takes the
twin's payload; giving both is refused) and ``twin.to_toml()`` is a twin file that
``twin-cosim run --twin`` reproduces the run with. ``PerturbedTwin.run_config`` makes the
run of a task on it.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import math
import numbers
import os
import re
import shutil
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from twin_cosim.controller.params import MpcParams, check_params_path
from twin_cosim.controller.provenance import TunedFile
from twin_cosim.controller.run_config import FEEDBACK_RATE, RunConfig, describe_task, validate
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.tuning.executors import make_executor, parse_executor
from twin_cosim.tuning.store import jsonl_lines
from twin_cosim.twin.model import Ur10eDescription
from twin_cosim.twin.outcome import ExitCode, InputError, deferred_signals, interrupt_code, one_line
from twin_cosim.twin.outputs import ResultFolder
from twin_cosim.twin.twin_config import MAX_ARMATURE, PayloadParams, TwinConfig
from twin_cosim.twin.uncertainty import (
    DEFAULT_RANGES,
    FACTORS,
    LOG_UNIFORM,
    Ranges,
    load_ranges,
)
from twin_cosim.twin.versions import versions

PARAM_SETS = ("default", "tuned")
NOMINAL = "nominal"
MARKER = "robustness.json"  # what a robustness folder holds: ResultFolder's marker
# Below this improvement on the nominal twin, a share of it kept says nothing (a 0.4%
# gain made a 0.3% loss "-75% kept" and a 1% one "-6235%"): not computed.
KEPT_MIN_GAIN = 0.05


# -- the perturbations --------------------------------------------------------------------


@dataclass(frozen=True)
class PerturbedTwin:
    """One twin of a robustness check: its name, the factors drawn for it (the values
    applied: the delay in seconds, on the 2 ms grid) and the whole twin."""

    name: str
    factors: dict[str, float]
    twin: TwinConfig

    @property
    def payload_mass(self) -> float:
        """The payload this twin carries [kg] (in its ``[payload]`` table)."""
        return self.twin.payload.mass if self.twin.payload is not None else 0.0

    def run_config(self, task: RunConfig, params: MpcParams | None = None) -> RunConfig:
        """``task`` on this twin (with ``params``, if given). The twin carries the
        payload: a task with a payload of its own is refused (it would be given twice)."""
        if task.payload_mass:
            raise InputError(
                f"the task has a payload of {task.payload_mass:g} kg, and the perturbed twins "
                "carry their own (payload_kg); leave the task's payload at 0"
            )
        return replace(task, twin=self.twin, params=task.params if params is None else params)


def nominal_twin(base: TwinConfig) -> PerturbedTwin:
    """The base twin itself, named ``nominal``, with the factors it has."""
    factors = {
        "payload_kg": base.payload.mass if base.payload is not None else 0.0,
        "friction_scale": 1.0,
        "delay_s": base.delay,
        "armature_scale": 1.0,
    }
    return PerturbedTwin(NOMINAL, factors, base)


def _factor(name: str, lo: float, hi: float, u: float) -> float:
    """The value of one factor at the unit coordinate ``u`` of the hypercube."""
    if name == "delay_s":
        # Periods, not seconds, are drawn: rounding a uniform delay to the grid would
        # give the two ends of the range half the weight of the periods between them.
        p_lo, p_hi = round(lo * FEEDBACK_RATE), round(hi * FEEDBACK_RATE)
        return (p_lo + min(int(u * (p_hi - p_lo + 1)), p_hi - p_lo)) / FEEDBACK_RATE
    if name in LOG_UNIFORM:
        return lo * (hi / lo) ** u
    return lo + u * (hi - lo)


def apply_factors(base: TwinConfig, factors: dict[str, float]) -> TwinConfig:
    """``base`` with the four factors applied (see the module's table)."""
    com = base.payload.com if base.payload is not None else (0.0, 0.0, 0.0)
    friction = base.friction
    if friction is not None:
        s = factors["friction_scale"]
        friction = replace(
            friction,
            viscous=tuple(x * s for x in friction.viscous),
            coulomb=tuple(x * s for x in friction.coulomb),
        )
    armature = base.armature if base.armature is not None else Ur10eDescription().armature
    return replace(
        base,
        payload=PayloadParams(factors["payload_kg"], com),
        friction=friction,
        delay=factors["delay_s"],
        armature=tuple(a * factors["armature_scale"] for a in armature),
        uncertainty=None,  # one twin of the box, not the box
    )


def perturbed_twins(
    base: TwinConfig, n: int, seed: int, ranges: Ranges = DEFAULT_RANGES
) -> list[PerturbedTwin]:
    """``n`` twins around ``base``, from a Latin hypercube over ``ranges`` seeded by
    ``seed`` only (the same arguments give the same twins, on any machine), named
    ``twin_01`` ... Raises InputError for what cannot be drawn: no twin, a seed
    outside [0, ``tuning.space.MAX_SEED``], friction to scale on a base twin without
    friction, an armature beyond the twin's bound."""
    from twin_cosim.tuning.space import check_seed, latin_hypercube

    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise InputError(f"the number of perturbed twins must be at least 1, got {n!r}")
    check_seed(seed, "the seed")
    if base.friction is None and ranges.friction_scale != (1.0, 1.0):
        raise InputError(
            "the base twin has no friction to scale (friction_scale); give a twin with a "
            "[friction] table (or --friction), or fix friction_scale = [1.0, 1.0] in the ranges"
        )
    armature = base.armature if base.armature is not None else Ur10eDescription().armature
    if max(armature) * ranges.armature_scale[1] > MAX_ARMATURE:
        raise InputError(
            f"armature_scale up to {ranges.armature_scale[1]:g} takes the armature "
            f"{max(armature):g} kg m^2 beyond the twin's bound of {MAX_ARMATURE:g} kg m^2; "
            "lower the range's upper end"
        )
    n, seed = int(n), int(seed)
    u = latin_hypercube(n, len(FACTORS), seed)
    twins = []
    width = max(2, len(str(n)))
    for i, row in enumerate(u, start=1):
        factors = {
            name: _factor(name, *getattr(ranges, name), float(x)) for name, x in zip(FACTORS, row)
        }
        twins.append(PerturbedTwin(f"twin_{i:0{width}d}", factors, apply_factors(base, factors)))
    return twins


# -- the runs -----------------------------------------------------------------------------
@dataclass(frozen=True)
class _Job:
    twin: str
    params: str  # one of PARAM_SETS
    config: RunConfig

    @property
    def key(self) -> str:
        """What ties a run's record to its check: a digest of the whole run (the task,
        the twin drawn, the parameters, the latency, the seed). A runs.jsonl copied from
        another check names the same twin_01 with other factors or parameters."""
        text = json.dumps(self.config.to_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _run_one(config: RunConfig) -> dict:
    """One run in a worker: what the robustness summary needs of its summary."""
    from twin_cosim.controller.closed_loop import simulate

    s = simulate(config, out_dir=None, progress=False).summary
    e = s["tracking_error_mm"]
    return {
        # deploy's default watchdogs on this run (> 0: its loop would have stopped there)
        "watchdog_excess": Watchdogs().excess(s["margins"], e["max"]),
        "status": s["status"],
        "reason": s["reason"],
        "exit_code": s["exit_code"],
        "mean_mm": e["mean"],
        "max_mm": e["max"],
        "std_mm": e["std"],
        "simulated_time": s["simulated_time"],
        "wall_time": s["wall_time"],
        "saturated_fraction": s["saturated_fraction"],
        "iterations_mean": s["mpc"]["iterations_mean"],
    }


def _failed(reason: str) -> dict:
    return {"status": "error", "reason": reason, "exit_code": int(ExitCode.COMPONENT_FAILED)}


def _run_job(config: RunConfig) -> dict:
    """A worker's run; never raises: an error is that run's record."""
    try:
        return _run_one(config)
    except Exception as e:
        return _failed(f"{type(e).__name__}: {one_line(e)}")


def _run_all(
    jobs: list[_Job], log_path: Path, workers: int, progress: bool, executor: str = "local"
) -> tuple[list[dict], BaseException | None]:
    """Run ``jobs`` on a study's executor (``tuning.executors``: ``workers`` spawned
    processes, or Ray), ``workers`` at a time; each finished run is appended to
    ``log_path`` (one JSON line, fsync'd) before the next is recorded. A run whose
    worker dies is recorded as an error. Returns the records and the interruption
    (Ctrl-C / SIGTERM) that ended it early, if one did."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="run", desc="robustness", file=sys.stderr)
    records: list[dict] = []
    pending = list(jobs)
    interrupted: BaseException | None = None
    try:
        with make_executor(executor, workers, died=_failed) as ex, open(log_path, "a") as log:
            running: dict[object, _Job] = {}
            while pending or running:
                while pending and len(running) < workers:
                    job = pending.pop(0)
                    running[ex.submit(_run_job, job.config)] = job
                for handle, result in ex.wait(list(running)):
                    job = running.pop(handle)
                    record = {"twin": job.twin, "params": job.params, "run": job.key, **result}
                    # Written whole, and recorded here exactly when it is in the file.
                    with deferred_signals():
                        log.write(json.dumps(record) + "\n")
                        log.flush()
                        os.fsync(log.fileno())
                        records.append(record)
                    if bar is not None:
                        failed = sum(r["status"] != "ok" for r in records)
                        bar.set_postfix_str(f"{failed} failed", refresh=False)
                        bar.update(1)
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (twin.outcome.Terminated)
        interrupted = e
    finally:
        if bar is not None:
            bar.close()
    return records, interrupted


# -- the summary --------------------------------------------------------------------------
def _spread(values: list[float]) -> dict[str, float | None]:
    """Best, quartiles, p90 and worst of a list of errors (None where it is empty)."""
    keys = ("best", "p25", "median", "p75", "p90", "worst")
    if not values:
        return dict.fromkeys(keys)
    q = np.quantile(np.asarray(values, dtype=float), [0.0, 0.25, 0.5, 0.75, 0.9, 1.0])
    return {k: float(x) for k, x in zip(keys, q)}


def _run_row(record: dict | None) -> dict | None:
    if record is None:
        return None
    keys = ("status", "reason", "mean_mm", "max_mm", "simulated_time")
    return {**{k: record.get(k) for k in keys}, "watchdogs_past": watchdogs_past(record)}


def watchdogs_past(record: dict) -> list[str] | None:
    """The bounds of deploy's default watchdogs a run that ended ok went past (empty:
    within all); None where not recorded (a run of an older check, or one that failed)."""
    excess = record.get("watchdog_excess")
    if record.get("status") != "ok" or excess is None:
        return None
    return Watchdogs.bounds_past(excess)


def _relative_gain(default: dict | None, tuned: dict | None) -> float | None:
    """1 - tuned / default mean error, where both ran to their end."""
    if not (default and tuned and default["status"] == "ok" and tuned["status"] == "ok"):
        return None
    return 1.0 - tuned["mean_mm"] / default["mean_mm"] if default["mean_mm"] > 0 else None


def summarize(records: list[dict], twins: list[PerturbedTwin], total: int) -> dict:
    """The robustness summary of the runs recorded so far (``twins``: the nominal twin
    first, then the perturbed ones).

    Per parameter set, over the perturbed twins: how many runs ran, diverged, failed
    (diverged or any other error), and the spread of the mean and the max tracking
    error of the runs that ran to their end. The improvement: on each twin,
    1 - tuned / default mean error; ``kept`` is a twin's improvement over the nominal
    one (1: the tuned gains help as much there as on the nominal twin; 0: not at all;
    below 0: they are worse than the defaults there), computed only where the nominal
    improvement is at least ``KEPT_MIN_GAIN``. A relative, not a millimetre, measure: a
    heavier payload raises both errors."""
    by = {(r["twin"], r["params"]): r for r in records}
    nominal, perturbed = twins[0], twins[1:]
    sets: dict = {}
    for ps in PARAM_SETS:
        done = [r for t in perturbed if (r := by.get((t.name, ps))) is not None]
        ok = [r for r in done if r["status"] == "ok"]
        sets[ps] = {
            "nominal": _run_row(by.get((nominal.name, ps))),
            "runs": len(done),
            "ok": len(ok),
            "diverged": sum(r["status"] == "diverged" for r in done),
            "failed": len(done) - len(ok),
            # ran to their end, and deploy's default watchdogs would have stopped them
            "watchdog_stops": sum(bool(watchdogs_past(r)) for r in ok),
            "watchdogs_unknown": sum(watchdogs_past(r) is None for r in ok),
            "mean_error_mm": _spread([r["mean_mm"] for r in ok]),
            "max_error_mm": _spread([r["max_mm"] for r in ok]),
        }
    gain_nominal = _relative_gain(by.get((NOMINAL, "default")), by.get((NOMINAL, "tuned")))
    rows, gains, kept = [], [], []
    for t in twins:
        d, tu = by.get((t.name, "default")), by.get((t.name, "tuned"))
        g = _relative_gain(d, tu)
        k = g / gain_nominal if g is not None and (gain_nominal or 0) >= KEPT_MIN_GAIN else None
        if t is not nominal and g is not None:
            gains.append(g)
            if k is not None:
                kept.append(k)
        rows.append(
            {
                "twin": t.name,
                "factors": t.factors,
                "default": _run_row(d),
                "tuned": _run_row(tu),
                "improvement": g,
                "kept": k,
            }
        )

    def median_worst(x: list[float]) -> dict[str, float | None]:
        # Larger is better here: the worst is the smallest.
        if not x:
            return {"median": None, "worst": None, "best": None}
        return {"median": float(np.median(x)), "worst": min(x), "best": max(x)}

    both = [
        (by.get((t.name, "default")), by.get((t.name, "tuned")))
        for t in perturbed
        if (t.name, "default") in by and (t.name, "tuned") in by
    ]
    improvement = {
        "nominal": gain_nominal,
        "perturbed": median_worst(gains),
        "kept": median_worst(kept),
        "compared": len(gains),
        "tuned_better": sum(g > 0 for g in gains),
        "only_tuned_failed": sum(d["status"] == "ok" and t["status"] != "ok" for d, t in both),
        "only_default_failed": sum(d["status"] != "ok" and t["status"] == "ok" for d, t in both),
    }
    return {
        "runs": {"done": len(records), "total": total},
        "params": sets,
        "improvement": improvement,
        "twins": rows,
    }


# -- the report ---------------------------------------------------------------------------
def _mm(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _stops(s: dict) -> str:
    """A parameter set's watchdog stops: '3', or '-' where no run recorded them."""
    known = s["ok"] - s.get("watchdogs_unknown", s["ok"])
    return "-" if known == 0 and s["ok"] else str(s.get("watchdog_stops", 0))


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.0f}%"


def _run_cell(row: dict | None) -> str:
    if row is None:
        return "not run"
    if row["status"] == "ok":
        return _mm(row["mean_mm"])
    t = row.get("simulated_time")
    return f"**{row['status']}**" + (f" at {t:.2f} s" if t is not None else "")


def _range_text(ranges: Ranges) -> str:
    p, f, d, a = (getattr(ranges, k) for k in FACTORS)
    return (
        f"payload {p[0]:g}-{p[1]:g} kg, friction x{f[0]:g}-x{f[1]:g}, "
        f"delay {d[0] * 1e3:g}-{d[1] * 1e3:g} ms, armature x{a[0]:g}-x{a[1]:g}"
    )


def report_markdown(summary: dict) -> str:
    """``report.md``: what ran, the table per parameter set, the improvement, per twin."""
    inp = summary["inputs"]
    n = inp["n_twins"]
    lines = [
        f"# Robustness of {Path(inp['params_file']).name}",
        "",
        f"Tuned parameters `{inp['params_file']}` and the defaults on the nominal twin and "
        f"{n} perturbed twins (Latin hypercube, seed {inp['seed']}: "
        f"{_range_text(Ranges(**inp['ranges']))}); plant `{inp['plant']}`, "
        f"{inp['task']}. {summary['runs']['done']} of {summary['runs']['total']} runs"
        + (" (**interrupted**)." if summary["status"] == "interrupted" else "."),
        *(
            [f"Task, plant, nominal twin and MPC latency: {inp['conditions']}."]
            if inp.get("conditions")
            else []
        ),
        "",
        f"Mean tracking error of each run on the {n} perturbed twins, over the runs that "
        "ran to their end; failed: diverged or another error.",
        "",
        "| parameters | nominal mean [mm] | runs | diverged | failed | watchdog stops "
        "| mean: median [mm] | p90 | worst | max: median [mm] | worst |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ps in PARAM_SETS:
        s = summary["params"][ps]
        me, mx = s["mean_error_mm"], s["max_error_mm"]
        lines.append(
            f"| {ps} | {_run_cell(s['nominal'])} | {s['runs']} | {s['diverged']} | "
            f"{s['failed']} | {_stops(s)} | {_mm(me['median'])} | {_mm(me['p90'])} | "
            f"{_mm(me['worst'])} | {_mm(mx['median'])} | {_mm(mx['worst'])} |"
        )
    imp = summary["improvement"]
    lines += ["", "**Improvement** (1 - tuned / default mean error, on the same twin). "]
    if imp["nominal"] is None:
        lines[-1] += "On the nominal twin: not measured (a run failed or did not run). "
    else:
        lines[-1] += f"On the nominal twin: {_pct(imp['nominal'])}. "
    p, k = imp["perturbed"], imp["kept"]
    lines[-1] += (
        f"On the perturbed twins where both ran to their end ({imp['compared']} of {n}): "
        f"median {_pct(p['median'])}, worst {_pct(p['worst'])}; tuned better on "
        f"{imp['tuned_better']} of {imp['compared']}. "
    )
    if k["median"] is not None:
        lines[-1] += (
            f"Share of the nominal improvement kept: median {_pct(k['median'])}, "
            f"worst {_pct(k['worst'])}. "
        )
    elif imp["nominal"] is not None and imp["nominal"] < KEPT_MIN_GAIN:
        lines[-1] += (
            "Share of the nominal improvement kept: not computed (the tuned parameters "
            f"improve on the defaults by {100 * imp['nominal']:.1f}% on the nominal twin, under "
            f"{_pct(KEPT_MIN_GAIN)}: a share of that says nothing). "
        )
    lines[-1] += (
        f"Failed with the tuned parameters only: {imp['only_tuned_failed']}; "
        f"with the defaults only: {imp['only_default_failed']}."
    )
    lines += [
        "",
        "## Per twin",
        "",
        "| twin | payload [kg] | friction x | delay [ms] | armature x | default mean [mm] "
        "| tuned mean [mm] | improvement | kept |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["twins"]:
        f = r["factors"]
        lines.append(
            f"| {r['twin']} | {f['payload_kg']:.2f} | {f['friction_scale']:.2f} | "
            f"{f['delay_s'] * 1e3:g} | {f['armature_scale']:.2f} | {_run_cell(r['default'])} | "
            f"{_run_cell(r['tuned'])} | {_pct(r['improvement'])} | {_pct(r['kept'])} |"
        )
    lines += [
        "",
        "Each twin's file is `twins/NAME.toml`: `twin-cosim run --twin twins/NAME.toml "
        "--params ...` with the task above reproduces its run.",
    ]
    return "\n".join(lines) + "\n"


def plot_robustness(summary: dict, path: Path) -> Path:
    """Mean and max tracking error per parameter set over the perturbed twins: box, the
    runs as points joined per twin, the nominal twin as a star, failed runs as crosses
    above the axis' top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in summary["twins"] if r["twin"] != NOMINAL]
    nominal = next(r for r in summary["twins"] if r["twin"] == NOMINAL)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    rng = np.random.default_rng(0)
    jitter = rng.uniform(-0.08, 0.08, len(rows))
    for ax, key, title in zip(axes, ("mean_mm", "max_mm"), ("mean", "max")):
        values = [[r[ps][key] if _ok(r[ps]) else np.nan for r in rows] for ps in PARAM_SETS]
        finite = [[v for v in vs if np.isfinite(v)] for vs in values]
        ax.boxplot(
            [vs or [np.nan] for vs in finite], positions=[0, 1], widths=0.5, showfliers=False
        )
        for j in range(len(rows)):
            ax.plot([jitter[j], 1 + jitter[j]], [values[0][j], values[1][j]], c="0.8", lw=0.7)
        for i, vs in enumerate(values):
            ax.scatter(i + jitter, vs, s=14, c="C0", zorder=3)
        stars = [nominal[ps][key] for ps in PARAM_SETS if _ok(nominal[ps])]
        top = max([v for vs in finite for v in vs] + stars or [1.0])
        labelled = False
        for i, ps in enumerate(PARAM_SETS):
            if _ok(nominal[ps]):
                ax.scatter(
                    [i], [nominal[ps][key]], marker="*", s=140, c="C1", zorder=4,
                    label=None if labelled else "nominal twin",
                )  # fmt: skip
                labelled = True
            failed = sum(r[ps] is not None and r[ps]["status"] != "ok" for r in rows)
            if failed:
                ax.scatter([i], [top * 1.08], marker="x", s=60, c="C3", zorder=4)
                ax.annotate(
                    f"{failed} failed", (i, top * 1.08), textcoords="offset points",
                    xytext=(8, -4), color="C3",
                )  # fmt: skip
        ax.set_xticks([0, 1], list(PARAM_SETS))
        ax.set_ylim(0.0, top * 1.18)
        ax.set_ylabel(f"{title} tracking error per run [mm]")
        ax.set_title(f"{title} error, {len(rows)} perturbed twins")
        ax.grid(axis="y", alpha=0.3)
    if axes[0].get_legend_handles_labels()[1]:  # none when the nominal twin has not run
        axes[0].legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _ok(row: dict | None) -> bool:
    return row is not None and row["status"] == "ok" and row["mean_mm"] is not None


# -- the command --------------------------------------------------------------------------
def _check_plant_starts(config: RunConfig) -> None:
    """Load and start the plant of ``config`` (an FMU that refuses a start value is bad
    input, found before anything is written), then release it."""
    from twin_cosim.controller.closed_loop import assemble
    from twin_cosim.twin.component import StopSimulation

    loop = assemble(config)
    try:
        loop.execution.initialize()
    except StopSimulation as e:
        raise InputError(f"the plant cannot start: {e}") from None
    finally:
        loop.execution.close()


def nominal_run(
    tuned: TunedFile | None,
    given: dict,
    seed: int,
    mpc_latency: str | float | None = None,
    changed_by: list[str] | None = None,
) -> tuple[RunConfig, str]:
    """The nominal run of a check of ``tuned``'s parameters, and where it comes from:
    the run they were tuned on (their provenance: task, plant, twin, MPC latency) with
    the ``given`` RunConfig fields changed; for a file without provenance (or none), the
    realistic twin with them. A check on another task or twin would say little about
    the parameters. ``mpc_latency`` ("measured" or seconds) replaces the recorded one,
    and is measured where none is recorded; ``changed_by`` names what changed the run
    (the caller's flags, for the text). InputError for a payload (the payload is one of
    the perturbations), FMU start values the plant cannot take, or a tuned FMU that is
    not there."""
    from twin_cosim.controller.closed_loop import resolve_mpc_latency
    from twin_cosim.controller.run_config import realistic_twin
    from twin_cosim.twin.plants import PLANT_NAMES, check_start_values

    given = dict(given)
    if given.pop("payload_mass", 0.0):
        raise InputError(
            "--payload: the payload is one of the perturbations (payload_kg, 0-5 kg; change "
            "it with --ranges); put a payload's centre of mass in the --twin file's [payload]"
        )
    run = tuned.tuned_run() if tuned is not None else None
    changes = list(changed_by or [])
    if run is not None:
        if run.config.payload_mass:
            raise InputError(
                f"params file {str(tuned.path)!r} was tuned with a "
                f"{run.config.payload_mass:g} kg payload (tune --payload), and the payload is "
                "one of the perturbations here (payload_kg, 0-5 kg); check these values with "
                "`twin-cosim run --params FILE --payload KG` on the twins you want instead"
            )
        task = replace(run.config, seed=seed, params=MpcParams()).with_fields(**given)
        if mpc_latency is not None:
            changes.append("--mpc-latency")
        elif not run.latency_recorded:
            changes.append("--mpc-latency measured (not recorded in the provenance)")
        conditions = (
            "the parameters' provenance (task, plant, twin, MPC latency they were tuned with)"
            + (f", changed by {', '.join(changes)}" if changes else "")
        )
    else:
        plant, twin = realistic_twin()  # as deploy's dry run and tune's fidelities
        given.setdefault("plant", plant)
        given.setdefault("twin", twin)
        task = RunConfig(seed=seed).with_fields(**given)
        conditions = "the flags' (the parameter file has no [provenance])"
    if "plant" not in given and task.plant.endswith(".fmu") and not Path(task.plant).is_file():
        raise InputError(
            f"the plant the parameters were tuned on, {task.plant!r} (their provenance), "
            "is not there; give --plant (e.g. fmus/ur10e.fmu)"
        )
    if "start_values" not in given and task.start_values and task.plant in PLANT_NAMES:
        raise InputError(
            f"params file {str(tuned.path)!r} was tuned with FMU start values "
            f"({', '.join(k for k, _ in task.start_values)}) that the {task.plant} plant "
            "cannot take; give an FMU --plant (e.g. fmus/ur10e.fmu)"
        )
    check_start_values(task.plant, task.start_values)  # the plant may be the file's
    if mpc_latency is not None or run is None or not run.latency_recorded:
        # said in the summary: a bad input after it must leave stdout empty
        latency = resolve_mpc_latency(
            task, mpc_latency or "measured", say=None, where="--mpc-latency"
        )
        task = replace(task, mpc_latency=latency)
    return task, conditions


def run_robustness(
    params_file: str | Path | TunedFile,
    task: RunConfig,
    out: str | Path,
    *,
    twins: int = 16,
    seed: int = 0,
    ranges: Ranges = DEFAULT_RANGES,
    workers: int | None = None,
    executor: str = "local",
    overwrite: bool = False,
    progress: bool = True,
    conditions: str | None = None,
) -> dict:
    """The parameters of ``params_file`` (the ``best_params.toml`` a study wrote) and
    the defaults (``MpcParams()``), each on ``task``'s twin (the nominal one) and on
    ``twins`` perturbed twins (``perturbed_twins(task.twin, twins, seed, ranges)``),
    ``task``'s plant and trajectory for all; ``workers`` at a time on ``executor`` (a
    study's: ``tuning.executors``; default every core, local processes). ``conditions``
    says where ``task`` came from (kept in the inputs).

    Every input is checked, the plant started once, before ``out`` is created. ``out``
    is a ``ResultFolder`` (whole or untouched; an earlier robustness check there is
    replaced only with ``overwrite``) holding ``robustness.json`` (what it ran with:
    the params file's path and text, both parameter sets, seed, ranges, the task, the
    factors and twin of every twin, versions), the params file's copy, ``twins/*.toml``,
    ``runs.jsonl`` (each run, appended and fsync'd as it finishes: a process killed
    leaves them in the staging folder), ``summary.json``, ``report.md`` and
    ``robustness.png``. Ctrl-C or SIGTERM stops the runs and writes the folder with the
    runs that finished (``status`` "interrupted", ``exit_code`` 130 / 143). Returns the
    summary (``summarize``'s, with ``status``, ``exit_code``, ``inputs``, ``out``).
    ``params_file`` may be a ``TunedFile`` a caller read already (the CLI: one read)."""
    if not isinstance(params_file, TunedFile):
        check_params_path(params_file)
        if not Path(params_file).is_file():
            raise InputError(
                f"params file {str(params_file)!r} not found; give the best_params.toml a "
                "study wrote (twin-cosim tune: STUDY/best_params.toml)"
            )
    read = TunedFile.of(params_file)
    params_file, tuned, provenance, params_text = read.path, read.params, read.provenance, read.text
    if workers is None:
        workers = os.cpu_count() or 1
    _check_workers(workers)
    parse_executor(executor)
    nominal = nominal_twin(task.twin)
    all_twins = [nominal, *perturbed_twins(task.twin, twins, seed, ranges)]
    sets = {"default": MpcParams(), "tuned": tuned}
    jobs = _jobs(task, all_twins, sets)
    folder = ResultFolder(out, overwrite, marker=MARKER, what="output folder")
    for t in all_twins[:2]:  # the nominal twin, and one with a payload and an armature
        _check_plant_starts(t.run_config(task))
    workers = min(workers, len(jobs))

    inputs = {
        "params_file": str(params_file),
        "seed": seed,
        "n_twins": twins,
        "ranges": ranges.to_dict(),
        "plant": task.plant,
        "task": describe_task(task),
        "mpc_latency": task.mpc_latency,
        "conditions": conditions,
        "workers": workers,
        "executor": executor,
    }
    staging = folder.open()
    try:
        record = {
            **inputs,
            "params_file_text": params_text,
            "params": {ps: p.to_dict() for ps, p in sets.items()},
            "provenance": provenance,
            "run_config": replace(task, params=MpcParams()).to_dict(),
            "sampling": (
                "Latin hypercube (tuning.space.latin_hypercube) over "
                f"{', '.join(FACTORS)}; payload uniform, the scales log-uniform, the delay "
                "a whole number of 2 ms periods, each equally likely"
            ),
            "twins": [
                {"name": t.name, "factors": t.factors, "twin": t.twin.to_dict()} for t in all_twins
            ],
            "versions": versions(),
        }
        (staging / MARKER).write_text(json.dumps(record, indent=2, default=str) + "\n")
        (staging / f"tuned_params{params_file.suffix or '.toml'}").write_text(params_text)
        (staging / "twins").mkdir()
        for t in all_twins:
            (staging / "twins" / f"{t.name}.toml").write_text(t.twin.to_toml(), encoding="utf-8")
    except BaseException:
        folder.discard()  # nothing ran yet: nothing is lost
        raise

    # From here on the staging folder is kept on any failure: runs.jsonl holds what ran.
    records, interrupted = _run_all(jobs, staging / "runs.jsonl", workers, progress, executor)
    return _finish(folder, records, interrupted, all_twins, len(jobs), inputs, record)


def _check_workers(workers: object) -> None:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers must be an integer >= 1, got {workers!r}; e.g. --workers 2")


def _jobs(task: RunConfig, twins: list[PerturbedTwin], sets: dict[str, MpcParams]) -> list[_Job]:
    """Each parameter set on each twin, checked (InputError for the first that is not)."""
    jobs = [_Job(t.name, ps, t.run_config(task, sets[ps])) for t in twins for ps in sets]
    for job in jobs:
        validate(job.config)
    return jobs


def _finish(
    folder: ResultFolder,
    records: list[dict],
    interrupted: BaseException | None,
    twins: list[PerturbedTwin],
    total: int,
    inputs: dict,
    record: dict,
) -> dict:
    """Write the summary, the report and the plot beside the runs; commit the folder. A
    Ctrl-C or SIGTERM while it does is held, then dropped: the folder is whole by then, and
    every run that was to run has (it said only "interrupted", and no folder, before)."""
    staging = folder.staging
    with contextlib.suppress(KeyboardInterrupt), deferred_signals():
        summary = summarize(records, twins, total)
        summary = {
            "status": "interrupted" if interrupted is not None else "complete",
            "exit_code": int(interrupt_code(interrupted) if interrupted else ExitCode.OK),
            "inputs": inputs,
            **summary,
            "versions": record["versions"],
            "out": str(folder.final),
        }
        (staging / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        (staging / "report.md").write_text(report_markdown(summary))
        plot_robustness(summary, staging / "robustness.png")
        folder.commit()
    return summary


# Written by _finish from the runs: a resumed check writes them again.
_DERIVED = ("summary.json", "report.md", "robustness.png")


def resume_robustness(
    out: str | Path,
    *,
    workers: int | None = None,
    executor: str | None = None,
    progress: bool = True,
) -> dict:
    """Go on with the robustness check in ``out`` (a folder ``run_robustness`` wrote,
    interrupted, or the ``OUT.partial-PID`` folder a killed one left): the runs not in
    its ``runs.jsonl`` are run with what it ran with (``robustness.json``), appended
    there, and the folder is written again whole, in place of ``OUT`` (a partial folder
    is removed once it is). A check with every run done runs nothing (its summary is
    returned, with ``resumed`` 0). ``workers``, ``executor``: default the check's own."""
    if executor is not None:
        parse_executor(executor)
    source = _left_by_a_kill(Path(out))
    partial = re.fullmatch(r"(.+)\.partial-(\d+)", source.name)
    final = source.with_name(partial.group(1)) if partial else source
    if partial and _alive(int(partial.group(2))):
        raise InputError(
            f"{str(source)!r} is being written by process {partial.group(2)}; wait for it "
            "to end (or stop it) and resume then"
        )
    record = _read_record(source)
    try:
        task = RunConfig.from_dict(record["run_config"])
        sets = {ps: MpcParams.from_dict(record["params"][ps], ps) for ps in PARAM_SETS}
        twins = [
            PerturbedTwin(t["name"], dict(t["factors"]), TwinConfig.from_dict(t["twin"], t["name"]))
            for t in record["twins"]
        ]
        inputs = {k: record[k] for k in _INPUT_KEYS}
        inputs["workers"] = int(record["workers"])
        inputs["executor"] = executor or str(record.get("executor", "local"))
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise InputError(
            f"{str(source / MARKER)!r} does not read as a robustness check ({one_line(e)}); "
            "run the check again with --overwrite"
        ) from None
    if describe_task(task) != inputs["task"] or len(twins) != int(record["n_twins"]) + 1:
        raise InputError(
            f"{str(source / MARKER)!r} disagrees with itself (its run_config is not the task "
            "it names, or its twins are not n_twins + 1): it was changed; run the check again "
            "with --overwrite"
        )
    jobs = _jobs(task, twins, sets)
    done = _read_runs(source / "runs.jsonl", {(j.twin, j.params): j.key for j in jobs})
    ran = {(r["twin"], r["params"]) for r in done}
    left = [j for j in jobs if (j.twin, j.params) not in ran]
    if workers is not None:
        _check_workers(workers)
        inputs["workers"] = min(workers, max(len(left), 1))
    summary_path = source / "summary.json"
    if not left and not partial and summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        if summary.get("status") == "complete":
            return {**summary, "resumed": 0}
    if left:
        _check_plant_starts(left[0].config)
    folder = ResultFolder(final, overwrite=True, marker=MARKER, what="output folder")
    staging = folder.open()
    try:
        for item in source.iterdir():
            if item.name not in _DERIVED:
                copy = shutil.copytree if item.is_dir() else shutil.copy2
                copy(item, staging / item.name)
        with open(staging / "runs.jsonl", "w") as f:  # what was read: a torn line dropped
            f.writelines(json.dumps(r) + "\n" for r in done)
    except BaseException:
        folder.discard()
        raise
    new, interrupted = _run_all(
        left, staging / "runs.jsonl", inputs["workers"], progress, inputs["executor"]
    )
    summary = _finish(folder, done + new, interrupted, twins, len(jobs), inputs, record)
    if partial:
        shutil.rmtree(source, ignore_errors=True)
    return {**summary, "resumed": len(new)}


def _left_by_a_kill(out: Path) -> Path:
    """``out``, or, where only the ``OUT.partial-PID`` folder a killed check left is
    there, that folder (InputError naming them where several are: which one is meant
    is for the user to say)."""
    if out.exists() or re.fullmatch(r".+\.partial-\d+", out.name):
        return out
    left = sorted(
        p
        for p in out.parent.glob(f"{glob.escape(out.name)}.partial-*")
        if re.fullmatch(r"\d+", p.name.rsplit("-", 1)[1]) and (p / MARKER).is_file()
    )
    if len(left) > 1:
        raise InputError(
            f"{str(out)!r} does not exist, and {len(left)} checks killed while writing it "
            f"left {', '.join(repr(str(p)) for p in left)}; give one of them to --resume"
        )
    return left[0] if left else out


_INPUT_KEYS = ("params_file", "seed", "n_twins", "ranges", "plant", "task", "mpc_latency",
               "conditions", "workers")  # fmt: skip


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read_record(folder: Path) -> dict:
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise InputError(f"{str(folder)!r} {what}; give the --out of an earlier robustness check")
    path = folder / MARKER
    if not path.is_file():
        raise InputError(
            f"{str(folder)!r} holds no robustness check ({MARKER}); give the --out of an "
            "earlier twin-cosim robustness"
        )
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(
            f"{str(path)!r} does not read ({one_line(e)}); run the check again with --overwrite"
        ) from None
    if not isinstance(record, dict):
        raise InputError(
            f"{str(path)!r} is not a robustness check's record (not a mapping); run the check "
            "again with --overwrite"
        )
    return record


def _read_runs(path: Path, keys: dict[tuple[str, str], str]) -> list[dict]:
    """The runs recorded, in order, each checked before anything runs (``keys``: each
    run of the check -> its ``_Job.key``, which its record must carry); a torn last line
    (a kill mid-write) is dropped."""
    if path.is_dir():
        raise InputError(f"{str(path)!r} is a folder, not the check's runs file")
    if not path.is_file():
        return []
    try:
        raw = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{str(path)!r} does not read ({one_line(e)})") from None
    fix = "it was changed: restore it, or run the check again with --overwrite"
    runs, seen = [], set()
    for i, line, torn in jsonl_lines(raw):
        try:
            r = json.loads(line)
            problem = _run_problem(r)
        except json.JSONDecodeError:
            if torn:  # the run was being written
                break
            problem = "does not read as JSON"
        if problem is not None:
            raise InputError(f"{str(path)!r} line {i} {problem}; {fix}")
        key = (r["twin"], r["params"])
        if key not in keys or key in seen:
            what = "recorded twice" if key in seen else "not a run of this check"
            raise InputError(f"{str(path)!r} line {i}: {key[1]} on {key[0]} is {what}; {fix}")
        if r.get("run") != keys[key]:
            raise InputError(
                f"{str(path)!r} line {i}: {key[1]} on {key[0]} is not this check's run (its "
                "task, twin or parameters are another check's: a runs.jsonl copied from "
                f"elsewhere?); {fix}"
            )
        seen.add(key)
        runs.append(r)
    return runs


def _run_problem(r: object) -> str | None:
    """What makes a line of runs.jsonl not a run (None: it is one)."""
    if not isinstance(r, dict):
        return "is not a run (not a JSON object)"
    for k in ("twin", "params", "status"):
        if not isinstance(r.get(k), str):
            return f"has no text {k!r}"
    if r["status"] == "ok":
        for k in ("mean_mm", "max_mm"):
            v = r.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                return f"has a run that ran to its end without a finite {k!r} ({v!r})"
    return None


__all__ = [
    "DEFAULT_RANGES",
    "FACTORS",
    "PARAM_SETS",
    "PerturbedTwin",
    "Ranges",
    "apply_factors",
    "load_ranges",
    "nominal_twin",
    "perturbed_twins",
    "report_markdown",
    "resume_robustness",
    "run_robustness",
    "summarize",
]

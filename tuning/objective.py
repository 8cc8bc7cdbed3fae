"""What a trial evaluates, and the objective J built from it.

A *problem* maps a point of the unit cube and a fidelity name to raw metrics; the study
turns metrics into J relative to the reference trial (the default parameters) at the
same fidelity:

    J = alpha * L / L_ref + (1 - alpha) * S / S_ref        (J = 1 for the defaults)

- L, the accumulated cost. ``cost="tracking"`` (default): the integral of the squared
  tool0 tracking error over the run, |p - p_des|^2 dt [m^2 s]. ``cost="tracking-max"``:
  that and the maximum error, half each (L/L_ref becomes 0.5 ISE/ISE_ref + 0.5
  e_max/e_max_ref): the integral barely weighs the start-up transient, where the maximum
  is. ``cost="mpc"``: the paper's literal L, the sum of the MPC's optimal costs over its
  calls — which scales with the very weights being tuned (all four weights x 0.1 gives L
  x 0.1 with the same motion; bench/README.md), so a tuner can lower it without tracking
  better.
- S, the solve-cost term. ``time_term="iterations"`` (default): the mean number of FDDP
  iterations per MPC call, noise-free and reproducible, but with ``th_stop = 0.1`` it is
  1.003 for the defaults and at least 1 for anything, so (1 - alpha) S / S_ref hardly
  moves and alpha hardly matters. ``time_term="cpu"``: the mean CPU time of a solve on
  its thread, which moves with the problem's cost per iteration and is not stretched by
  another process holding the core as wall time is (its noise: bench/README.md), at the
  price of a study that is not bit-reproducible.
- A trial that diverges, fails or cannot be simulated gets J = FAILED_J (10: ten times
  the defaults) and status "failed"; it never stops the study.

Fidelities (the twin each one simulates, and how much of the task): ``low`` and ``high``
are the same realistic twin (the native FMU with joint friction and a 4 ms delay, or the
twin a user describes with ``twin_fidelities``: the CLI's ``--plant / --twin /
--friction / --delay / --noise``), ``low`` over the first third of the task, ``high``
over all of it: they differ in cost, not in realism. ``ideal`` is the Pinocchio twin
without friction, delay or noise. ``TwinProblem.simulate`` is the one place that runs
given parameters at a fidelity (trials and the report's re-simulations).
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, field, replace

import numpy as np

from twin_cosim.controller.constraints import OutcomeConstraints
from twin_cosim.controller.run_config import realistic_twin
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.tuning.space import ParameterSpace
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import TwinConfig

FAILED_J = 10.0
COSTS = ("tracking", "mpc", "tracking-max")
TIME_TERMS = ("iterations", "cpu")
ROBUST_STATS = ("mean", "worst")
# tune --robust N: every trial is N simulations. --robust 4 took a study of 100 + 80
# trials 25-40 min on one worker (bench/README.md); 100 twins would take it 10-17 h.
MAX_ROBUST = 100


def objective(metrics: dict, reference: dict, alpha: float) -> float:
    if metrics.get("status") != "ok":
        return FAILED_J
    cost = metrics["L"] / reference["L"]
    if "L_max" in metrics:  # cost "tracking-max": the maximum error weighs as much
        cost = 0.5 * cost + 0.5 * metrics["L_max"] / reference["L_max"]
    j = alpha * cost + (1.0 - alpha) * metrics["S"] / reference["S"]
    return float(j) if math.isfinite(j) else FAILED_J


@dataclass(frozen=True)
class Fidelity:
    """A named twin and how much of the task it runs: which plant, with which friction /
    delay / noise blocks, over the first ``task_fraction`` of the task's time."""

    name: str
    plant: str = "pinocchio"
    twin: TwinConfig = field(default_factory=TwinConfig)
    task_fraction: float = 1.0

    def __post_init__(self) -> None:
        if not (0.0 < self.task_fraction <= 1.0):
            raise ValueError(f"fidelity {self.name!r}: task_fraction must be in (0, 1]")

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "plant": self.plant,
            "twin": self.twin.to_dict(),
            "task_fraction": self.task_fraction,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Fidelity:
        return cls(
            d["name"], d["plant"], TwinConfig.from_dict(d.get("twin", {})),
            float(d.get("task_fraction", 1.0)),
        )  # fmt: skip


# The cheap fidelity runs the first third of the task (the start-up transient included).
LOW_TASK_FRACTION = 1.0 / 3.0
# low and high: the same realistic twin (the native FMU with joint friction, UR-
# compensated, and a 4 ms actuation delay: what the MPC's model does not know); low runs
# the first third of the task, high all of it. ideal: the Pinocchio twin without any of
# it, the whole task (``--fidelity ideal``: studies of the controller itself; its optimum,
# the stiffest MPC, diverges on the realistic twin, bench/README.md).
_PLANT, _TWIN = realistic_twin()
FIDELITIES: dict[str, Fidelity] = {
    "low": Fidelity("low", _PLANT, _TWIN, LOW_TASK_FRACTION),
    "high": Fidelity("high", _PLANT, _TWIN),
    "ideal": Fidelity("ideal", "pinocchio"),
}
DEFAULT_FIDELITIES = tuple(FIDELITIES.values())


def twin_fidelities(plant: str, twin: TwinConfig) -> tuple[Fidelity, ...]:
    """low and high on the one twin the user described; ideal stays ideal."""
    return tuple(
        Fidelity(f.name, plant, twin, f.task_fraction) if f.name != "ideal" else f
        for f in FIDELITIES.values()
    )


@dataclass(frozen=True)
class TwinProblem:
    """Closed-loop runs of the twin on one task."""

    task: object  # controller.closed_loop.RunConfig: trajectory, duration, MPC rate, ...
    space: ParameterSpace = field(default_factory=ParameterSpace)
    fidelities: tuple[Fidelity, ...] = DEFAULT_FIDELITIES
    cost: str = "tracking"
    mpc_threads: int = 1
    time_term: str = "iterations"
    # tune --robust N: every trial runs on N perturbed twins around the fidelity's twin
    # (``tuning.robustness.perturbed_twins``, drawn once from ``robust_seed``), and its
    # metrics are their mean (``robust_stat="mean"``) or their worst; one divergence
    # fails the trial. 0: the fidelity's twin alone.
    robust: int = 0
    robust_seed: int = 0
    robust_stat: str = "mean"
    # What a trial must keep within to count (controller.constraints): deploy's watchdogs and
    # the tool's turn; the study models them and reports the best trial within them.
    # None: the unconstrained objective (the paper's method).
    constraints: OutcomeConstraints | None = field(default_factory=OutcomeConstraints)
    # The twin's uncertainty as environmental inputs (tuning.environment): a trial's x is
    # followed by w, the unit coordinates of the twin it runs on (payload, friction,
    # delay, armature around the fidelity's twin). None: every trial on the nominal twin.
    uncertainty: object = None  # tuning.environment.TwinUncertainty

    @property
    def env_dim(self) -> int:
        return 0 if self.uncertainty is None else self.uncertainty.dim

    @property
    def constrained(self) -> bool:
        return self.constraints is not None

    def __post_init__(self) -> None:
        """The number of perturbed twins, checked when the problem is made (before a
        latency is measured or a folder written: 1e9 twins ran out of memory drawing
        them)."""
        n = self.robust
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= MAX_ROBUST:
            raise InputError(
                f"--robust must be an integer in [0, {MAX_ROBUST}] perturbed twins, got {n!r}: "
                f"each trial runs on every one of them (at {MAX_ROBUST}, a default study's "
                f"187 trials are {187 * MAX_ROBUST} simulations, 10-17 h on one worker); "
                "e.g. --robust 4"
            )

    def given(self, fields: dict) -> TwinProblem:
        """This problem with RunConfig fields given: those of the task replace the
        task's; ``plant`` and ``twin`` describe the twin of the low and high fidelities
        (the realistic twin's where one of them is not given; ideal stays ideal)."""
        task = {k: v for k, v in fields.items() if k not in ("plant", "twin")}
        changes: dict = {"task": self.task.with_fields(**task)}
        if "plant" in fields or "twin" in fields:
            plant, twin = realistic_twin()
            changes["fidelities"] = twin_fidelities(
                fields.get("plant", plant), fields.get("twin", twin)
            )
        return replace(self, **changes)

    @property
    def dim(self) -> int:
        return self.space.dim

    def reference_x(self) -> np.ndarray:
        return self.space.to_unit(self.task.params.theta())

    def fidelity(self, name: str) -> Fidelity:
        for f in self.fidelities:
            if f.name == name:
                return f
        raise ValueError(f"unknown fidelity {name!r}")

    def check(self, names: tuple[str, ...] | None = None) -> None:
        """Every input a study at these fidelities (default: all) needs, before anything
        is written: InputError, one line."""
        from twin_cosim.controller.closed_loop import validate
        from twin_cosim.twin.plants.factory import check_plant_model

        for f in self.fidelities:
            if names is not None and f.name not in names:
                continue
            config = self.config(self.task.params, f.name)
            try:
                validate(config)
                check_plant_model(f.plant, config.robot_description().build())
            except ValueError as e:
                raise InputError(f"fidelity {f.name!r}: {e}") from None
        if self.cost not in COSTS:
            raise InputError(f"unknown cost {self.cost!r}; choose one of {', '.join(COSTS)}")
        if self.robust:
            if self.robust_stat not in ROBUST_STATS:
                raise InputError(
                    f"unknown robust statistic {self.robust_stat!r}; choose one of "
                    f"{', '.join(ROBUST_STATS)}"
                )
            if self.task.payload_mass:
                raise InputError(
                    "--robust draws the payload (0-5 kg) for each twin; leave --payload out"
                )
            for f in self.fidelities:  # InputError for what cannot be drawn
                if names is None or f.name in names:
                    self._check_robust_draw(f)
        if self.uncertainty is not None:
            if self.robust:
                raise InputError("--robust and --uncertainty are two ways of one thing; give one")
            if self.task.payload_mass:
                raise InputError(
                    "--uncertainty draws the payload for each trial; leave --payload out"
                )
            for f in self.fidelities:
                if (names is None or f.name in names) and f.twin.friction is None:
                    raise InputError(
                        f"--uncertainty scales the friction of the {f.name}-fidelity twin, "
                        "and that twin has none; tune on the realistic twin, or drop it"
                    )
        if self.time_term not in TIME_TERMS:
            raise InputError(
                f"unknown time term {self.time_term!r}; choose one of {', '.join(TIME_TERMS)}"
            )
        if not self.space.contains(self.task.params.theta()):
            raise InputError("the default parameters lie outside the bounds; widen them")

    def _check_robust_draw(self, f: Fidelity) -> None:
        """--robust's twins can be drawn around ``f``'s twin; else InputError naming what
        tune can change (it has no --ranges: the default box is drawn)."""
        from twin_cosim.tuning.robustness import perturbed_twins
        from twin_cosim.tuning.space import check_seed

        check_seed(self.robust_seed, "--seed")
        if f.twin.friction is None:
            fix = (
                "tune on the realistic twin (--fidelity high or low-high)"
                if f.name == "ideal"
                else "give a twin with friction (--friction, or a --twin file with a "
                "[friction] table)"
            )
            raise InputError(
                f"--robust scales the friction of the {f.name}-fidelity twin by x0.5-x2, "
                f"and that twin has none; {fix}, or drop --robust"
            )
        try:
            perturbed_twins(f.twin, self.robust, self.robust_seed)
        except InputError as e:  # the armature's bound: robustness's --ranges fix is not tune's
            what = str(e).split(";")[0]
            raise InputError(
                f"--robust, {f.name}-fidelity twin: {what}; give a --twin file with a "
                "smaller [armature], or drop --robust"
            ) from None

    def config(self, params, fidelity: str, full_task: bool = False):
        """The RunConfig of these parameters at this fidelity (``full_task``: its twin
        over the whole task, whatever part of it the fidelity runs)."""
        f = self.fidelity(fidelity)
        stop = self.task.end_time
        part = f.task_fraction < 1.0 and not full_task
        return replace(
            self.task,
            params=params,
            plant=f.plant,
            twin=f.twin,
            stop_time=stop * f.task_fraction if part else self.task.stop_time,
            mpc=replace(self.task.mpc, nthreads=self.mpc_threads),
        )

    def simulate(self, params, fidelity: str, full_task: bool = False):
        """Run these parameters (MpcParams) at this fidelity: a RunResult."""
        from twin_cosim.controller.closed_loop import simulate

        config = self.config(params, fidelity, full_task)
        return simulate(config, out_dir=None, progress=False)

    def evaluate(self, x: np.ndarray, fidelity: str) -> dict:
        """A trial's metrics: x the unit-cube parameters, followed by w (the twin's
        factors, ``env_dim`` of them) in a study of the twin's uncertainty."""
        if self.robust:
            return self._evaluate_robust(x, fidelity)
        if len(x) > self.dim:
            return self._evaluate_on(x[: self.dim], x[self.dim :], fidelity)
        return self._metrics(self.simulate(self.space.params(x), fidelity).summary)

    def _evaluate_on(self, x: np.ndarray, w: np.ndarray, fidelity: str) -> dict:
        from twin_cosim.controller.closed_loop import simulate

        if self.uncertainty is None or len(w) != self.env_dim:
            raise ValueError(f"{len(w)} environmental inputs for a problem with {self.env_dim}")
        config = self.config(self.space.params(x), fidelity)
        twin = self.uncertainty.twin(self.fidelity(fidelity).twin, w)
        metrics = self._metrics(simulate(replace(config, twin=twin), None, progress=False).summary)
        metrics["factors"] = self.uncertainty.factors(w)
        return metrics

    def _evaluate_robust(self, x: np.ndarray, fidelity: str) -> dict:
        from twin_cosim.controller.closed_loop import simulate
        from twin_cosim.tuning.robustness import perturbed_twins

        config = self.config(self.space.params(x), fidelity)
        twins = perturbed_twins(self.fidelity(fidelity).twin, self.robust, self.robust_seed)
        runs = []
        for t in twins:
            result = simulate(t.run_config(config), out_dir=None, progress=False)
            runs.append(self._metrics(result.summary))
            if runs[-1]["status"] != "ok":
                failed = dict(runs[-1])
                failed["reason"] = f"on perturbed twin {t.name} {t.factors}: {failed['reason']}"
                return failed  # one plausible robot on which it diverges is enough
        pick = np.mean if self.robust_stat == "mean" else np.max
        out = dict(runs[0])
        for key, value in runs[0].items():
            if isinstance(value, float) and key not in ("simulated_time",):
                out[key] = float(pick([r[key] for r in runs]))
        out["error_max_mm"] = float(np.max([r["error_max_mm"] for r in runs]))
        if self.constraints is not None:  # a constraint holds on every twin or not at all
            values = [r["constraints"] for r in runs]
            out["constraints"] = (
                None
                if any(v is None for v in values)
                else {k: max(v[k] for v in values) for k in values[0]}
            )
        out["robust_error_mean_mm"] = [r["error_mean_mm"] for r in runs]
        return out

    def _metrics(self, s: dict) -> dict:
        ise = s["tracking_ise"] if s["tracking_ise"] is not None else math.inf
        cpu = s["mpc"].get("solve_cpu_ms_mean")
        metrics = {
            "status": "ok" if s["status"] == "ok" else "failed",
            "outcome": s["status"],
            "reason": s["reason"],
            "L": s["cost_L"] if self.cost == "mpc" else ise,
            "S": cpu if self.time_term == "cpu" else s["mpc"]["iterations_mean"],
            "solve_cpu_ms": cpu,
            "ise": ise,
            "cost_mpc": s["cost_L"],
            "error_mean_mm": s["tracking_error_mm"]["mean"],
            "error_std_mm": s["tracking_error_mm"]["std"],
            "error_max_mm": s["tracking_error_mm"]["max"],
            "solve_median_ms": s["mpc"]["solve_time_ms"]["median"],
            "iterations": s["mpc"]["iterations_mean"],
            "simulated_time": s["simulated_time"],
            "saturated_fraction": s["saturated_fraction"],
            "margins": s["margins"],
            # what deploy's default watchdogs would say of this run (> 0: a stop)
            "watchdog_excess": Watchdogs().excess(s["margins"], s["tracking_error_mm"]["max"]),
        }
        if self.constraints is not None:
            turn = math.radians(abs(self.task.task.tilt_deg))  # the task's own turn
            metrics["constraints"] = self.constraints.values(
                s["margins"], s["tracking_error_mm"]["max"], turn
            )
        if self.cost == "tracking-max":
            metrics["L_max"] = s["tracking_error_mm"]["max"]
        return metrics

    def describe(self) -> dict:
        """What study.json records: the task (its plant and twin are the fidelities'),
        the bounds, the twin of every fidelity, the cost."""
        return {
            "kind": "twin",
            "task": {
                k: v for k, v in self.task.to_dict().items() if k not in ("params", "plant", "twin")
            },
            "space": self.space.to_dict(),
            "fidelities": [f.to_dict() for f in self.fidelities],
            "cost": self.cost,
            "time_term": self.time_term,
            "robust": {"twins": self.robust, "seed": self.robust_seed, "stat": self.robust_stat},
            "constraints": None if self.constraints is None else self.constraints.to_dict(),
            "uncertainty": None if self.uncertainty is None else self.uncertainty.to_dict(),
        }


@dataclass(frozen=True)
class SyntheticProblem:
    """A cheap stand-in with few active dimensions, for tests and for trying the tuner:
    L = 1 + 20 ((x_a - 0.2)^2 + (x_b - 0.7)^2) over the 12-D unit cube, where only
    ``active`` = (a, b) matter; x_0 > ``fail_above`` "diverges". The "high" fidelity is shifted
    by ``high_shift`` along both active axes. With ``min_x_a`` a trial holds its one
    constraint where x_a >= min_x_a (value min_x_a - x_a). With ``uncertainty`` (a
    ``RiskSet``) x is followed by one environmental input w in [0, 1] (nominal 0.5),
    and L gains 40 w^2 (1 - x_a)^2: the nominal optimum is at x_a = 0.47, the CVaR-0.75
    one at x_a = 0.69. Each call sleeps ``delay`` seconds."""

    active: tuple[int, int] = (4, 8)
    high_shift: float = 0.05
    delay: float = 0.0
    fail_above: float = 0.97
    dim: int = 12
    min_x_a: float | None = None
    uncertainty: object = None  # tuning.environment.RiskSet

    @property
    def constrained(self) -> bool:
        return self.min_x_a is not None

    @property
    def env_dim(self) -> int:
        return 0 if self.uncertainty is None else self.uncertainty.dim

    def reference_x(self) -> np.ndarray:
        return np.full(self.dim, 0.5)

    def evaluate(self, x: np.ndarray, fidelity: str) -> dict:
        if self.delay:
            time.sleep(self.delay)
        x = np.asarray(x, dtype=float)
        if x[0] > self.fail_above:
            reason = f"x_0 beyond {self.fail_above} (synthetic)"
            return {"status": "failed", "outcome": "diverged", "reason": reason}
        a, b = self.active
        shift = self.high_shift if fidelity == "high" else 0.0
        L = 1.0 + 20.0 * ((x[a] - 0.2 - shift) ** 2 + (x[b] - 0.7 - shift) ** 2)
        if self.uncertainty is not None:
            w = float(x[self.dim]) if len(x) > self.dim else 0.5
            L += 40.0 * w**2 * (1.0 - x[a]) ** 2
        out = {"status": "ok", "outcome": "ok", "reason": None, "L": float(L), "S": 1.0}
        if self.min_x_a is not None:
            out["constraints"] = {"min_x_a": float(self.min_x_a - x[a])}
        return out

    def check(self, names: tuple[str, ...] | None = None) -> None:
        """Nothing to check: every field has a safe meaning."""

    def describe(self) -> dict:
        return {
            "kind": "synthetic",
            "active": list(self.active),
            "high_shift": self.high_shift,
            "delay": self.delay,
            "fail_above": self.fail_above,
            "min_x_a": self.min_x_a,
            "uncertainty": None if self.uncertainty is None else self.uncertainty.to_dict(),
        }


def problem_from_description(desc: dict) -> TwinProblem | SyntheticProblem:
    """The problem a study.json describes (what ``describe()`` wrote)."""
    from twin_cosim.controller.closed_loop import RunConfig
    from twin_cosim.tuning.environment import RiskSet, TwinUncertainty

    if desc["kind"] == "synthetic":
        return SyntheticProblem(
            active=tuple(desc["active"]),
            high_shift=desc["high_shift"],
            delay=desc["delay"],
            fail_above=desc["fail_above"],
            min_x_a=desc.get("min_x_a"),
            uncertainty=None if desc.get("uncertainty") is None else RiskSet(**desc["uncertainty"]),
        )
    task = {k: v for k, v in desc["task"].items() if k not in ("plant", "twin")}  # older files
    c, u = desc.get("constraints"), desc.get("uncertainty")
    return TwinProblem(
        task=RunConfig.from_dict(task),
        space=ParameterSpace.from_dict(desc["space"]),
        fidelities=tuple(Fidelity.from_dict(f) for f in desc["fidelities"]),
        cost=desc["cost"],
        time_term=desc.get("time_term", "iterations"),  # older studies: iterations
        robust=desc.get("robust", {}).get("twins", 0),
        robust_seed=desc.get("robust", {}).get("seed", 0),
        robust_stat=desc.get("robust", {}).get("stat", "mean"),
        # older studies: unconstrained
        constraints=None if c is None else OutcomeConstraints.from_dict(c),
        uncertainty=None if u is None else TwinUncertainty.from_dict(u),
    )


def run_trial(problem, x: list[float], fidelity: str) -> dict:
    """What a worker runs: never raises, reports its own wall time."""
    t0 = time.perf_counter()
    try:
        metrics = problem.evaluate(np.asarray(x), fidelity)
    except Exception as e:
        metrics = {
            "status": "failed",
            "outcome": "error",
            "reason": f"{type(e).__name__}: {e}".splitlines()[0],
            "traceback": traceback.format_exc(limit=5),
        }
    metrics["wall"] = time.perf_counter() - t0
    return metrics

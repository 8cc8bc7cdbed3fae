"""A tuning study: initial design + surrogate + acquisition + fidelity policy + executor
+ store, composed.

Order of trials: the reference (the default parameters) at the first fidelity, n0
Latin-hypercube points (scipy.stats.qmc, from the seed only: every method gets the same
design), then BO trials, each proposed with the running trials pending. With
``propose_ahead`` (the default) the next proposal, fit included, is made while every
worker is busy and handed to the first worker that frees up: fits and proposals leave the
critical path, at the price of treating the trial that just finished as pending. The
surrogate models y = -log J (standardised); with two fidelities it gets a 13th input, the
fidelity indicator, and proposals hold it at the current fidelity.

Fidelities (``tuning.objective``): ``low`` and ``high`` are the same realistic twin,
``low`` over the first third of the task (a third of the cost, its J rank-correlated with
``high``'s: bench/README.md), ``high`` over all of it; ``ideal`` is the twin without
friction, delay or noise, for studies of the controller itself.
Fidelity rule (``low-high``, a documented rule rather than a cost-aware acquisition):
the design and BO run at ``low`` until ``promote_after`` BO trials in a row bring no
improvement there, or until BO has used its share of the budget (1 - ``high_share``);
then the reference and the ``promote_top`` best low-fidelity points are evaluated at
``high``, and BO continues there with the rest, its GP given every trial with the
fidelity as a 13th input. Early stop: ``patience`` BO trials in a row without
improvement at the current fidelity. The reported best is the best trial at the highest
fidelity the study used (with ``low`` only, a result on part of the task, said so).

A reference trial that fails (the default parameters diverge, or the twin errors, at a
fidelity) ends the study with ``ReferenceFailed``: J has no reference there. The trial
is stored with the ones before it; the CLI exits 3 (diverged) or 4 (a component failed).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields

import numpy as np

from twin_cosim.controller.constraints import CLIP, OutcomeConstraints
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.tuning.executors import parse_executor
from twin_cosim.tuning.objective import FAILED_J, objective, run_trial
from twin_cosim.tuning.proposers import CONSTRAINED_METHODS, METHODS, make_proposer
from twin_cosim.tuning.runtime import torch_threads
from twin_cosim.tuning.space import MAX_SEED, SEED_RANGE, latin_hypercube
from twin_cosim.tuning.store import StudyStore
from twin_cosim.tuning.surrogates import AUTO_REFIT
from twin_cosim.twin.component import StopSimulation
from twin_cosim.twin.outcome import ExitCode, InputError, Terminated, raise_if_interrupted

FIDELITY_POLICIES = {
    "low": ("low",),
    "high": ("high",),
    "low-high": ("low", "high"),
    "ideal": ("ideal",),
}
IMPROVEMENT = 1e-3  # relative decrease of the best J that counts as an improvement

MINIMA = {"iterations": 0, "seed": 0, "n_init": 2}  # the other integers: >= 1
# Upper ends, checked before anything is written: a seed beyond what the generators
# take failed at the first fit, leaving a study that could not go on; a design of 1e9
# points (96 GB) ran out of memory after the folder was created. 100 000 points is far
# beyond what a GP can be fitted on (its cost grows as n^3).
MAXIMA = {"seed": MAX_SEED, "n_init": 100_000}


# A constrained study models a constraint once a trial's value came above this (log of
# quantity over bound: within a factor e of it).
NEAR = -1.0
# The recommendation of a study of the uncertainty is re-run on this many twins of the
# risk set, where the GPs expect it to do worst; of the trials with the best posterior
# risk, this many are tried (3 tries gave no parameters on seed 1: bench/README.md).
CHECKED_TWINS = 3
CHECKED_CANDIDATES = 8


def torch_cat(columns: list) -> object:
    import torch

    return torch.cat(columns, dim=-1)


def standardised(values: list[float]):
    """(z (n, 1) tensor, mean, std): values less their mean over their standard
    deviation (1 where they are all one value)."""
    import torch

    y = torch.tensor(values, dtype=torch.double).unsqueeze(-1)
    std = float(y.std()) if len(y) > 1 and float(y.std()) > 0 else 1.0
    mean = float(y.mean())
    return (y - mean) / std, mean, std


class ReferenceFailed(StopSimulation):
    """The default parameters failed at a fidelity: the study cannot go on."""

    def __init__(self, trial: dict, folder: object) -> None:
        outcome = trial["metrics"].get("outcome", "error")
        super().__init__(
            f"the reference trial (default parameters) failed at fidelity "
            f"{trial['fidelity']!r}: {trial['metrics'].get('reason')}; J has no reference "
            f"there. The trials so far are kept in {str(folder)!r}",
            0,
            code="diverged" if outcome == "diverged" else "error",
        )
        self.trial = trial


def _bad(name: str, text: str, value: object, also: tuple[str, ...] = ()) -> InputError:
    """The error of one setting; ``setting`` names it (resume tells the study's own bad
    value from one given now), ``also`` the other settings the text names."""
    e = InputError(f"{name} must be {text}, got {value!r}", names=(name, *also))
    e.setting = name
    return e


@dataclass(frozen=True)
class StudySettings:
    # BoTorch's standard GP with dimension-scaled priors: on the twin as good as MAP-SAAS
    # on seeds 0-4 at 100 + 80, and on 12-D synthetic functions better than Ax's default
    # strategy where MAP-SAAS was not (bench/README.md, "The tuner apart from the twin").
    method: str = "gp"
    n_init: int = 100
    # 80 BO trials (40 at most at low, then at high): on seeds 0-4 as good as the
    # paper's 200 (worst seed 74% against 72%, median 80% both; bench/README.md) at a
    # third of the time. --preset paper keeps 200.
    iterations: int = 80
    patience: int = 100
    alpha: float = 0.8
    seed: int = 0
    fidelity: str = "low-high"
    promote_after: int = 20
    promote_top: int = 5
    high_share: float = 0.5
    nuts_warmup: int = 256
    nuts_samples: int = 128
    nuts_thinning: int = 16
    # "auto": hyperparameters inferred on every fit below 100 points, on every 10th from
    # there, held (the GP conditioned on the new data) in between: at 200-300 points a
    # MAP-SAAS fit takes 4 s, longer than the 2.5 s between two trials' ends with two
    # workers, while a conditioned fit takes 5 ms (bench/README.md, "Where a study's time
    # goes"); below 100 points a fit is sub-second and held hyperparameters cost progress
    # (tuning.surrogates.full_fit_due). An integer k: every k-th fit, at any size.
    refit_every: int | str = AUTO_REFIT
    # Prepare the next BO proposal while every worker is busy, so that a worker that
    # frees up starts at once (the proposal then misses the trial that just finished,
    # which it held as pending). False: propose when a worker is free, from every result.
    propose_ahead: bool = True
    workers: int = 2
    executor: str = "local"

    def __post_init__(self) -> None:
        """InputError (a ValueError) naming the setting (``names``: the CLI says its flag)."""
        if self.method not in METHODS:
            raise _bad("method", f"one of {', '.join(METHODS)}", self.method)
        if self.fidelity not in FIDELITY_POLICIES:
            raise _bad("fidelity", f"one of {', '.join(FIDELITY_POLICIES)}", self.fidelity)
        if self.method == "ax-saasbo" and len(FIDELITY_POLICIES[self.fidelity]) > 1:
            raise _bad(
                "fidelity", "high, low or ideal with method ax-saasbo (Ax models one)",
                self.fidelity, also=("method",),
            )  # fmt: skip
        r = self.refit_every
        if r != AUTO_REFIT and (not isinstance(r, int) or isinstance(r, bool) or r < 1):
            raise _bad("refit_every", f"{AUTO_REFIT!r} or an integer >= 1", r)
        if not isinstance(self.propose_ahead, bool):
            raise _bad("propose_ahead", "on or off", self.propose_ahead)
        for name in (f.name for f in fields(self)):
            v = getattr(self, name)
            low, high = MINIMA.get(name, 1), MAXIMA.get(name)
            if type(getattr(StudySettings, name)) is int and (
                not isinstance(v, int) or isinstance(v, bool) or v < low
                or (high is not None and v > high)
            ):  # fmt: skip
                if name == "seed":
                    e = _bad(name, SEED_RANGE, v)
                    e.args = (f"{e}; e.g. seed 0",)
                    raise e
                bound = f"an integer in [{low}, {high}]" if high else f"an integer >= {low}"
                raise _bad(name, bound, v)
        if not (isinstance(self.alpha, (int, float)) and 0.0 <= self.alpha <= 1.0):
            raise _bad("alpha", "in [0, 1]", self.alpha)
        if not (isinstance(self.high_share, (int, float)) and 0.0 < self.high_share < 1.0):
            raise _bad("high_share", "in (0, 1)", self.high_share)
        parse_executor(self.executor)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def preset(cls, name: str, **given: object) -> StudySettings:
        """A preset's settings (``PRESETS``) with ``given`` beside them; InputError for a
        given value that contradicts the preset. The preset's problem fields (the
        paper's literal L): ``PRESETS[name].problem``."""
        return cls(**preset_settings(name, given)[0])


@dataclass(frozen=True)
class Preset:
    """Settings named as one: StudySettings fields, and the problem's (TwinProblem's)
    fields it needs beside them."""

    settings: dict
    problem: dict


# --preset paper: the paper's own settings (SAASBO by NUTS with 1024 warm-up steps, 1024
# samples, thinning 16; the literal L, the sum of the MPC's costs; the ideal twin; one
# worker, 100 LHS + 200 BO trials). Reproduces the paper's method, not its numbers.
# Settings that act only with one value of another setting: field -> (setting, values).
APPLIES_ONLY_WITH = {
    "nuts_warmup": ("method", ("saasbo", "ax-saasbo")),
    "nuts_samples": ("method", ("saasbo", "ax-saasbo")),
    "nuts_thinning": ("method", ("saasbo", "ax-saasbo")),
    "promote_after": ("fidelity", ("low-high",)),
    "promote_top": ("fidelity", ("low-high",)),
    "high_share": ("fidelity", ("low-high",)),
}


def check_applicable(given: dict, settings: dict) -> None:
    """InputError for a setting the user gave that cannot act in ``settings`` (NUTS's
    settings without NUTS, the promotion's without two fidelities): never ignored."""
    for name, (other, values) in APPLIES_ONLY_WITH.items():
        if name in given and settings[other] not in values:
            raise InputError(
                f"{name} acts only with {other} {' or '.join(values)} "
                f"(this study: {settings[other]}); drop it",
                names=(name, other),
            )


PRESETS = {
    "paper": Preset(
        settings={
            "method": "saasbo", "nuts_warmup": 1024, "nuts_samples": 1024,
            "nuts_thinning": 16, "fidelity": "ideal", "workers": 1,
            "n_init": 100, "iterations": 200,
        },
        problem={"cost": "mpc"},
    ),
}  # fmt: skip


def preset_settings(name: str, settings: dict, problem: dict | None = None) -> tuple[dict, dict]:
    """(settings, problem fields): ``settings`` (StudySettings fields) and ``problem``
    (TwinProblem fields, e.g. ``cost``) as given, with the preset's values added. A given
    value other than the preset's is refused in one line naming both (a preset is the
    whole of its settings: ``--init 3`` is not the paper's 100 + 200)."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    p = PRESETS[name]
    problem = dict(problem or {})
    for given, wanted in ((settings, p.settings), (problem, p.problem)):
        for key, value in wanted.items():
            have = given.get(key)
            if have is not None and have != value:
                raise InputError(
                    f"{key} {have} contradicts preset {name} ({key} {value}); drop one",
                    names=(key, "preset"),
                )
    return {**settings, **p.settings}, {**problem, **p.problem}


def check_constrainable(settings: StudySettings, problem) -> None:
    """InputError for a constrained problem and a method that models no constraints."""
    if getattr(problem, "uncertainty", None) is not None and settings.method not in (
        CONSTRAINED_METHODS
    ):
        raise InputError(
            f"method {settings.method} models no environmental inputs; tune the twin's "
            f"uncertainty with method {' or '.join(CONSTRAINED_METHODS)}",
            names=("method", "uncertainty"),
        )
    if getattr(problem, "constrained", False) and settings.method not in CONSTRAINED_METHODS:
        raise InputError(
            f"method {settings.method} models no outcome constraints (the paper's "
            f"unconstrained objective); give a problem without constraints, or method "
            f"{' or '.join(CONSTRAINED_METHODS)}",
            names=("method", "constraints"),
        )


class Study:
    def __init__(self, settings: StudySettings, problem, store: StudyStore, executor) -> None:
        self.s = settings
        self.problem = problem
        self.store = store
        self.executor = executor
        self.fidelities = FIDELITY_POLICIES[settings.fidelity]
        check_constrainable(settings, problem)
        # trials must hold the problem's outcome constraints to count (controller.constraints)
        self.constrained = bool(getattr(problem, "constrained", False))
        self.design = latin_hypercube(settings.n_init, problem.dim, settings.seed)
        # a study of the twin's uncertainty (tuning.environment): each trial's twin, w
        self.env = getattr(problem, "uncertainty", None)
        self.proposer = make_proposer(
            settings.method,
            settings.nuts_warmup,
            settings.nuts_samples,
            settings.nuts_thinning,
            settings.refit_every,
        )
        self.trials: list[dict] = store.trials()
        self.running: dict[object, dict] = {}
        self.fit_seconds: list[tuple[int, float, bool]] = []
        self.timing: dict[str, float] | None = None
        # A proposal prepared while every worker was busy: (fidelity, x).
        self._ahead: tuple[str, np.ndarray] | None = None
        # Proposals made while a worker waited / while every worker was busy.
        self.proposals = {"critical": 0, "ahead": 0}
        self._progress = False  # run's: a status line for the re-runs after the trials

    # -- state derived from the stored trials -------------------------------------------
    def _done(self, key: str) -> bool:
        return any(t["key"] == key for t in self.trials) or any(
            t["key"] == key for t in self.running.values()
        )

    def current_fidelity(self) -> str:
        if len(self.fidelities) == 2 and any(
            t["fidelity"] == "high" for t in self.trials + list(self.running.values())
        ):
            return "high"
        return self.fidelities[0]

    def reference(self, fidelity: str) -> dict | None:
        """The reference trial at this fidelity; ReferenceFailed if it failed."""
        for t in self.trials:
            if t["key"] == f"reference:{fidelity}":
                if t["status"] != "ok":
                    raise ReferenceFailed(t, self.store.folder)
                return t
        return None

    def _bo(self, fidelity: str | None = None) -> list[dict]:
        return [
            t
            for t in self.trials
            if t["kind"] == "bo" and (fidelity is None or t["fidelity"] == fidelity)
        ]

    def feasible(self, trial: dict) -> bool:
        """Whether a trial counts: it ran to its end and, in a constrained study, held
        every constraint."""
        if trial["status"] != "ok":
            return False
        return not self.constrained or OutcomeConstraints.holds(trial["metrics"].get("constraints"))

    def best(self, fidelity: str | None = None) -> dict | None:
        """The feasible trial of least J at this fidelity (default: the current one)."""
        f = fidelity or self.current_fidelity()
        ok = [t for t in self.trials if t["fidelity"] == f and self.feasible(t)]
        return min(ok, key=lambda t: t["J"]) if ok else None

    def deployable(self, fidelity: str) -> dict | None:
        """The trials at ``fidelity`` within every bound of deploy's default watchdogs
        (``watchdog_excess`` all <= 0), and the best of them: what of the study a robot
        would accept (the best by J may not be; its gains are still the ones written).
        None for a problem whose trials are not runs of the twin (synthetic)."""
        if not any("watchdog_excess" in t["metrics"] for t in self.trials):
            return None
        ok = [
            t
            for t in self.trials
            if t["fidelity"] == fidelity
            and t["status"] == "ok"
            and (e := t["metrics"].get("watchdog_excess")) is not None
            and not Watchdogs.bounds_past(e)
        ]
        best = min(ok, key=lambda t: t["J"]) if ok else None
        return {
            "trials": len(ok),
            "best": None if best is None else {k: best[k] for k in ("index", "J", "x")},
        }

    def stall(self, fidelity: str) -> int:
        """BO trials at this fidelity since the best J last improved."""
        best = math.inf
        since = 0
        for t in [t for t in self.trials if t["fidelity"] == fidelity]:
            if self.feasible(t) and t["J"] < best * (1.0 - IMPROVEMENT):
                best = t["J"]
                since = 0
            elif t["kind"] == "bo":
                since += 1
        return since

    # -- what to run next ---------------------------------------------------------------
    def next_task(self) -> dict | None:
        """The task for a free worker, or None (wait for the running ones, or done)."""
        task = self._plan()
        if task is not None and task["x"] is None:
            x = [float(v) for v in self._take_ahead(task["fidelity"])]
            task["x"] = x[: self.problem.dim]
            if self.env is not None:  # the proposal's twin: where x may do worst
                task["w"] = x[self.problem.dim :]
        return task

    def _plan(self) -> dict | None:
        """What a free worker would run now; a BO task's ``x`` is None (not proposed)."""
        f = self.current_fidelity()
        ref_key = f"reference:{f}"
        if self.reference(f) is None:
            if self._done(ref_key):
                return None
            return self._task("reference", ref_key, self.problem.reference_x(), f)
        if f == self.fidelities[0]:
            for i, x in enumerate(self.design):
                if not self._done(f"design:{i}"):
                    return self._task("design", f"design:{i}", x, f)
        else:
            for t in self._promotion_sources():
                key = f"promote:{t['key']}"
                if not self._done(key):
                    return self._task("promote", key, np.array(t["x"]), f, t.get("w"))
        if any(t["kind"] in ("design", "promote", "reference") for t in self.running.values()):
            return None  # the surrogate waits for the whole design
        n_bo = len(self._bo()) + sum(t["kind"] == "bo" for t in self.running.values())
        budget_left = n_bo < self.s.iterations and not self.stopped_early()
        low_budget = self.s.iterations - round(self.s.iterations * self.s.high_share)
        switch = self.stall("low") >= self.s.promote_after or n_bo >= low_budget or not budget_left
        if len(self.fidelities) == 2 and f == "low" and switch:
            if any(t["kind"] == "bo" for t in self.running.values()):
                return None  # switch once the low-fidelity trials in flight are in
            # Submitting the high-fidelity reference is the switch.
            return self._task("reference", "reference:high", self.problem.reference_x(), "high")
        if not budget_left:
            return None
        i = n_bo  # after a crash the trials in flight may have finished out of order
        while self._done(f"bo:{i}"):
            i += 1
        return self._task("bo", f"bo:{i}", None, f)

    def prepare_ahead(self) -> bool:
        """While every worker is busy: propose the next BO point now (fit included), so
        that the worker that frees up next need not wait. True if one was prepared."""
        if self._ahead is not None:
            return False
        task = self._plan()
        if task is None or task["x"] is not None:
            return False
        self._ahead = (task["fidelity"], self._propose(task["fidelity"]))
        self.proposals["ahead"] += 1
        return True

    def _take_ahead(self, fidelity: str) -> np.ndarray:
        """The prepared proposal if it is for this fidelity, else a fresh one."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] == fidelity:
            return ahead[1]
        self.proposals["critical"] += 1
        return self._propose(fidelity)

    def _promotion_sources(self) -> list[dict]:
        low = [
            t
            for t in self.trials
            if t["fidelity"] == "low" and t["status"] == "ok" and t["kind"] != "reference"
        ]
        # the feasible first: promoted points are the candidates for the reported best
        return sorted(low, key=lambda t: (not self.feasible(t), t["J"]))[: self.s.promote_top]

    def stopped_early(self) -> bool:
        return (
            len(self._bo(self.current_fidelity())) > 0
            and self.stall(self.current_fidelity()) >= self.s.patience
        )

    def _task(self, kind: str, key: str, x: np.ndarray | None, fidelity: str, w=None) -> dict:
        """A task; in a study of the twin's uncertainty with its twin ``w``: the nominal
        one for the reference, the Sobol sequence's point for a design or BO trial (by its
        number: the same after a resume), the source's for a promotion."""
        task = {
            "kind": kind, "key": key, "fidelity": fidelity,
            "x": None if x is None else [float(v) for v in x],
        }  # fmt: skip
        if self.env is not None:
            if w is None:
                if kind == "reference":
                    w = self.nominal_w(fidelity)
                else:
                    i = int(key.split(":")[1]) + (self.s.n_init if kind == "bo" else 0)
                    w = self.env.sobol(1, self.s.seed, skip=i)[0]
            task["w"] = [float(v) for v in w]
        return task

    def nominal_w(self, fidelity: str) -> np.ndarray:
        twin = self.problem.fidelity(fidelity).twin if hasattr(self.problem, "fidelity") else None
        return self.env.nominal(twin)

    # -- surrogate and proposals --------------------------------------------------------
    def _inputs(self, trials: list[dict], with_w: bool = True):
        """Unit-cube inputs (+ the fidelity indicator with two fidelities, + the trial's
        twin w unless ``with_w`` is false), a tensor."""
        import torch

        two = len(self.fidelities) == 2
        rows = [
            list(t["x"])
            + ([1.0 if t["fidelity"] == "high" else 0.0] if two else [])
            + (list(t.get("w", [])) if with_w else [])  # last: AppendFeatures appends w
            for t in trials
        ]
        return torch.tensor(rows, dtype=torch.double).reshape(len(rows), -1)

    def training_data(self):
        """(X, y, trials) tensors: unit-cube inputs (+ fidelity), standardised -log J,
        and the trials they are. Unconstrained, every trial, a failed one at J = 10 (the
        paper's); constrained, the trials that ran to their end: a divergence is a
        constraint broken (``constraint_data``), not a value of J."""
        trials = self.trials
        if self.constrained:
            trials = [t for t in trials if t["status"] == "ok"]
        # A run worse than a failure is modelled as a failure: one bad outlier
        # (J in the thousands) would otherwise flatten the standardised surface.
        y = [-math.log(min(max(t["J"], 1e-12), FAILED_J)) for t in trials]
        return self._inputs(trials), standardised(y)[0], trials

    def constraint_data(self) -> list[tuple[tuple[str, ...], object, object, list[float]]]:
        """What the surrogates of a constrained study model, in groups that share their
        inputs: (names, X, C (n, k) standardised, thresholds), constraint j holding where
        C[:, j] <= thresholds[j]. The watchdogs' and the tool's constraints over every
        trial with values: a run that failed has them up to where it stopped, and there
        they break (a divergence runs past the speed limit first: on the twin, every
        failed trial of a study broke one). Where a failed trial broke none (it failed
        for another reason), ``ran`` (1 failed, -1 ran) is modelled over every trial too.
        A constraint no trial came near (every value below ``NEAR``: a joint margin of
        metres, a torque never saturated) is held as holding, not modelled."""
        if not self.constrained:
            return []
        out = []
        rows = [t for t in self.trials if t["metrics"].get("constraints")]
        names = sorted({k for t in rows for k in t["metrics"]["constraints"]})
        values = {n: [float(t["metrics"]["constraints"].get(n, CLIP)) for t in rows] for n in names}
        near = tuple(n for n in names if max(values[n]) >= NEAR)
        if near:
            columns = [standardised(values[n]) for n in near]
            C = torch_cat([z for z, _, _ in columns])
            out.append((near, self._inputs(rows), C, [-m / sd for _, m, sd in columns]))
        unseen = [
            t for t in self.trials
            if t["status"] != "ok"
            and not any(t["metrics"].get("constraints", {}).get(n, 0.0) > 0.0 for n in near)
        ]  # fmt: skip
        if unseen:
            z, mean, std = standardised([-1.0 if t["status"] == "ok" else 1.0 for t in self.trials])
            out.append((("ran",), self._inputs(self.trials), z, [-mean / std]))
        return out

    def _propose(self, fidelity: str) -> np.ndarray:
        x, fit = self.proposer.propose(self, fidelity)
        if fit is not None:
            self.fit_seconds.append(fit)
        return x

    # -- the loop -----------------------------------------------------------------------
    def run(self, progress: bool = True) -> dict:
        self._progress = progress
        total = 1 + self.s.n_init + self.s.iterations
        if len(self.fidelities) == 2:
            total += 1 + self.s.promote_top  # the high-fidelity reference, the promotions
        bar = None
        if progress:
            import sys

            from tqdm import tqdm

            bar = tqdm(
                total=total,
                initial=min(len(self.trials), total),
                unit="trial",
                desc=f"tune {self.s.method}",
                file=sys.stderr,
            )
        # Workers on this machine (local processes, or a Ray instance started here) hold
        # its cores: the fits and proposals get what they leave.
        here = self.s.workers if parse_executor(self.s.executor).address is None else 0
        with torch_threads(here):
            return self._run(bar)

    def _run(self, bar) -> dict:
        clock = time.perf_counter
        t_start, fits_before, trials_before = clock(), len(self.fit_seconds), len(self.trials)
        proposals_before = dict(self.proposals)
        critical = ahead = simulating = 0.0
        try:
            while True:
                raise_if_interrupted()  # one a proposal's JAX callback swallowed
                while len(self.running) < self.s.workers:
                    t0 = clock()
                    task = self.next_task()  # a worker is free: this is the critical path
                    critical += clock() - t0
                    if task is None:
                        break
                    task["started"] = time.time()
                    # the trial's twin after its parameters (the reference: the nominal twin)
                    x = task["x"] + (task.get("w", []) if task["kind"] != "reference" else [])
                    handle = self.executor.submit(run_trial, self.problem, x, task["fidelity"])
                    self.running[handle] = task
                if not self.running:
                    break
                if self.s.propose_ahead and len(self.running) >= self.s.workers:
                    t0 = clock()
                    self.prepare_ahead()  # every worker is busy: off the critical path
                    ahead += clock() - t0
                for handle, metrics in self.executor.wait(list(self.running)):
                    task = self.running.pop(handle)
                    simulating += float(metrics.get("wall") or 0.0)
                    self._record(task, metrics)
                    if bar is not None:
                        bar.update(1)
                        best = self.best()
                        bar.set_postfix_str(
                            f"best J {best['J']:.4f} [{self.current_fidelity()}]" if best else ""
                        )
        finally:
            if bar is not None:
                bar.close()
        wall = clock() - t_start
        fit = sum(f[1] for f in self.fit_seconds[fits_before:])
        self.timing = {
            # This sitting only (a resumed study reports the part it ran).
            "trials": len(self.trials) - trials_before,
            "wall_s": wall,
            "simulate_s": simulating,
            "fit_s": fit,
            "propose_s": max(0.0, critical + ahead - fit),
            # Deciding (fit and proposal included) while a worker slot was free.
            "critical_s": critical,
            "proposals_critical": self.proposals["critical"] - proposals_before["critical"],
            "proposals_ahead": self.proposals["ahead"] - proposals_before["ahead"],
            "worker_idle_s": max(0.0, self.s.workers * wall - simulating),
            "worker_idle_fraction": max(0.0, 1.0 - simulating / (self.s.workers * wall))
            if wall > 0
            else 0.0,
        }
        return self.finish()

    def _record(self, task: dict, metrics: dict) -> None:
        f = task["fidelity"]
        if task["kind"] == "reference":
            j = 1.0 if metrics.get("status") == "ok" else FAILED_J
        else:
            ref = self.reference(f)
            j = objective(metrics, ref["metrics"], self.s.alpha) if ref else FAILED_J
        trial = {
            **task,
            "index": len(self.trials),
            "status": metrics.get("status", "failed"),
            "J": j,
            "theta": self._theta(task["x"]),
            "metrics": metrics,
            "finished": time.time(),
        }
        self.store.append(trial)
        self.trials.append(trial)
        if task["kind"] == "reference":
            self.reference(f)  # raises ReferenceFailed if it failed

    def _theta(self, x: list[float]) -> list[float] | None:
        space = getattr(self.problem, "space", None)
        return space.from_unit(np.array(x)).tolist() if space is not None else None

    def finish(self) -> dict:
        final = (
            self.fidelities[-1]
            if any(t["fidelity"] == self.fidelities[-1] for t in self.trials)
            else self.fidelities[0]
        )
        best = self.best(final) if self.env is None else self.recommend(final)
        ls = self.proposer.lengthscales()
        summary = {
            "method": self.s.method,
            "trials": len(self.trials),
            "bo_trials": len(self._bo()),
            "failed": sum(t["status"] != "ok" for t in self.trials),
            "stopped_early": self.stopped_early(),
            "best_fidelity": final,
            "best": best,
            "deployable": self.deployable(final),
            "constraints": self.constraint_summary(final),
            "reference": self.reference(final),
            "fit_seconds": [list(f) for f in self.fit_seconds],
            # Where the wall time of the sitting went: workers simulating, the main process
            # fitting the surrogate and proposing (while a worker waited), worker slots idle.
            "timing": self.timing,
            "lengthscales": None if ls is None else ls.tolist(),
        }
        space = getattr(self.problem, "space", None)
        params = None if best is None or space is None else space.params(np.array(best["x"]))
        if params is not None and self._part_of_the_task(final):
            summary["full_task"] = self._full_task_check(params, final)
        self.store.write_json("result.json", summary)
        if params is not None:
            params.save(self.store.folder / "best_params.toml", self.provenance(best, params))
        return summary

    def recommend(
        self, fidelity: str, tries: int = CHECKED_CANDIDATES, checks: int = CHECKED_TWINS
    ) -> dict | None:
        """A study of the twin's uncertainty: the trial at ``fidelity`` whose parameters
        have the best posterior risk measure over the risk set's twins, re-run on the
        nominal twin (its metrics are that run's, J against the reference's) and on the
        ``checks`` twins of the risk set where the GPs expect it to do worst
        (``checked_on``, the worst of them); the next best where a re-run fails or breaks
        a constraint, ``tries`` of them at most. Its own run (one twin of the range, drawn
        for it) is kept as ``trial_metrics``."""
        ok = [t for t in self.trials if t["fidelity"] == fidelity and t["status"] == "ok"]
        if not ok:
            return None
        self._status(f"the best posterior CVaR: the GPs over {len(self.trials)} trials")
        values = self.proposer.risk_values(self, ok)
        ref = self.reference(fidelity)
        for k in np.argsort(-values)[:tries]:
            t = ok[int(k)]
            self._status(f"checking trial {t['index']}'s parameters on the nominal twin")
            metrics = self.problem.evaluate(np.array(t["x"]), fidelity)  # the nominal twin
            chosen = {
                **t, "metrics": metrics, "trial_metrics": t["metrics"],
                "J": objective(metrics, ref["metrics"], self.s.alpha), "risk": float(values[k]),
            }  # fmt: skip
            if not self.feasible(chosen):
                continue
            runs, held = [], True  # (J, w, metrics); the check stops where one breaks
            for i, w in enumerate(self.proposer.worst_twins_of(self, t, checks), 1):
                self._status(f"checking trial {t['index']}'s parameters on twin {i} of {checks}")
                m = self.problem.evaluate(np.concatenate([t["x"], w]), fidelity)
                runs.append((objective(m, ref["metrics"], self.s.alpha), w.tolist(), m))
                held = self.feasible({"status": m["status"], "metrics": m})
                if not held:
                    break
            # the twin that broke it, else the worst of the check
            _, w, m = runs[-1] if not held else max(runs, key=lambda r: r[0])
            chosen["checked_on"] = {"w": w, "metrics": m, "twins": len(runs)}
            if held:
                return chosen
        return None

    def _status(self, text: str) -> None:
        if self._progress:
            import sys

            print(text, file=sys.stderr, flush=True)

    def constraint_summary(self, fidelity: str) -> dict | None:
        """A constrained study's bounds, how many trials at ``fidelity`` held them, and
        which the reference (the defaults) broke there; None unconstrained."""
        if not self.constrained:
            return None
        c = getattr(self.problem, "constraints", None)
        here = [t for t in self.trials if t["fidelity"] == fidelity]
        ref = next((t for t in here if t["kind"] == "reference"), None)
        return {
            "bounds": None if c is None else c.to_dict(),
            "feasible": sum(self.feasible(t) for t in here),
            "trials": len(here),
            "reference_broke": None
            if ref is None
            else OutcomeConstraints.past(ref["metrics"].get("constraints")),
        }

    def provenance(self, trial: dict, params) -> dict:
        """best_params.toml's ``[provenance]`` (``controller/provenance.py`` lists the
        keys and the deploy gate that reads them): the study, the trial, the twin it ran
        on, the task, its metrics. A trial recorded without ``saturated_fraction`` (a study
        stored before the objective recorded it) gets it from one re-run of the
        parameters at the trial's fidelity (``saturated_from = "rerun"``); a re-run that
        does not end ok marks the metrics failed, so the gate refuses the file."""
        from datetime import UTC, datetime

        from twin_cosim.controller.provenance import Provenance
        from twin_cosim.twin.versions import versions

        fidelity = self.problem.fidelity(trial["fidelity"]).to_dict()
        constraints = self.problem.constraints if self.constrained else None
        m = trial["metrics"]
        keys = ("status", "outcome", "reason", "error_mean_mm", "error_max_mm", "iterations")
        metrics = {k: m.get(k) for k in keys}
        if m.get("margins") is not None:  # what deploy's watchdogs judge (its own bounds)
            metrics["margins"] = m["margins"]
        if m.get("constraints") is not None:
            metrics["constraints"] = m["constraints"]
        if "saturated_fraction" in m:
            metrics.update(saturated_fraction=m["saturated_fraction"], saturated_from="trial")
        else:
            metrics.update(self._saturation_rerun(params, trial["fidelity"]))
        return Provenance(
            study=str(self.store.folder.resolve()),
            trial=trial["index"],
            fidelity=fidelity["name"],
            plant=fidelity["plant"],
            task_fraction=fidelity["task_fraction"],
            J=trial["J"],
            written=datetime.now(UTC).isoformat(timespec="seconds"),
            theta=params.theta().tolist(),
            twin=fidelity["twin"],
            task=self.problem.describe()["task"],
            metrics=metrics,
            versions=versions(),
            constraints=None if constraints is None else constraints.to_dict(),
        ).table()

    def _part_of_the_task(self, fidelity: str) -> bool:
        return self.problem.fidelity(fidelity).task_fraction < 1.0

    def _full_task_check(self, params, fidelity: str) -> dict:
        """The best and the defaults re-run on the same twin over the whole task, when the
        study's final fidelity ran only part of it (``--fidelity low``): the errors a
        user would see, not those of the first third."""
        out = {"fidelity": fidelity, "task_fraction": 1.0}
        for name, p in (("default", self.problem.task.params), ("best", params)):
            self._status(f"running the {name} parameters on the whole task")
            s = self._rerun(p, fidelity, full_task=True)
            e = s.get("tracking_error_mm") or {}
            out[name] = {
                "status": s["status"],
                "reason": s.get("reason"),
                **{f"error_{k}_mm": e.get(k) for k in ("mean", "std", "max")},
            }
        return out

    def _rerun(self, params, fidelity: str, full_task: bool = False) -> dict:
        """One run's summary; a run that raises is a failed run, as in run_trial; Ctrl-C
        and SIGTERM stop the finish (no file rather than a wrong one)."""
        try:
            s = self.problem.simulate(params, fidelity, full_task).summary
        except Exception as e:
            s = {"status": "error", "reason": f"{type(e).__name__}: {e}".splitlines()[0]}
        if s["status"] == "interrupted":
            raise Terminated() if s.get("exit_code") == ExitCode.TERMINATED else KeyboardInterrupt()
        return s

    def _saturation_rerun(self, params, fidelity: str) -> dict:
        s = self._rerun(params, fidelity)
        out = {"saturated_fraction": s.get("saturated_fraction"), "saturated_from": "rerun"}
        if s["status"] != "ok":
            out.update(
                status="failed",
                outcome=s["status"],
                reason=f"the re-run for saturated_fraction: {s.get('reason')}",
            )
        return out

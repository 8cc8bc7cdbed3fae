"""How a study proposes its next point: a proposer reads the study's trials (the
training data at the fidelity asked for, the points still running) and returns x in
[0, 1]^d, with what its fit cost. A method is a proposer, composed, not a branch of the
study (as BoTorch / Ax compose models, acquisitions and strategies):

- ``SurrogateProposer``: one of our GPs (``tuning.surrogates``) and the acquisition
  (``tuning.acquisition``): ``gp``, ``vanilla``, ``saasbo``, ``saasbo-map``;
- ``AxProposer``: Ax's SAASBO generation strategy (``tuning.ax_strategy``),
  ``ax-saasbo``; Ax's GP is not exposed, so it has no lengthscales.
"""

from __future__ import annotations

import time

import numpy as np

from twin_cosim.tuning.objective import FAILED_J
from twin_cosim.tuning.surrogates import SURROGATES, make_surrogate

METHODS = (*SURROGATES, "ax-saasbo")
# The methods whose GP is one model: its posterior and the constraints' make one model
# list for BoTorch's constrained acquisition. The SAAS ensembles and Ax's strategy run the
# paper's unconstrained objective.
CONSTRAINED_METHODS = ("gp", "vanilla")
# (trials when fitted, seconds, whether the hyperparameters were inferred anew)
Fit = tuple[int, float, bool]


class SurrogateProposer:
    """One of our GPs for the objective and, in a constrained study, one GP of the same
    kind per group of constraints that share their inputs (``Study.constraint_data``:
    a batched GP with an output and hyperparameters per constraint, fitted at once),
    each with its own refit schedule."""

    def __init__(self, surrogate, make=None) -> None:
        self.surrogate = surrogate
        self._make = make  # () -> a new surrogate of the kind, for a constraint
        self.constraint_surrogates: dict[tuple[str, ...], object] = {}
        self._constraints: list[tuple[object, list[float]]] = []  # (model, thresholds)
        self._y_min = 0.0
        self._fitted_on = -1

    def lengthscales(self) -> np.ndarray | None:
        return self.surrogate.lengthscales()

    def fit(self, study) -> Fit | None:
        """Fit the GPs to the study's trials (None: they are fitted to these already)."""
        n = len(study.trials)
        if self._fitted_on == n:  # a proposal ahead and the next one share a fit
            return None
        X, y, _ = study.training_data()
        self._y_min = float(y.min())  # the risk measure's value of an infeasible twin
        self.surrogate.fit(X, y, seed=study.s.seed + n)
        seconds, full = self.surrogate.last.seconds, self.surrogate.last.full_fit
        self._constraints = []
        for names, Xc, C, thr in study.constraint_data():  # a new set of them: a new GP
            s = self.constraint_surrogates.setdefault(names, self._make())
            s.fit(Xc, C, seed=study.s.seed + n)
            seconds += s.last.seconds
            self._constraints.append((s.model, thr))
        if study.env is not None:  # each point is judged over the risk set's twins
            from botorch.models.transforms.input import AppendFeatures

            W = torch_tensor(study.env.risk_set(study.s.seed))
            for model in (self.surrogate.model, *(m for m, _ in self._constraints)):
                model.input_transform = AppendFeatures(feature_set=W)
        self._fitted_on = n
        return (n, seconds, full)

    def _risk(self, study):
        from twin_cosim.tuning.acquisition import risk_objective

        env = study.env
        return risk_objective(self._constraints, env.alpha, env.n_w, self._y_min - 1.0)

    def propose(self, study, fidelity: str) -> tuple[np.ndarray, Fit | None]:
        import torch

        from twin_cosim.tuning.acquisition import propose

        fit = self.fit(study)
        X, y, trials = study.training_data()
        n = len(study.trials)
        two = len(study.fidelities) == 2
        fix_val = 1.0 if fidelity == "high" else 0.0
        here = [(t["fidelity"] == "high") == (fix_val == 1.0) if two else True for t in trials]
        dim = X.shape[1] - (study.env.dim if study.env is not None else 0)
        risk = None
        if study.env is not None:  # the best so far: the best risk over the trials' x
            risk = self._risk(study)
            best_f = float(self.risk_values(study, [t for h, t in zip(here, trials) if h]).max())
        else:
            feasible = [h and study.feasible(t) for h, t in zip(here, trials)]
            # the best feasible value; none yet: the worst, and the acquisition seeks it
            pick = feasible if any(feasible) else here
            values = y[torch.tensor(pick)]
            best_f = float(values.max() if any(feasible) else values.min())
        pending = [t["x"] + ([fix_val] if two else []) for t in study.running.values()]
        p = torch.tensor(pending, dtype=torch.double) if pending else None
        fixed = {dim - 1: fix_val} if two else None
        x = propose(
            self.surrogate.model, best_f, dim, p, fixed, seed=study.s.seed + n,
            constraints=self._constraints, risk=risk,
        )  # fmt: skip
        if study.env is None:
            return x[: study.problem.dim].numpy(), fit
        w = self.worst_twins(study, x, risk)[0]
        return np.concatenate([x[: study.problem.dim].numpy(), w]), fit

    def worst_twins(self, study, x, risk, k: int = 1, explore: bool = True) -> np.ndarray:
        """The ``k`` twins of the risk set where x may do worst, worst first, by its
        feasibility-weighted value over the posterior samples. ``explore``: the lowest
        lower confidence bounds (mean - std), as StableOpt picks its adversary (Bogunovic
        et al. 2018); a study of the uncertainty runs each BO trial on the first, so that
        what the acquisition believes robust is tried where it would fail. Else the
        lowest means: where the GPs expect the worst (the twins a recommendation is
        checked on: by the bound, the check went where the GPs knew least)."""
        from twin_cosim.tuning.acquisition import twin_values

        twins = study.env.risk_set(study.s.seed)
        values = twin_values(self.surrogate.model, self._constraints, x, risk)
        low = values.mean(0) - (values.std(0) if explore else 0.0)
        return twins[np.argsort(low)[:k]]

    def risk_values(self, study, trials: list[dict]) -> np.ndarray:
        """A study of the twin's uncertainty: the posterior risk measure of each trial's
        parameters (at its fidelity) over the risk set's twins, from a fit to every trial."""
        from twin_cosim.tuning.acquisition import risk_values

        self.fit(study)
        X = study._inputs(trials, with_w=False)
        return risk_values(self.surrogate.model, self._constraints, X, self._risk(study)).numpy()

    def worst_twins_of(self, study, trial: dict, k: int) -> np.ndarray:
        """The w of the ``k`` twins of the risk set where a trial's parameters likely do
        worst."""
        self.fit(study)
        x = study._inputs([trial], with_w=False)[0]
        return self.worst_twins(study, x, self._risk(study), k, explore=False)


def torch_tensor(rows) -> object:
    import torch

    return torch.tensor(np.asarray(rows), dtype=torch.double)


class AxProposer:
    """Asked afresh at each proposal with every trial of the fidelity attached (one
    fidelity: the study's settings check): the same design, budget, objective and store
    as the other methods."""

    def __init__(self, warmup: int, samples: int, thinning: int) -> None:
        self.warmup, self.samples, self.thinning = warmup, samples, thinning
        self.last_info: dict | None = None

    def lengthscales(self) -> None:
        return None

    def propose(self, study, fidelity: str) -> tuple[np.ndarray, Fit]:
        from twin_cosim.tuning.ax_strategy import ax_propose

        done = [t for t in study.trials if t["fidelity"] == fidelity]
        X = np.array([t["x"] for t in done])
        J = np.array([min(max(t["J"], 1e-12), FAILED_J) for t in done])
        running = [t["x"] for t in study.running.values() if t["fidelity"] == fidelity]
        pending = np.array(running) if running else None
        n = len(study.trials)
        t0 = time.perf_counter()
        x, self.last_info = ax_propose(
            X, J, pending, study.s.seed + n, self.warmup, self.samples, self.thinning, "saasbo"
        )
        return np.asarray(x, dtype=float), (n, time.perf_counter() - t0, True)


def make_proposer(
    method: str,
    warmup: int = 256,
    samples: int = 128,
    thinning: int = 16,
    refit_every: int | str = 1,
) -> SurrogateProposer | AxProposer:
    if method == "ax-saasbo":
        return AxProposer(warmup, samples, thinning)
    if method in SURROGATES:

        def make():
            return make_surrogate(method, warmup, samples, thinning, refit_every)

        return SurrogateProposer(make(), make)
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")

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
# (trials when fitted, seconds, whether the hyperparameters were inferred anew)
Fit = tuple[int, float, bool]


class SurrogateProposer:
    def __init__(self, surrogate) -> None:
        self.surrogate = surrogate
        self._fitted_on = -1

    def lengthscales(self) -> np.ndarray | None:
        return self.surrogate.lengthscales()

    def propose(self, study, fidelity: str) -> tuple[np.ndarray, Fit | None]:
        import torch

        from twin_cosim.tuning.acquisition import propose

        X, y = study.training_data()
        n = len(study.trials)
        fit = None
        if self._fitted_on != n:  # a proposal ahead and the next one share a fit
            self.surrogate.fit(X, y, seed=study.s.seed + n)
            fit = (n, self.surrogate.last.seconds, self.surrogate.last.full_fit)
            self._fitted_on = n
        two = len(study.fidelities) == 2
        fix_val = 1.0 if fidelity == "high" else 0.0
        cur = torch.tensor([(r[-1] == fix_val) if two else True for r in X.tolist()])
        best_f = float(y[cur].max())
        pending = [t["x"] + ([fix_val] if two else []) for t in study.running.values()]
        p = torch.tensor(pending, dtype=torch.double) if pending else None
        fixed = {X.shape[1] - 1: fix_val} if two else None
        x = propose(self.surrogate.model, best_f, X.shape[1], p, fixed, seed=study.s.seed + n)
        return x[: study.problem.dim].numpy(), fit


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
        return SurrogateProposer(make_surrogate(method, warmup, samples, thinning, refit_every))
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")

"""Expected improvement, proposed one point at a time with the running trials pending.

In a constrained study the objective's GP and one GP per constraint form a
``ModelListGP`` and qLogExpectedImprovement takes the constraints (``constraints=``):
each MC sample's improvement is weighted by a smooth indicator of every constraint
holding in that sample, so the acquisition is the expected improvement over the best
feasible trial times the probability of feasibility (Gardner et al. 2014, as BoTorch
writes it for MC acquisitions). With no feasible trial yet, ``best_f`` is the worst value
seen and the acquisition seeks feasibility first.

We use BoTorch's qLogExpectedImprovement (log EI: the same maximiser as EI, without its
vanishing gradients far from the incumbent), maximised over the unit cube with
multi-start L-BFGS-B. Trials still running are passed as ``X_pending``, so that a worker
that frees up while others run gets a point that complements theirs (asynchronous batch
proposals; q = 1 per free worker). Extra input dimensions (the fidelity indicator) are
held at fixed values.

Memory: the raw points that seed the restarts are evaluated in chunks
(``init_batch_limit``, as Ax does), sized so that the posterior's joint train-and-test
covariance of one chunk, which GPyTorch builds for every model of a batched surrogate,
stays near ``CHUNK_BYTES``. Unchunked, 256 raw points on the 64 NUTS samples of the
paper's settings at n = 240 trials peaked at 8.1 GB; in chunks of 8, at 1.0 GB, with the
same candidate (bench/bench_propose_memory.py). A one-model GP is never chunked.
"""

from __future__ import annotations

import math

import numpy as np

CHUNK_BYTES = 256e6
# Quasi-MC samples of the joint posterior in a constrained proposal (BoTorch's default is
# 512): one candidate, a handful of outputs (bench/README.md, the constrained study).
MC_SAMPLES = 32
# L-BFGS-B restarts of a constrained or risk proposal (8 otherwise): each evaluation
# takes the posterior of every model, and restarts are evaluated together; on a twin
# study's 187 trials 4 restarts took 6.0 s against 9.4 s, to the same acquisition value.
MODELLED_RESTARTS = 4
# The sigmoid's temperature of a constraint's feasibility, in the constraint GP's
# standardised units: BoTorch's 1e-3 is a step whose gradients stall L-BFGS-B; at 0.1 a
# proposal on 109 trials of a study of the uncertainty took 2.9 s against 14.1, to as
# good a CVaR (judged at 1e-3).
CONSTRAINT_ETA = 0.1


def init_batch_limit(models: int, n: int, raw_samples: int, pending: int = 0) -> int:
    """Raw points per evaluation: (models x chunk) joint covariances of n + 1 + pending
    points, 8 bytes an entry, within CHUNK_BYTES; at least 1, at most raw_samples."""
    side = n + 1 + pending
    return max(1, int(min(raw_samples, CHUNK_BYTES / (8 * models * side * side))))


def _model_list(model, constraints):
    from botorch.models import ModelListGP

    return ModelListGP(model, *(m for m, _ in constraints)) if constraints else model


def constraint_checks(constraints: list[tuple[object, list[float]]]) -> list:
    """BoTorch's constraint callables (at most 0 where one holds) on the outputs after the
    objective's: output i of the model list against its threshold."""
    thresholds = [thr for _, group in constraints for thr in group]
    return [(lambda Z, i=i, thr=thr: Z[..., i] - thr) for i, thr in enumerate(thresholds, 1)]


def risk_objective(constraints: list[tuple[object, list[float]]], alpha: float, n_w: int,
                   infeasible: float):  # fmt: skip
    """CVaR at ``alpha`` over the ``n_w`` values of w of the objective (output 0) weighted
    by the feasibility of every constraint in each sample (BoTorch's ``apply_constraints``:
    ``infeasible`` where one breaks): constraints hold, or the tail says so."""
    from botorch.acquisition.risk_measures import CVaR
    from botorch.utils.objective import apply_constraints

    checks = constraint_checks(constraints)

    def weighted(Y):
        if not checks:
            return Y[..., 0]
        return apply_constraints(Y[..., 0], checks, Y, -infeasible, eta=CONSTRAINT_ETA)

    return CVaR(alpha=alpha, n_w=n_w, preprocessing_function=weighted)


def _samples(model, constraints, X) -> object:
    """Quasi-MC samples of the model list's joint posterior at X (no gradients)."""
    import torch
    from botorch.sampling import SobolQMCNormalSampler

    with torch.no_grad():
        posterior = _model_list(model, constraints).posterior(X)
        return SobolQMCNormalSampler(torch.Size([4 * MC_SAMPLES]), seed=0)(posterior)


def risk_values(model, constraints, X, risk) -> object:
    """The posterior mean of ``risk_objective`` at each row of X (n, d): how good each
    point is over the twins of the risk set (the recommendation, and the best so far)."""
    return risk(_samples(model, constraints, X.unsqueeze(-2))).mean(dim=0).squeeze(-1)


def twin_values(model, constraints, x, risk) -> np.ndarray:
    """Posterior samples (S, n_w) of the feasibility-weighted value of the point x (d,)
    on each twin of the risk set (before the risk measure reduces them)."""
    samples = _samples(model, constraints, x.reshape(1, 1, -1))
    return risk.preprocessing_function(samples).reshape(samples.shape[0], -1).numpy()


def propose(
    model,
    best_f: float,
    dim: int,
    pending=None,
    fixed: dict[int, float] | None = None,
    seed: int = 0,
    num_restarts: int = 8,
    raw_samples: int = 256,
    constraints: list[tuple[object, list[float]]] = (),
    risk=None,
) -> object:
    """One candidate (dim,) tensor maximising log EI of a maximisation problem;
    ``constraints``: (model, thresholds) pairs, output j of a model holding where it is
    at most thresholds[j]. ``risk`` (``risk_objective``): a study of the twin's
    uncertainty, whose models append the risk set's w to each point themselves."""
    import torch
    from botorch.acquisition.logei import qLogExpectedImprovement
    from botorch.optim import optimize_acqf

    torch.manual_seed(seed)
    models = math.prod(getattr(model, "batch_shape", ()))
    if risk is not None or constraints:
        num_restarts = min(num_restarts, MODELLED_RESTARTS)
        from botorch.acquisition.objective import GenericMCObjective
        from botorch.sampling import SobolQMCNormalSampler

        checks = constraint_checks(constraints)
        # with a risk measure the constraints weigh inside it (``risk_objective``)
        how = (
            {"objective": risk}
            if risk is not None
            else {
                "objective": GenericMCObjective(lambda Z, X=None: Z[..., 0]),
                "constraints": checks,
                "eta": CONSTRAINT_ETA,
            }
        )
        acq = qLogExpectedImprovement(
            _model_list(model, constraints),
            best_f=best_f,
            sampler=SobolQMCNormalSampler(torch.Size([MC_SAMPLES])),
            X_pending=pending,
            **how,
        )
        models = (models + len(checks)) * (risk.n_w if risk is not None else 1)
    else:
        acq = qLogExpectedImprovement(model, best_f=best_f, X_pending=pending)
    limit = init_batch_limit(
        models,
        model.train_inputs[0].shape[-2],
        raw_samples,
        0 if pending is None else len(pending),
    )
    bounds = torch.stack([torch.zeros(dim), torch.ones(dim)]).double()
    x, _ = optimize_acqf(
        acq,
        bounds=bounds,
        q=1,
        num_restarts=num_restarts,
        raw_samples=raw_samples,
        fixed_features=fixed or None,
        options={"maxiter": 200, "init_batch_limit": limit},
        # a line search that stops short is a fine candidate; a retry doubles the cost
        retry_on_optimization_warning=risk is None and not constraints,
    )
    return x.detach()[0]

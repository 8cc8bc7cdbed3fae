"""Expected improvement, proposed one point at a time with the running trials pending.

In a constrained study the objective's GP and one GP per constraint form a ``ModelList``
and qLogExpectedImprovement takes the constraints (``constraints=``):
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
# L-BFGS-B stops when log EI improves by less than this (relative) in an iteration;
# scipy's default, 2.2e-9, ran 20-50% more evaluations of the acquisition to the same
# candidate (to 0.011 in [0, 1]^d) and value (to 1e-4) on a twin study's proposals
# (bench/README.md, "the driver's pace"); 1e-5 stopped some restarts far short.
ACQ_FTOL = 1e-6


def init_batch_limit(models: int, n: int, raw_samples: int, pending: int = 0) -> int:
    """Raw points per evaluation: (models x chunk) joint covariances of n + 1 + pending
    points, 8 bytes an entry, within CHUNK_BYTES; at least 1, at most raw_samples."""
    side = n + 1 + pending
    return max(1, int(min(raw_samples, CHUNK_BYTES / (8 * models * side * side))))


def _model_list(model, constraints):
    """The objective's GP and the constraints' as one model, whose posterior is the list
    of theirs (``PosteriorList``), sampled together (``joint_sobol_sampler``). Not
    ``ModelListGP``: in BoTorch 0.18 its joint posterior over a batched member misplaces
    the variances between points and outputs from q = 2 on (a candidate and a pending
    point; tests/test_tuning.py), and its block-diagonal covariance over a handful of
    points costs linear_operator several times the arithmetic, in Python."""
    from botorch.models.model import ModelList

    return ModelList(model, *(m for m, _ in constraints)) if constraints else model


def _sampler(model, samples: int, seed: int | None = None):
    """Quasi-MC samples of ``_model_list``'s posterior (``joint_sobol_sampler``), or of
    one GP's; ``seed`` None: drawn from torch's generator."""
    import torch
    from botorch.models.model import ModelList
    from botorch.sampling import SobolQMCNormalSampler

    if isinstance(model, ModelList):
        return joint_sobol_sampler(len(model.models), samples, seed)
    return SobolQMCNormalSampler(torch.Size([samples]), seed=seed)


def joint_sobol_sampler(models: int, samples: int, seed: int | None = None):
    """A ``PosteriorList``'s samples from one scrambled Sobol sequence over every model's
    outputs, split between the models, as a joint posterior's sampler draws them.
    BoTorch's ``ListSampler`` of one Sobol sampler a model scrambles a sequence each:
    the same dimension of two scrambles is correlated (|r| 0.4-0.95 at 4096 samples),
    which would couple the objective's samples with the constraints'."""
    import torch
    from botorch.sampling import ListSampler, SobolQMCNormalSampler
    from botorch.utils.sampling import draw_sobol_normal_samples

    class _Joint(ListSampler):
        def forward(self, posterior):
            parts = list(zip(self.samplers, posterior.posteriors))
            shapes = [s._get_collapsed_shape(posterior=p) for s, p in parts]
            if any(s.base_samples is None or s.base_samples.shape != sh
                   for (s, _), sh in zip(parts, shapes)):  # fmt: skip
                lead = len(self.sample_shape)
                dims = [sh[lead:].numel() for sh in shapes]
                first = posterior.posteriors[0]
                joint = draw_sobol_normal_samples(
                    d=sum(dims), n=self.sample_shape.numel(), device=first.device,
                    dtype=first.dtype, seed=self.samplers[0].seed,
                )  # fmt: skip
                for (s, _), sh, base in zip(parts, shapes, joint.split(dims, dim=-1)):
                    s.register_buffer("base_samples", base.reshape(sh))
            return super().forward(posterior)

    shape = torch.Size([samples])
    first = SobolQMCNormalSampler(shape, seed=seed)  # its seed is the sequence's
    return _Joint(first, *(SobolQMCNormalSampler(shape, seed=first.seed) for _ in range(1, models)))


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

    listed = _model_list(model, constraints)
    with torch.no_grad():
        return _sampler(listed, 4 * MC_SAMPLES, seed=0)(listed.posterior(X))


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
        listed = _model_list(model, constraints)
        acq = qLogExpectedImprovement(
            listed,
            best_f=best_f,
            sampler=_sampler(listed, MC_SAMPLES),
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
        options={"maxiter": 200, "init_batch_limit": limit, "ftol": ACQ_FTOL, "factr": None},
        # a line search that stops short is a fine candidate; a retry doubles the cost
        retry_on_optimization_warning=risk is None and not constraints,
    )
    return x.detach()[0]

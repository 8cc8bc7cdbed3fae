"""Expected improvement, proposed one point at a time with the running trials pending.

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

CHUNK_BYTES = 256e6


def init_batch_limit(models: int, n: int, raw_samples: int, pending: int = 0) -> int:
    """Raw points per evaluation: (models x chunk) joint covariances of n + 1 + pending
    points, 8 bytes an entry, within CHUNK_BYTES; at least 1, at most raw_samples."""
    side = n + 1 + pending
    return max(1, int(min(raw_samples, CHUNK_BYTES / (8 * models * side * side))))


def propose(
    model,
    best_f: float,
    dim: int,
    pending=None,
    fixed: dict[int, float] | None = None,
    seed: int = 0,
    num_restarts: int = 8,
    raw_samples: int = 256,
) -> object:
    """One candidate (dim,) tensor maximising log EI of a maximisation problem."""
    import torch
    from botorch.acquisition.logei import qLogExpectedImprovement
    from botorch.optim import optimize_acqf

    torch.manual_seed(seed)
    acq = qLogExpectedImprovement(model, best_f=best_f, X_pending=pending)
    models = math.prod(getattr(model, "batch_shape", ()))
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
    )
    return x.detach()[0]

"""Expected improvement, proposed one point at a time with the running trials pending.

We use BoTorch's qLogExpectedImprovement (log EI: the same maximiser as EI, without its
vanishing gradients far from the incumbent), maximised over the unit cube with
multi-start L-BFGS-B. Trials still running are passed as ``X_pending``, so that a worker
that frees up while others run gets a point that complements theirs (asynchronous batch
proposals; q = 1 per free worker). Extra input dimensions (the fidelity indicator) are
held at fixed values.
"""

from __future__ import annotations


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
    bounds = torch.stack([torch.zeros(dim), torch.ones(dim)]).double()
    x, _ = optimize_acqf(
        acq,
        bounds=bounds,
        q=1,
        num_restarts=num_restarts,
        raw_samples=raw_samples,
        fixed_features=fixed or None,
        options={"maxiter": 200},
    )
    return x.detach()[0]

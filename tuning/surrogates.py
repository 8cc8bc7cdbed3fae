"""Surrogate models, one class per way of fitting a GP to (X in [0,1]^d, y).

All take y already standardised and use a fixed noise variance of 1e-6 (the paper's:
the twin is near-deterministic) and a Matern-5/2 kernel.

- ``VanillaGP``: BoTorch ``SingleTaskGP``, ARD Matern-5/2 with Gamma priors, fitted by
  maximum marginal likelihood — the paper's baseline.
- ``SaasNuts``: ``SaasFullyBayesianSingleTaskGP`` sampled with NUTS (NumPyro on JAX),
  the paper's SAASBO (its settings: 1024 warm-up, 1024 samples, thinning 16). With
  ``refit_every`` k > 1 NUTS runs on every k-th fit only; in between, the last posterior
  samples of the hyperparameters are loaded into a GP over the new data (exact
  conditioning, hyperparameters held): a refit schedule that keeps the SAAS posterior.
- ``SaasMap``: ``EnsembleMapSaasSingleTaskGP`` — SAAS priors, MAP fits for a few global
  shrinkage values, ensembled; tens of times cheaper than NUTS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

NOISE = 1e-6


def _yvar(y):
    import torch

    return torch.full_like(y, NOISE)


@dataclass
class FitInfo:
    seconds: float = 0.0
    full_fit: bool = True


class VanillaGP:
    name = "vanilla"

    def __init__(self) -> None:
        self.last = FitInfo()
        self.model = None

    def fit(self, X, y, seed: int = 0):
        import torch
        from botorch.fit import fit_gpytorch_mll
        from botorch.models import SingleTaskGP
        from botorch.models.utils.gpytorch_modules import get_matern_kernel_with_gamma_prior
        from gpytorch.mlls import ExactMarginalLogLikelihood

        t0 = time.perf_counter()
        torch.manual_seed(seed)
        model = SingleTaskGP(
            X,
            y,
            train_Yvar=_yvar(y),
            covar_module=get_matern_kernel_with_gamma_prior(ard_num_dims=X.shape[-1]),
            outcome_transform=None,
        )
        fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        self.model = model
        self.last = FitInfo(time.perf_counter() - t0, True)
        return model

    def lengthscales(self) -> np.ndarray | None:
        if self.model is None:
            return None
        return self.model.covar_module.base_kernel.lengthscale.detach().numpy().reshape(-1)


@dataclass
class SaasNuts:
    warmup: int = 256
    samples: int = 128
    thinning: int = 16
    refit_every: int = 1
    name: str = "saasbo"
    model: object = None
    last: FitInfo = field(default_factory=FitInfo)
    _samples: dict | None = None
    _fits_since_nuts: int = 0

    def fit(self, X, y, seed: int = 0):
        import jax
        from botorch.models.fully_bayesian import SaasFullyBayesianSingleTaskGP
        from numpyro.infer import MCMC, NUTS

        t0 = time.perf_counter()
        model = SaasFullyBayesianSingleTaskGP(X, y, train_Yvar=_yvar(y))
        full = self._samples is None or self._fits_since_nuts + 1 >= self.refit_every
        if full:
            model.train()
            mcmc = MCMC(
                NUTS(model.pyro_model.sample, dense_mass=True, max_tree_depth=6),
                num_warmup=self.warmup,
                num_samples=self.samples,
                progress_bar=False,
            )
            mcmc.run(jax.random.PRNGKey(seed))
            s = model.pyro_model.postprocess_mcmc_samples(mcmc_samples=mcmc.get_samples())
            self._samples = {k: v[:: self.thinning] for k, v in s.items()}
            self._fits_since_nuts = 0
        else:
            self._fits_since_nuts += 1
        model.load_mcmc_samples(self._samples)
        model.eval()
        self.model = model
        self.last = FitInfo(time.perf_counter() - t0, full)
        return model

    def lengthscales(self) -> np.ndarray | None:
        if self.model is None:
            return None
        return self.model.median_lengthscale.detach().numpy().reshape(-1)


class SaasMap:
    name = "saasbo-map"

    def __init__(self, num_taus: int = 4) -> None:
        self.num_taus = num_taus
        self.model = None
        self.last = FitInfo()

    def fit(self, X, y, seed: int = 0):
        import torch
        from botorch.fit import fit_gpytorch_mll
        from botorch.models.map_saas import EnsembleMapSaasSingleTaskGP
        from gpytorch.mlls import ExactMarginalLogLikelihood

        t0 = time.perf_counter()
        torch.manual_seed(seed)
        model = EnsembleMapSaasSingleTaskGP(
            X, y, train_Yvar=_yvar(y), num_taus=self.num_taus, outcome_transform=None
        )
        fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
        self.model = model
        self.last = FitInfo(time.perf_counter() - t0, True)
        return model

    def lengthscales(self) -> np.ndarray | None:
        if self.model is None:
            return None
        ls = self.model.covar_module.base_kernel.lengthscale.detach().numpy()
        return np.median(ls.reshape(-1, ls.shape[-1]), axis=0)


METHODS = ("saasbo", "saasbo-map", "vanilla")


def make_surrogate(
    method: str, warmup: int = 256, samples: int = 128, thinning: int = 16, refit_every: int = 1
):
    if method == "vanilla":
        return VanillaGP()
    if method == "saasbo":
        return SaasNuts(warmup=warmup, samples=samples, thinning=thinning, refit_every=refit_every)
    if method == "saasbo-map":
        return SaasMap()
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")

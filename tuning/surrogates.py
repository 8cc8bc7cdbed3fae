"""Surrogate models, one class per way of fitting a GP to (X in [0,1]^d, y).

All take y already standardised and use a fixed noise variance of 1e-6 (the paper's:
the twin is near-deterministic).

- ``VanillaGP``: BoTorch ``SingleTaskGP``, ARD Matern-5/2 with Gamma priors, fitted by
  maximum marginal likelihood — the paper's baseline.
- ``DimensionScaledGP`` (``gp``): BoTorch's ``SingleTaskGP`` with its own defaults since
  BoTorch 0.12: an ARD RBF kernel whose log-normal lengthscale prior grows with sqrt(d)
  (Hvarfner, Hellsten & Nardi 2024, "Vanilla Bayesian optimization performs great in
  high dimensions") — the GP of Ax's default strategy. MAP fit, as cheap as vanilla.
- ``SaasNuts``: ``SaasFullyBayesianSingleTaskGP`` sampled with NUTS (NumPyro on JAX),
  the paper's SAASBO (its settings: 1024 warm-up, 1024 samples, thinning 16). With
  ``refit_every`` k > 1 NUTS runs on every k-th fit only; in between, the last posterior
  samples of the hyperparameters are loaded into a GP over the new data (exact
  conditioning, hyperparameters held): a refit schedule that keeps the SAAS posterior.
- ``SaasMap``: ``EnsembleMapSaasSingleTaskGP`` — SAAS priors, MAP fits for a few global
  shrinkage values, ensembled; tens of times cheaper than NUTS.

``refit_every`` k applies to every method: hyperparameters are inferred on every k-th fit
and held, with the GP conditioned on the new data, in between; ``"auto"`` (the default)
infers them on every fit below 100 points and on every 10th from there
(``full_fit_due``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from twin_cosim.tuning.runtime import release_jax_programs, use_jax_compilation_cache

NOISE = 1e-6


def _yvar(y):
    import torch

    return torch.full_like(y, NOISE)


AUTO_REFIT = "auto"
AUTO_FROM, AUTO_EVERY = 100, 10


def full_fit_due(fitted_on: int | None, held_since: int, refit_every: int | str) -> bool:
    """Whether the next fit infers the hyperparameters again: always on the first;
    with ``refit_every`` k once k - 1 fits in a row have held them; with ``"auto"``
    (the study's default) every fit below 100 points, then every 10th. MAP fits take under
    a second below 100 points, and hyperparameters inferred from 10 points and held for
    10 trials are poor: on Hartmann-6 in 12-D (10 + 30 trials, 5 seeds) MAP-SAAS with
    every-10th refits left a mean regret of 1.44 against 0.67 with every fit
    (bench/README.md, "The tuner apart from the twin"). From 100 points a
    MAP-SAAS fit takes seconds, longer than the interval between two trials' ends (``Study``
    docs), and "auto" is every 10th, as the tuned twin studies ran."""
    if fitted_on is None:
        return True
    if refit_every == AUTO_REFIT:
        return fitted_on < AUTO_FROM or held_since + 1 >= AUTO_EVERY
    return held_since + 1 >= refit_every


@dataclass
class FitInfo:
    seconds: float = 0.0
    full_fit: bool = True


class _MarginalLikelihoodGP:
    """A GP fitted by maximising its (MAP) marginal likelihood. With ``refit_every`` k > 1
    the hyperparameters are fitted on every k-th call only; in between, a GP over the new
    data takes the last fitted ones (exact conditioning, hyperparameters held)."""

    name = "mll"
    # L-BFGS-B iterations of a hyperparameter fit; None: scipy's default (15000).
    fit_maxiter: int | None = None

    def __init__(self, refit_every: int | str = 1) -> None:
        self.refit_every = refit_every
        self.model = None
        self.last = FitInfo()
        self._state: dict | None = None
        self._since = 0
        self._fitted_on: int | None = None

    def _build(self, X, y):
        raise NotImplementedError

    def fit(self, X, y, seed: int = 0):
        import torch

        t0 = time.perf_counter()
        torch.manual_seed(seed)
        model = self._build(X, y)
        full = full_fit_due(self._fitted_on, self._since, self.refit_every)
        if full:
            if y.shape[-1] > 1 and _outputs_apart(model, y.shape[-1]):  # one a constraint
                model.load_state_dict(self._fit_each_output(X, y, model), strict=False)
            else:
                self._maximise(model)
            # The fixed noise is per data point: everything else carries over.
            self._state = {k: v for k, v in model.state_dict().items() if "noise" not in k}
            self._since = 0
            self._fitted_on = X.shape[-2]
        else:
            model.load_state_dict(self._state, strict=False)
            self._since += 1
        model.eval()
        self.model = model
        self.last = FitInfo(time.perf_counter() - t0, full)
        return model

    def _maximise(self, model) -> None:
        """Fit ``model``'s hyperparameters by maximising its marginal likelihood; a fit
        stopped at ``fit_maxiter`` counts as done (BoTorch retries only other warnings)."""
        from botorch.fit import fit_gpytorch_mll
        from gpytorch.mlls import ExactMarginalLogLikelihood

        options = {} if self.fit_maxiter is None else {"maxiter": self.fit_maxiter}
        mll = ExactMarginalLogLikelihood(model.likelihood, model)
        fit_gpytorch_mll(mll, optimizer_kwargs={"options": options})

    def _fit_each_output(self, X, y, batched) -> dict:
        """The batched GP's hyperparameters, each output's fitted on its own. Its marginal
        likelihood is the sum of theirs, so the optimum is the same; one L-BFGS-B over
        them all runs until the slowest output has converged, and a stall retries every
        output (bench/README.md, "The compiled MPC path")."""
        import torch

        states = []
        for j in range(y.shape[-1]):
            one = self._build(X, y[..., j : j + 1])
            self._maximise(one)
            states.append(one.state_dict())
        return {
            name: torch.stack([s[name] for s in states]).reshape(p.shape)
            for name, p in batched.named_parameters()
        }


def _outputs_apart(model, outputs: int) -> bool:
    """Whether every hyperparameter of a batched GP is an output's own (its first
    dimension), so that each output can be fitted alone; a shared kernel cannot."""
    return all(p.dim() and p.shape[0] == outputs for _, p in model.named_parameters())


class VanillaGP(_MarginalLikelihoodGP):
    name = "vanilla"

    def _build(self, X, y):
        from botorch.models import SingleTaskGP
        from botorch.models.utils.gpytorch_modules import get_matern_kernel_with_gamma_prior

        return SingleTaskGP(
            X,
            y,
            train_Yvar=_yvar(y),
            covar_module=get_matern_kernel_with_gamma_prior(ard_num_dims=X.shape[-1]),
            outcome_transform=None,
        )

    def lengthscales(self) -> np.ndarray | None:
        if self.model is None:
            return None
        return self.model.covar_module.base_kernel.lengthscale.detach().numpy().reshape(-1)


class DimensionScaledGP(_MarginalLikelihoodGP):
    name = "gp"
    # A twin study's constraint GPs crept on for 500-2500 iterations (up to 20 s a fit,
    # with every worker waiting behind it) to a likelihood 0.004-0.03 a point higher; at
    # 300 the proposal moved by 0.03 at most in [0, 1]^d, with the same posterior mean
    # there (bench/README.md, "the driver's pace").
    fit_maxiter = 300

    def _build(self, X, y):
        from botorch.models import SingleTaskGP

        return SingleTaskGP(X, y, train_Yvar=_yvar(y), outcome_transform=None)

    def lengthscales(self) -> np.ndarray | None:
        if self.model is None:
            return None
        return self.model.covar_module.lengthscale.detach().numpy().reshape(-1)


@dataclass
class SaasNuts:
    warmup: int = 256
    samples: int = 128
    thinning: int = 16
    refit_every: int | str = 1
    name: str = "saasbo"
    model: object = None
    last: FitInfo = field(default_factory=FitInfo)
    _samples: dict | None = None
    _fits_since_nuts: int = 0
    _fitted_on: int | None = None

    def fit(self, X, y, seed: int = 0):
        use_jax_compilation_cache()  # before JAX loads (botorch's fully_bayesian loads it)
        import jax
        from botorch.models.fully_bayesian import SaasFullyBayesianSingleTaskGP
        from numpyro.infer import MCMC, NUTS

        t0 = time.perf_counter()
        model = SaasFullyBayesianSingleTaskGP(X, y, train_Yvar=_yvar(y))
        full = full_fit_due(self._fitted_on, self._fits_since_nuts, self.refit_every)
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
            release_jax_programs()
            self._samples = {k: v[:: self.thinning] for k, v in s.items()}
            self._fits_since_nuts = 0
            self._fitted_on = X.shape[-2]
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


class SaasMap(_MarginalLikelihoodGP):
    name = "saasbo-map"

    def __init__(self, num_taus: int = 4, refit_every: int | str = 1) -> None:
        super().__init__(refit_every)
        self.num_taus = num_taus

    def _build(self, X, y):
        from botorch.models.map_saas import EnsembleMapSaasSingleTaskGP

        return EnsembleMapSaasSingleTaskGP(
            X, y, train_Yvar=_yvar(y), num_taus=self.num_taus, outcome_transform=None
        )

    def lengthscales(self) -> np.ndarray | None:
        if self.model is None:
            return None
        ls = self.model.covar_module.base_kernel.lengthscale.detach().numpy()
        return np.median(ls.reshape(-1, ls.shape[-1]), axis=0)


SURROGATES = ("saasbo", "saasbo-map", "vanilla", "gp")


def make_surrogate(
    method: str,
    warmup: int = 256,
    samples: int = 128,
    thinning: int = 16,
    refit_every: int | str = 1,
):
    if method == "vanilla":
        return VanillaGP(refit_every=refit_every)
    if method == "gp":
        return DimensionScaledGP(refit_every=refit_every)
    if method == "saasbo":
        return SaasNuts(warmup=warmup, samples=samples, thinning=thinning, refit_every=refit_every)
    if method == "saasbo-map":
        return SaasMap(refit_every=refit_every)
    raise ValueError(f"unknown surrogate {method!r}; choose one of {', '.join(SURROGATES)}")

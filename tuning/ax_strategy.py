"""Let Ax's own SAASBO generation strategy propose the BO points of a study.

This is the comparison arm for the project's tuner: the paper used Ax's SAASBO, so a study
can ask *Ax itself* (its Python API, ``ax.api.Client``; Ax 1.3.1 / BoTorch 0.18.1) for the
next point while the design points, budget, objective, trial store and executor stay ours.

Stateless by design: every call builds a fresh ``Client``, attaches every completed trial
with its value and every running trial as a RUNNING trial without data (Ax then treats it
as pending), asks for one trial, and throws the client away. Nothing of Ax's lives between
calls, so a study resumed from our store gets exactly the proposal it would have got
without the interruption, and our store stays the only record. The price: the
attaching (``Client.attach_trial`` + ``Client.complete_trial`` per trial, each of which
re-looks-up the experiment's data) is redone on every call, O(n) per call and O(n^2) over
a study. Measured on the 2-core development machine (load ~4-5 from other jobs):
0.15-0.2 s at n = 10, 0.57 s at n = 40, 1.3-1.5 s at n = 100 (~14 ms a trial,
``info["attach_s"]``), so ~280 s summed over a 200-trial study: a few % of a SAASBO
proposal at n = 100 (the NUTS fit alone is ~25 s there with 256 / 128). The fitted model
is not kept either, but Ax's SAASBO refits it from scratch on every new trial anyway (no
warm start for NUTS), so nothing is lost there. What a fresh process pays once: importing
Ax (~5 s) and JAX's first compilation of the NUTS sampler (~10 s extra on the first
fit). JAX also compiles again for every new number of trials n (measured: n = 10 again
3.6 s, n = 11 for the first time 8.8 s, 16 / 16 NUTS), and in a study n grows every
proposal, so each SAASBO fit pays that compilation -- in Ax's own loop just the same, it
is not a cost of statelessness.

What Ax models: the metric ``log_J`` = log J, minimised (same argmin as J). Our own
tuner models -log J, so both GPs see the same transformed objective; Ax then applies
its own outcome transforms on top (``Winsorize`` and ``StandardizeY`` from
``ax/adapter/registry.py`` ``Y_trans``: the failed trials' plateau log 10 can be
winsorised by Ax, as it would be in an Ax-run study). No noise level is given (Ax infers
it), as in an Ax study with unknown noise.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from typing import Any

import numpy as np

from twin_cosim.tuning.runtime import release_jax_programs, use_jax_compilation_cache

METRIC = "log_J"
GENERATORS = ("saasbo", "default")


def _as_points(a: Any, name: str, d: int | None) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of numbers") from None
    if arr.ndim != 2 or (d is not None and arr.shape[1] != d):
        want = "(n, d)" if d is None else f"(m, {d})"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    if np.any(arr < 0.0) or np.any(arr > 1.0):
        raise ValueError(f"{name} must lie in the unit cube [0, 1]^d")
    return arr


def _check(
    X: Any, J: Any, pending: Any, generator: str, nuts: tuple[int, int, int], log: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if generator not in GENERATORS:
        raise ValueError(f"generator must be one of {', '.join(GENERATORS)}, got {generator!r}")
    X = _as_points(X, "X", None)
    n, d = X.shape
    if d < 1:
        raise ValueError("X must have at least one column (dimension)")
    try:
        J = np.asarray(J, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("J must be an array of numbers") from None
    if J.ndim != 1 or J.shape[0] != n:
        raise ValueError(f"J must have shape ({n},) to match X {X.shape}, got {J.shape}")
    if n < 2:
        raise ValueError(f"Ax needs at least 2 completed trials to fit a model, got {n}")
    if not np.all(np.isfinite(J)):
        raise ValueError("J has non-finite values (NaN or inf); failed trials carry J = 10")
    if log and np.any(J <= 0):
        raise ValueError(f"J must be > 0 (Ax models log J), got min {J.min():g}")
    P = np.zeros((0, d)) if pending is None else _as_points(pending, "pending", d)
    warmup, samples, thinning = nuts
    if warmup < 1 or samples < 1 or thinning < 1 or thinning > samples:
        raise ValueError(
            f"NUTS settings need warmup >= 1, samples >= 1, 1 <= thinning <= samples, "
            f"got {warmup}, {samples}, {thinning}"
        )
    return X, J, P


@contextlib.contextmanager
def _quiet_ax():
    """Ax logs every attached and completed trial at INFO on its own stderr handler
    (``ax.utils.common.logger.ROOT_STREAM_HANDLER``); mute it to WARNING for the call."""
    from ax.utils.common.logger import ROOT_STREAM_HANDLER

    level = ROOT_STREAM_HANDLER.level
    ROOT_STREAM_HANDLER.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        ROOT_STREAM_HANDLER.setLevel(level)


def _gen_kwargs(acq_optimizer_kwargs: dict | None) -> dict:
    from ax.utils.common.constants import Keys

    if not acq_optimizer_kwargs:
        return {}
    return {"model_gen_options": {Keys.OPTIMIZER_KWARGS.value: dict(acq_optimizer_kwargs)}}


def saasbo_strategy(
    seed: int,
    nuts_warmup: int = 256,
    nuts_samples: int = 128,
    nuts_thinning: int = 16,
    acq_optimizer_kwargs: dict | None = None,
):
    """A ``GenerationStrategy`` with one node: Ax's ``Generators.SAASBO``.

    ``Generators.SAASBO`` (ax/adapter/registry.py, "SAASBO" entry) is a
    ``ModularBoTorchGenerator`` whose default ``surrogate_spec`` is one
    ``ModelConfig(botorch_model_class=SaasFullyBayesianSingleTaskGP, name="SAASBO")``. We
    pass the same ``ModelConfig`` plus ``mll_options`` (``generator_kwargs`` override the
    registry defaults, ``Generators.__call__`` / ``consolidate_kwargs``). Ax hands
    ``ModelConfig.mll_options`` unchanged to BoTorch's ``fit_fully_bayesian_model_nuts(model,
    **mll_options)`` (ax/generators/torch/botorch_modular/utils.py,
    ``_fit_botorch_model_fully_bayesian_nuts``), whose keywords are ``max_tree_depth``,
    ``warmup_steps``, ``num_samples``, ``thinning``, ``disable_progbar``, ``jit_compile``,
    ``seed`` (botorch/fit.py). Without them Ax would use BoTorch's defaults 512 / 256 / 16
    and JAX seed 0.
    """
    from ax.adapter.registry import Generators
    from ax.generation_strategy.generation_node import GenerationNode
    from ax.generation_strategy.generation_strategy import GenerationStrategy
    from ax.generation_strategy.generator_spec import GeneratorSpec
    from ax.generators.torch.botorch_modular.surrogate import ModelConfig, SurrogateSpec
    from botorch.models.fully_bayesian import SaasFullyBayesianSingleTaskGP

    config = ModelConfig(
        botorch_model_class=SaasFullyBayesianSingleTaskGP,
        mll_options={
            "warmup_steps": int(nuts_warmup),
            "num_samples": int(nuts_samples),
            "thinning": int(nuts_thinning),
            "seed": int(seed),
            "disable_progbar": True,
        },
        name="SAASBO",
    )
    spec = GeneratorSpec(
        generator_enum=Generators.SAASBO,
        generator_kwargs={"surrogate_spec": SurrogateSpec(model_configs=[config])},
        generator_gen_kwargs=_gen_kwargs(acq_optimizer_kwargs),
    )
    node = GenerationNode(name="SAASBO", generator_specs=[spec], should_deduplicate=True)
    return GenerationStrategy(name="SAASBO", nodes=[node])


def build_client(
    X: np.ndarray,
    J: np.ndarray,
    pending: np.ndarray,
    seed: int,
    generation_strategy=None,
    log_objective: bool = True,
):
    """A fresh ``Client`` holding the experiment x0..x{d-1} in [0, 1], minimising
    ``log_J``, with X / J attached as COMPLETED trials and ``pending`` as RUNNING trials
    without data. ``generation_strategy=None``: Ax's default choice for this experiment
    (``Client.configure_generation_strategy``, method "fast") with no initialisation
    (``initialization_budget=0``, ``initialize_with_center=False``): the dispatcher
    (ax/api/utils/generation_strategy_dispatch.py, ``choose_generation_strategy``) then
    builds only its "MBM" node, because our LHS design is the initialisation.
    ``log_objective=False``: the metric is J itself (any sign; the synthetic benchmark's
    raw function values). Returns (client, seconds spent attaching)."""
    from ax.api import Client, RangeParameterConfig

    with _quiet_ax():
        d = X.shape[1]
        names = [f"x{i}" for i in range(d)]
        client = Client(random_seed=int(seed))
        client.configure_experiment(
            parameters=[
                RangeParameterConfig(name=name, bounds=(0.0, 1.0), parameter_type="float")
                for name in names
            ],
            name="twin_cosim_ax",
        )
        metric = METRIC if log_objective else "J"
        client.configure_optimization(objective=f"-{metric}")
        if generation_strategy is None:
            client.configure_generation_strategy(
                method="fast", initialization_budget=0, initialize_with_center=False
            )
        else:
            client.set_generation_strategy(generation_strategy)
        t0 = time.perf_counter()
        for x, j in zip(X, J):
            index = client.attach_trial({k: float(v) for k, v in zip(names, x)})
            value = math.log(float(j)) if log_objective else float(j)
            client.complete_trial(index, raw_data={metric: value})
        for x in pending:
            client.attach_trial({k: float(v) for k, v in zip(names, x)})  # RUNNING, no data
        return client, time.perf_counter() - t0


def ax_propose(
    X: np.ndarray,
    J: np.ndarray,
    pending: np.ndarray | None,
    seed: int,
    nuts_warmup: int = 256,
    nuts_samples: int = 128,
    nuts_thinning: int = 16,
    generator: str = "saasbo",
    *,
    acq_optimizer_kwargs: dict | None = None,
    log_objective: bool = True,
) -> tuple[np.ndarray, dict]:
    """The next point in the unit cube [0,1]^d proposed by Ax: completed trials X (n, d) with
    objective values J (n,), to be MINIMISED (J > 0; failed trials carry J = 10), and the
    points of trials still running (m, d) that Ax must treat as pending. Returns the point
    (d,) and a dict of what Ax did (generator name, fit/gen seconds, Ax version).

    Ax sees parameters x0..x{d-1} (float, bounds (0, 1)) and the metric ``log_J`` = log J,
    minimised (same argmin as J; our own tuner models -log J too). Each call is stateless:
    a fresh ``ax.api.Client``, all of X / J attached as completed trials, ``pending`` as
    RUNNING trials without data (Ax's pending points, passed to its acquisition function
    as X_pending and used for deduplication). Attaching costs ~1.3-1.5 s at n = 100 on the
    2-core machine (``info["attach_s"]``), redone every call; see the module docstring.
    ``info["fit_s"]`` / ``info["gen_s"]`` are Ax's own ``GeneratorRun.fit_time`` /
    ``gen_time`` (model fit incl. NUTS; acquisition optimisation).

    generator="saasbo": a ``GenerationStrategy`` whose only node is Ax's
    ``Generators.SAASBO`` (fully Bayesian SAAS GP fitted by NUTS, Ax's default acquisition
    for one objective: qLogNoisyExpectedImprovement). The NUTS settings reach BoTorch's
    ``fit_fully_bayesian_model_nuts`` as ``warmup_steps`` / ``num_samples`` / ``thinning``
    through ``ModelConfig.mll_options`` (see ``saasbo_strategy``); BoTorch keeps every
    ``thinning``-th of the ``num_samples`` draws, so 128 / 16 gives 8 GP samples.
    generator="default": Ax's default strategy for this experiment (method "fast": the
    Modular BoTorch model with its default GP) with the Sobol and centre initialisation
    skipped; the NUTS arguments are ignored.

    Seeds: ``Client(random_seed=seed)`` seeds Python, NumPy and torch around generation
    (Ax's ``with_rng_seed``: acquisition restarts, MC base samples) and, for SAASBO, the
    JAX PRNG of NUTS gets ``seed`` through ``mll_options``. The same inputs and seed then
    give the same point in the same environment (checked by the tests). Not covered:
    floating-point differences between machines / library versions / thread counts
    (multi-threaded BLAS and XLA reductions), which can change the NUTS chain and the
    L-BFGS-B path, so reproducibility is per environment, not bit-for-bit portable.

    ``log_objective=False`` (keyword only): Ax models J itself, any sign (the synthetic
    benchmark, bench/bench_synthetic.py, gives every method the raw function values).

    ``acq_optimizer_kwargs`` (keyword only, default None = Ax's defaults: num_restarts 20,
    raw_samples 1024, ax/generators/torch/botorch_modular/optimizer_defaults.py) is passed
    as Ax's ``model_gen_options["optimizer_kwargs"]`` to BoTorch's ``optimize_acqf``; only
    tests should need it. If deduplication fails repeatedly Ax's node falls back to Sobol
    (``DEFAULT_FALLBACK`` in ax/generation_strategy/generation_node.py); ``info
    ["ax_generator"]`` then says "Fallback_Sobol" instead of "SAASBO".

    Raises ValueError (one line) for shape mismatches, points outside [0, 1]^d, non-finite
    X / J / pending, J <= 0, fewer than 2 completed trials, an unknown generator, or bad
    NUTS settings.
    """
    nuts = (int(nuts_warmup), int(nuts_samples), int(nuts_thinning))
    X, J, P = _check(X, J, pending, generator, nuts, log_objective)
    t_start = time.perf_counter()
    use_jax_compilation_cache()  # before ax loads JAX
    with _quiet_ax():
        import ax
        import botorch

        strategy = (
            saasbo_strategy(seed, *nuts, acq_optimizer_kwargs=acq_optimizer_kwargs)
            if generator == "saasbo"
            else None
        )
        client, attach_s = build_client(X, J, P, seed, strategy, log_objective)
        if generator == "default" and acq_optimizer_kwargs:
            for node in client._generation_strategy.nodes_by_name.values():  # one "MBM" node
                for spec in node.generator_specs:
                    spec.generator_gen_kwargs.update(_gen_kwargs(acq_optimizer_kwargs))
        t_gen = time.perf_counter()
        trials = client.get_next_trials(max_trials=1)
        ask_s = time.perf_counter() - t_gen
        release_jax_programs()  # Ax's NUTS compiles anew each call, as ours does
    if len(trials) != 1:
        raise RuntimeError(f"Ax returned {len(trials)} trials, expected 1")
    index, params = next(iter(trials.items()))
    x = np.array([params[f"x{i}"] for i in range(X.shape[1])], dtype=float)
    trial = client._experiment.trials[index]
    run = trial.generator_runs[0]
    gs = client._generation_strategy
    info = {
        "generator": generator,
        "strategy": gs.name,
        "node": run._generation_node_name,
        "ax_generator": run._generator_key,
        "acquisition": _acquisition_name(gs),
        "nuts": (
            {"warmup_steps": nuts[0], "num_samples": nuts[1], "thinning": nuts[2], "seed": seed}
            if generator == "saasbo"
            else None
        ),
        "seed": int(seed),
        "n_completed": int(X.shape[0]),
        "n_pending": int(P.shape[0]),
        "attach_s": attach_s,
        "fit_s": run.fit_time,
        "gen_s": run.gen_time,
        "ask_s": ask_s,
        "total_s": time.perf_counter() - t_start,
        "ax_version": ax.__version__,
        "botorch_version": botorch.__version__,
    }
    return x, info


def _acquisition_name(gs) -> str | None:
    """The BoTorch acquisition class Ax used (best effort: reads Ax internals)."""
    try:
        gen = gs.current_node.generator_spec_to_gen_from.fitted_adapter.generator
        return type(gen._acquisition.acqf).__name__
    except Exception:  # purely informational
        return None

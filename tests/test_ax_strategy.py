"""Ax's own SAASBO proposing points (tuning.ax_strategy): real Ax 1.3.1 / BoTorch calls, no
mocks, kept short: 10 LHS points in 12-D, NUTS 16 warm-up / 16 samples / thinning 2 and a
small acquisition optimiser (2 restarts, 32 raw samples), a few SAASBO proposals shared by
the tests through module fixtures; and one study run by Ax's proposals. JAX compiles NUTS
anew for every new number of trials: each new n pays that, ~5-15 s."""

import numpy as np
import pytest

from twin_cosim.tuning.ax_strategy import ax_propose
from twin_cosim.tuning.objective import FAILED_J, SyntheticProblem
from twin_cosim.tuning.space import latin_hypercube

# One worker runs the module: its module fixtures are computed once, not on each worker.
pytestmark = [pytest.mark.xdist_group("ax_strategy"), pytest.mark.heavy]

D, N, SEED = 12, 10, 0
TINY = {"nuts_warmup": 16, "nuts_samples": 16, "nuts_thinning": 2}
CHEAP_ACQ = {"acq_optimizer_kwargs": {"num_restarts": 2, "raw_samples": 32}}
PROBLEM = SyntheticProblem()  # L = 1 + 20 ((x4 - 0.2)^2 + (x8 - 0.7)^2); x0 > 0.97 fails


def evaluate(x: np.ndarray) -> float:
    m = PROBLEM.evaluate(x, "low")
    return m["L"] if m["status"] == "ok" else FAILED_J


def propose(X, J, pending=None, seed=SEED, **kw):
    return ax_propose(X, J, pending, seed, **TINY, **CHEAP_ACQ, **kw)


@pytest.fixture(scope="module")
def design():
    X = latin_hypercube(N, D, SEED)
    return X, np.array([evaluate(x) for x in X])


@pytest.fixture(scope="module")
def first(design):
    return propose(*design)


def test_proposal_in_cube_and_new(design, first):
    X, _ = design
    x, info = first
    assert x.shape == (D,)
    assert np.all(np.isfinite(x)) and np.all(x >= 0.0) and np.all(x <= 1.0)
    assert np.min(np.abs(X - x).max(axis=1)) > 1e-6  # differs from every attached point
    assert info["generator"] == "saasbo"
    assert info["ax_generator"] == "SAASBO" and info["node"] == "SAASBO"
    assert info["acquisition"] == "qLogNoisyExpectedImprovement"
    assert info["ax_version"] == "1.3.1"
    assert info["nuts"] == {"warmup_steps": 16, "num_samples": 16, "thinning": 2, "seed": SEED}
    assert info["n_completed"] == N and info["n_pending"] == 0
    for key in ("attach_s", "fit_s", "gen_s", "total_s"):
        assert info[key] >= 0.0


def test_same_seed_same_point(design, first):
    # Client(random_seed) seeds torch/NumPy around gen, mll_options["seed"] the NUTS chain:
    # in one environment the proposal is reproducible to the last bit.
    again, _ = propose(*design)
    np.testing.assert_array_equal(again, first[0])


def test_pending_point_not_proposed_again(design, first):
    X, J = design
    x1 = first[0]
    x2, info = propose(X, J, pending=x1[None, :])
    assert info["n_pending"] == 1
    assert np.abs(x2 - x1).max() > 1e-3
    assert np.min(np.abs(X - x2).max(axis=1)) > 1e-6


def test_default_strategy_skips_initialisation(design):
    X, J = design
    x, info = ax_propose(X, J, None, SEED, generator="default", **CHEAP_ACQ)
    assert info["strategy"] == "MBM:fast"  # no Center / Sobol node before it
    assert info["node"] == "MBM" and info["ax_generator"] == "BoTorch"
    assert info["nuts"] is None
    assert x.shape == (D,) and np.all((x >= 0) & (x <= 1))
    assert np.min(np.abs(X - x).max(axis=1)) > 1e-6


def test_raw_objective_values_of_any_sign(design):
    """log_objective=False (the synthetic benchmark): Ax models J itself, so values <= 0
    are fine, and Ax, minimising, proposes near the design's best point in the active
    dimensions x4, x8 (the benchmark's Hartmann-6 optimum is -3.32)."""
    X, J = design
    x, info = ax_propose(X, J - 10.0, None, SEED, generator="default", log_objective=False)
    assert info["node"] == "MBM" and x.shape == (D,)
    best = X[np.argmin(J)]
    worst = X[np.argmax(J)]
    near = lambda a: np.abs(x[[4, 8]] - a[[4, 8]]).max()  # noqa: E731
    assert near(best) < near(worst)
    with pytest.raises(ValueError, match="J must be > 0"):
        ax_propose(X, J - 10.0, None, SEED, generator="default")


@pytest.mark.parametrize(
    ("X", "J", "pending", "kw", "message"),
    [
        (np.zeros((3, 2)), np.ones(2), None, {}, r"J must have shape \(3,\)"),
        (np.zeros(4), np.ones(4), None, {}, r"X must have shape \(n, d\)"),
        (np.zeros((3, 2)), [1.0, np.nan, 1.0], None, {}, "J has non-finite values"),
        (np.zeros((3, 2)), [1.0, np.inf, 1.0], None, {}, "J has non-finite values"),
        (np.zeros((3, 2)), [1.0, 0.0, 1.0], None, {}, "J must be > 0"),
        (np.zeros((3, 2)), [1.0, -2.0, 1.0], None, {}, "J must be > 0"),
        (np.zeros((3, 2)), np.ones(3), np.zeros((1, 3)), {}, r"pending must have shape \(m, 2\)"),
        (np.zeros((3, 2)), np.ones(3), np.full((1, 2), np.nan), {}, "pending has non-finite"),
        (np.full((3, 2), 1.5), np.ones(3), None, {}, r"X must lie in the unit cube"),
        (np.zeros((1, 2)), np.ones(1), None, {}, "at least 2 completed trials"),
        (np.zeros((3, 2)), np.ones(3), None, {"generator": "gpei"}, "generator must be one of"),
        (np.zeros((3, 2)), np.ones(3), None, {"nuts_thinning": 0}, "NUTS settings"),
    ],
)
def test_errors(X, J, pending, kw, message):
    with pytest.raises(ValueError, match=message) as e:
        ax_propose(X, J, pending, 0, **kw)
    assert "\n" not in str(e.value)


def test_a_study_proposes_with_axs_saasbo(tmp_path, capsys):
    """tune --method ax-saasbo: the study's design, store and executor, Ax's proposals."""
    import json

    from twin_cosim.cli import main
    from twin_cosim.tuning import StudyStore

    args = ["tune", "--problem", "synthetic", "--method", "ax-saasbo", "--init", "6",
            "--iterations", "1", "--nuts-warmup", "16", "--nuts-samples", "16",
            "--nuts-thinning", "2", "--workers", "1", "--quiet"]  # fmt: skip
    assert main([*args, "--study", str(tmp_path / "mf")]) == 2  # low-high: two fidelities
    assert (
        "--fidelity must be high, low or ideal with --method ax-saasbo (Ax models one), got "
        "'low-high'" in capsys.readouterr().err
    )
    assert main([*args, "--fidelity", "low", "--study", str(tmp_path / "ax")]) == 0
    trials = StudyStore.open(tmp_path / "ax").trials()
    assert [t["kind"] for t in trials] == ["reference"] + ["design"] * 6 + ["bo"]
    bo = np.array(trials[-1]["x"])
    assert bo.shape == (12,) and np.all((bo >= 0) & (bo <= 1))
    assert min(np.abs(np.array(t["x"]) - bo).max() for t in trials[:-1]) > 1e-6
    result = json.loads((tmp_path / "ax" / "result.json").read_text())
    assert result["method"] == "ax-saasbo" and result["fit_seconds"][0][1] > 0

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from twin_cosim.cli import main
from twin_cosim.controller.params import MpcParams, load_params
from twin_cosim.tuning.executors import LocalExecutor
from twin_cosim.tuning.objective import FAILED_J, SyntheticProblem, objective
from twin_cosim.tuning.space import ParameterSpace, SpaceError, latin_hypercube, load_space
from twin_cosim.tuning.store import StudyError, StudyStore
from twin_cosim.tuning.study import Study, StudySettings
from twin_cosim.twin.outcome import InputError

PAPER = {  # the paper's Tables I and II
    "vanilla": MpcParams(
        w_pos=7.2e4,
        w_rot=5.8e-5,
        w_tau=6.5e-3,
        w_v=8.1e-4,
        Kp=12.3,
        Kd=0.45,
        Kp_c=(3.2, 2.8, 15.4),
        Kd_c=(1.5, 1.3, 8.7),
    ),
    "saasbo": MpcParams(
        w_pos=4.1e4,
        w_rot=2.3e-5,
        w_tau=3.7e-3,
        w_v=7.9e-4,
        Kp=28.7,
        Kd=0.18,
        Kp_c=(7.8, 6.5, 89.2),
        Kd_c=(2.1, 1.8, 10.3),
    ),
}


def test_space_is_log_scaled_and_contains_defaults_and_paper_values():
    space = ParameterSpace()
    for p in [MpcParams(), *PAPER.values()]:
        theta = p.theta()
        assert space.contains(theta)
        np.testing.assert_allclose(space.from_unit(space.to_unit(theta)), theta, rtol=1e-12)
    u = space.to_unit(MpcParams().theta())
    assert u[0] == pytest.approx(2 / 3)  # 1e5 in [1e3, 1e6] on a log scale
    assert space.params(np.ones(12)).Kp == pytest.approx(1e3)


def test_bounds_file_and_bad_bounds(tmp_path):
    f = tmp_path / "b.toml"
    f.write_text("Kp = [0.5, 50.0]\n")
    assert load_space(f).lower[4] == 0.5
    f.write_text("Kp = [50.0, 0.5]\n")
    with pytest.raises(SpaceError, match="bounds of Kp are inverted"):
        load_space(f)
    f.write_text("Kq = [1, 2]\n")
    with pytest.raises(SpaceError, match="unknown parameter 'Kq'"):
        load_space(f)
    f.write_text("Kd = [0.0, 2.0]\n")
    with pytest.raises(SpaceError, match=r"> 0"):
        load_space(f)


def test_same_seed_same_design():
    a, b = latin_hypercube(20, 12, 3), latin_hypercube(20, 12, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, latin_hypercube(20, 12, 4))
    # Latin: each of the 20 strata of every dimension holds exactly one point.
    for d in range(12):
        assert sorted((a[:, d] * 20).astype(int)) == list(range(20))


def test_objective_normalisation_and_failure():
    ref = {"status": "ok", "L": 2.0, "S": 1.0}
    assert objective(ref, ref, 0.8) == pytest.approx(1.0)
    assert objective({"status": "ok", "L": 1.0, "S": 2.0}, ref, 0.8) == pytest.approx(
        0.8 * 0.5 + 0.2 * 2
    )
    assert objective({"status": "failed"}, ref, 0.8) == FAILED_J


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"method": "turbo"}, r"^method must be one of .*, got 'turbo'$"),
        ({"alpha": 1.5}, r"^alpha must be in \[0, 1\], got 1.5$"),
        ({"alpha": float("nan")}, r"^alpha must be in \[0, 1\], got nan$"),
        ({"n_init": 1}, r"^n_init must be an integer in \[2, 100000\], got 1$"),
        ({"seed": -1}, r"^seed must be an integer in \[0, 2147483647\] .*, got -1;"),
        # torch.manual_seed overflowed at the first fit, leaving a study --resume crashed on
        ({"seed": 10**20}, r"^seed must be an integer in \[0, 2147483647\]"),
        ({"n_init": 10**9}, r"^n_init must be an integer in \[2, 100000\], got"),
        ({"workers": 0}, r"^workers must be an integer >= 1, got 0$"),
        ({"fidelity": "medium"}, r"^fidelity must be one of low, high, low-high"),
        ({"executor": "bogus"}, r"^unknown executor 'bogus'; use local, ray or ray://HOST:PORT$"),
        ({"executor": "ray://nohost"}, r"^executor 'ray://nohost': expected ray://HOST:PORT"),
    ],
)
def test_bad_settings(kwargs, message):
    with pytest.raises(InputError, match=message):
        StudySettings(**kwargs)


def run_study(tmp_path, name, problem=None, **kw):
    kw = {"n_init": 16, "iterations": 10, "workers": 2, "seed": 1, "fidelity": "low", **kw}
    settings = StudySettings(**kw)
    store = StudyStore.create(tmp_path / name, {**settings.to_dict(), "problem": {}})
    ex = LocalExecutor(settings.workers)
    try:
        study = Study(settings, problem or SyntheticProblem(), store, ex)
        return study, study.run(progress=False)
    finally:
        ex.shutdown()


@pytest.mark.heavy
def test_saas_finds_the_active_dimensions_and_the_optimum(tmp_path):
    # One worker: proposals do not depend on which trial finishes first (deterministic).
    _, result = run_study(tmp_path, "map", method="saasbo-map", iterations=14, workers=1)
    # Optimum: L = 1 at x_4 = 0.2, x_8 = 0.7; reference L = 1 + 20 (0.09 + 0.04) = 3.6.
    assert result["best"]["J"] < 0.8 / 3.6 * 1.25 + 0.2
    assert result["best"]["x"][4] == pytest.approx(0.2, abs=0.1)
    assert result["best"]["x"][8] == pytest.approx(0.7, abs=0.1)
    assert (tmp_path / "map" / "result.json").exists()


@pytest.mark.heavy
@pytest.mark.parametrize("method", ["saasbo", "saasbo-map"])
def test_saas_surrogates_find_the_two_active_dimensions(method, monkeypatch):
    """Also: each NUTS fit compiles a new JAX program, and JAX keeps every one (~200 MB a
    fit: a long Ax SAASBO process died of it; bench/README.md measured the process's
    memory with and without the release): a fit drops them once it has its samples."""
    import jax
    import torch

    from twin_cosim.tuning.surrogates import make_surrogate

    cleared = []
    clear = jax.clear_caches
    monkeypatch.setattr(jax, "clear_caches", lambda: (cleared.append(True), clear()))
    problem = SyntheticProblem(fail_above=1.0)
    X = latin_hypercube(30, 12, 0)
    y = -np.log([problem.evaluate(x, "low")["L"] for x in X])
    y = (y - y.mean()) / y.std(ddof=1)
    s = make_surrogate(method, warmup=64, samples=64, thinning=4)
    s.fit(torch.tensor(X), torch.tensor(y).unsqueeze(-1))
    assert cleared == ([True] if method == "saasbo" else [])  # released after NUTS
    ls = s.lengthscales()  # which outlive the release
    order = np.argsort(ls)
    assert set(order[:2]) == {4, 8}
    assert ls[order[2]] > 3 * ls[order[1]]  # the inactive ones are clearly longer


@pytest.mark.heavy
def test_dimension_scaled_gp_finds_the_optimum(tmp_path):
    _, result = run_study(tmp_path, "gp", method="gp", iterations=14, workers=1)
    # as the SAAS test above: L = 1 at x_4 = 0.2, x_8 = 0.7, the reference's 3.6
    assert result["best"]["J"] < 0.8 / 3.6 * 1.25 + 0.2
    assert result["best"]["x"][4] == pytest.approx(0.2, abs=0.1)
    assert result["best"]["x"][8] == pytest.approx(0.7, abs=0.1)
    assert len(result["lengthscales"]) == 12  # the report's importance plot has them


@pytest.mark.heavy
def test_nuts_saas_and_vanilla_share_the_design(tmp_path):
    _, nuts = run_study(
        tmp_path,
        "nuts",
        method="saasbo",
        iterations=2,
        nuts_warmup=32,
        nuts_samples=32,
        nuts_thinning=4,
        refit_every=2,
        workers=1,
        propose_ahead=False,
    )
    run_study(tmp_path, "van", method="vanilla", iterations=1)
    design = lambda folder: {  # noqa: E731
        t["key"]: t["x"]
        for t in StudyStore.open(tmp_path / folder).trials()
        if t["kind"] == "design"
    }
    assert design("nuts") == design("van") and len(design("van")) == 16
    fits = nuts["fit_seconds"]
    # One worker: one fit per BO trial, NUTS on the 1st, held on the 2nd (refit every 2;
    # the schedule itself: test_refit_schedule_holds_hyperparameters_between_fits).
    assert [f[2] for f in fits] == [True, False]
    assert fits[1][1] < fits[0][1]  # holding the samples is cheaper than NUTS


def test_proposals_ahead_take_the_fits_off_the_critical_path(tmp_path):
    """One worker, trials of 0.3 s: with propose-ahead only the first BO proposal is made
    while the worker waits; the other fits run while it simulates."""
    kw = dict(method="vanilla", n_init=6, iterations=4, workers=1)
    problem = SyntheticProblem(delay=0.3)
    _, on = run_study(tmp_path, "on", problem, **kw)
    _, off = run_study(tmp_path, "off", problem, propose_ahead=False, **kw)
    t_on, t_off = on["timing"], off["timing"]
    # Off: every proposal (fit included) while the worker waits.
    assert t_off["critical_s"] >= t_off["fit_s"] + t_off["propose_s"] - 1e-6
    assert len(off["fit_seconds"]) == 4
    assert (t_off["proposals_critical"], t_off["proposals_ahead"]) == (4, 0)
    # On: the first BO proposal waits; the three others are made while a trial runs.
    assert (t_on["proposals_critical"], t_on["proposals_ahead"]) == (1, 3)
    assert on["bo_trials"] == off["bo_trials"] == 4
    # The proposal made ahead held the running trial as pending: no point repeats.
    xs = [tuple(t["x"]) for t in StudyStore.open(tmp_path / "on").trials()]
    assert len(set(xs)) == len(xs)


def test_failed_trials_are_recorded_not_fatal(tmp_path):
    _, result = run_study(
        tmp_path, "fail", SyntheticProblem(fail_above=0.5), method="vanilla", iterations=4
    )
    trials = StudyStore.open(tmp_path / "fail").trials()
    failed = [t for t in trials if t["status"] == "failed"]
    assert len(failed) >= 6 and all(t["J"] == FAILED_J for t in failed)
    assert all("synthetic" in t["metrics"]["reason"] for t in failed)
    assert result["best"]["status"] == "ok"


@pytest.mark.heavy
def test_low_high_fidelity_switch_reports_a_high_fidelity_best(tmp_path):
    study, result = run_study(
        tmp_path,
        "mf",
        method="saasbo-map",
        fidelity="low-high",
        iterations=12,
        promote_after=3,
        promote_top=3,
    )
    trials = study.trials
    kinds = [(t["kind"], t["fidelity"]) for t in trials]
    first_high = next(i for i, (_, f) in enumerate(kinds) if f == "high")
    assert kinds[first_high] == ("reference", "high")
    assert sum(k == ("promote", "high") for k in kinds) == 3
    assert all(f == "high" for _, f in kinds[first_high:])  # never back down
    assert result["best_fidelity"] == "high" and result["best"]["fidelity"] == "high"


def test_store_torn_last_line_and_corruption(tmp_path):
    store = StudyStore.create(tmp_path / "s", {"method": "vanilla"})
    store.append({"key": "a", "J": 1.0})
    store.append({"key": "b", "J": 0.5})
    with open(store.trials_path, "a") as f:
        f.write('{"key": "c", "J"')  # killed mid-write
    # The study's runner (it holds the lock) drops the torn line from the file too.
    assert [t["key"] for t in StudyStore.open(tmp_path / "s").lock().trials()] == ["a", "b"]
    assert store.trials_path.read_text().endswith("}\n")
    store.trials_path.write_text('{"key": "a"}\nnot json\n{"key": "b"}\n')
    with pytest.raises(StudyError, match=r"corrupt: trials\.jsonl line 2"):
        StudyStore.open(tmp_path / "s")
    store.trials_path.write_bytes(b"\x00\xff\x13")  # a binary file, not a torn line
    with pytest.raises(StudyError, match=r"corrupt: trials\.jsonl is not UTF-8 text"):
        StudyStore.open(tmp_path / "s")
    store.settings_path.write_bytes(b"\x00\xff")
    with pytest.raises(StudyError, match=r"corrupt: study\.json"):
        StudyStore.open(tmp_path / "s")
    with pytest.raises(StudyError, match="not found"):
        StudyStore.open(tmp_path / "nope")
    (tmp_path / "p.toml").write_text("w_pos = 3e5\n")  # a params file given as a study
    with pytest.raises(StudyError, match=r"'.*p\.toml' is a file; give a study folder"):
        StudyStore.open(tmp_path / "p.toml")
    with pytest.raises(StudyError, match="already exists"):
        StudyStore.create(tmp_path / "s", {})


def test_tune_cli_bad_input(tmp_path, capsys):
    assert (
        main(["tune", "--problem", "synthetic", "--alpha", "2", "--study", str(tmp_path / "x")])
        == 2
    )
    err = capsys.readouterr().err
    assert err == "twin-cosim tune: error: --alpha must be in [0, 1], got 2.0\n"
    assert not (tmp_path / "x").exists()
    assert main(["tune", "--resume", str(tmp_path / "missing")]) == 2
    assert "not found" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "study.json").write_text("{")
    assert main(["tune", "--resume", str(tmp_path / "bad")]) == 2
    assert "corrupt" in capsys.readouterr().err
    b = tmp_path / "b.toml"
    b.write_text("w_pos = [1e6, 1e3]\n")
    assert main(["tune", "--bounds", str(b), "--study", str(tmp_path / "y")]) == 2
    assert "bounds of w_pos are inverted" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
    with pytest.raises(SystemExit) as e:
        main(["tune", "--method", "cmaes"])
    assert e.value.code == 2


def test_resume_after_kill_9(tmp_path):
    study = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "twin_cosim",
        "tune",
        "--problem",
        "synthetic",
        "--method",
        "vanilla",
        "--fidelity",
        "low",
        "--init",
        "24",
        "--iterations",
        "8",
        "--workers",
        "2",
        "--study",
        str(study),
        "--quiet",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    trials = study / "trials.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline:
        if trials.exists() and trials.read_text().count("\n") >= 10:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the tuner and its workers, mid-study
    proc.wait()
    before = [json.loads(line) for line in trials.read_text().splitlines() if line.strip()]
    assert 10 <= len(before) < 33
    rc = main(["tune", "--resume", str(study), "--quiet"])
    assert rc == 0
    after = StudyStore.open(study).trials()
    keys = [t["key"] for t in after]
    assert len(keys) == len(set(keys)) == 1 + 24 + 8
    assert [t["key"] for t in after[: len(before)]] == [t["key"] for t in before]
    # What had finished before the kill is kept as it was.
    assert after[: len(before)] == before


@pytest.mark.heavy
def test_sigterm_says_what_was_kept_and_how_to_go_on(tmp_path, capsys):
    """SIGTERM (or Ctrl-C) mid-study: exit 143, the trials kept and the resume command
    said; resuming a finished study says there was nothing left to run."""
    study = tmp_path / "stopped"
    cmd = [sys.executable, "-m", "twin_cosim", "tune", "--problem", "synthetic", "--method",
           "vanilla", "--fidelity", "low", "--init", "80", "--iterations", "1",
           "--workers", "1", "--study", str(study), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    trials = study / "trials.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (trials.exists() and trials.read_text().count("\n") >= 5):
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    kept = len(StudyStore.open(study).trials())
    assert 5 <= kept < 81
    assert f"{kept} trials kept in {study}; go on with: twin-cosim tune --resume {study}" in err
    assert err.strip().splitlines()[-1] == "twin-cosim tune: interrupted (SIGTERM)"
    assert main(["tune", "--resume", str(study), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["tune", "--resume", str(study), "--quiet"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == (
        "time: nothing was left to run (the study had finished)"
    )


def test_ray_executor(tmp_path):
    pytest.importorskip("ray")
    from twin_cosim.tuning.executors import WORKER_NICENESS, RayExecutor

    with RayExecutor(2) as ex:  # the same study, local processes against Ray
        settings = StudySettings(
            method="vanilla", n_init=6, iterations=2, workers=1, seed=1, fidelity="low"
        )
        store = StudyStore.create(tmp_path / "ray", {**settings.to_dict(), "problem": {}})
        result = Study(settings, SyntheticProblem(), store, ex).run(progress=False)
        # a local instance's workers share this machine's cores: Ray runs them below the
        # driver itself (nice 15), as the local executor runs its own
        job = ex.submit(os.getpriority, os.PRIO_PROCESS, 0)
        [(_, niceness)] = ex.wait([job])
        assert niceness >= max(os.getpriority(os.PRIO_PROCESS, 0) + 1, WORKER_NICENESS)
    _, local = run_study(tmp_path, "local", method="vanilla", iterations=2, n_init=6, workers=1)
    assert result["trials"] == local["trials"] == 9 and result["failed"] == 0
    ray_trials = StudyStore.open(tmp_path / "ray").trials()
    local_trials = StudyStore.open(tmp_path / "local").trials()
    # One worker: the same proposals and the same J, trial by trial.
    assert [t["key"] for t in ray_trials] == [t["key"] for t in local_trials]
    np.testing.assert_allclose([t["J"] for t in ray_trials], [t["J"] for t in local_trials])
    assert result["best"]["J"] == pytest.approx(local["best"]["J"]) and result["best"]["J"] < 1.0


def test_short_real_study_and_report(tmp_path, capsys):
    study = tmp_path / "real"
    rc = main(
        [
            "tune",
            "--init",
            "4",
            "--iterations",
            "2",
            "--promote-top",
            "1",
            "--workers",
            "2",
            "--stop-time",
            "1",
            "--study",
            str(study),
            "--quiet",
            "--constraints",  # the best by J: no trial of 1 s holds the tool's turn
            "off",
        ]
    )
    assert rc == 0
    trials = StudyStore.open(study).trials()
    # reference, 4 design, 1 BO at low (half the budget); then the high-fidelity
    # reference, 1 promotion and the other BO trial.
    assert [t["kind"] for t in trials].count("design") == 4 and len(trials) == 9
    assert trials[0]["kind"] == "reference" and trials[0]["J"] == 1.0
    ref = trials[0]["metrics"]
    assert 0.5 < ref["error_mean_mm"] < 4.0
    # low runs the first third of the 1 s task on the realistic twin
    assert ref["simulated_time"] == pytest.approx(1.0 / 3.0, abs=0.002)
    # L is the integral of e^2 over that: between (mean e)^2 and (max e)^2 times it.
    lo, hi = (ref["error_mean_mm"] * 1e-3) ** 2, (ref["error_max_mm"] * 1e-3) ** 2
    T = ref["simulated_time"]
    assert 0.95 * lo * T <= ref["L"] <= 1.05 * hi * T
    high = [t for t in trials if t["fidelity"] == "high"]
    assert [t["kind"] for t in high] == ["reference", "promote", "bo"]
    result = json.loads((study / "result.json").read_text())
    assert result["best"]["fidelity"] == "high"
    best_trial = result["best"]
    ok_high = [t["J"] for t in high if t["status"] == "ok"]
    assert best_trial["status"] == "ok" and best_trial["J"] == min(ok_high) <= 1.0
    best = load_params(study / "best_params.toml")
    np.testing.assert_allclose(best.theta(), best_trial["theta"], rtol=1e-12)
    # The tuned parameters, run again on the high-fidelity twin, track as the trial did.
    latency = json.loads((study / "study.json").read_text())["problem"]["task"]["mpc_latency"]
    assert 1e-5 < latency < 0.05  # measured on this machine when the study began
    high_twin = ["--plant", "fmus/ur10e.fmu", "--friction", "--delay", "0.004",
                 "--mpc-latency", repr(latency)]  # fmt: skip
    run_args = ["run", "--params", str(study / "best_params.toml"), "--stop-time", "1"]
    assert main([*run_args, *high_twin, "--out", str(tmp_path / "check"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "check" / "summary.json").read_text())
    assert summary["tracking_error_mm"]["mean"] == pytest.approx(
        best_trial["metrics"]["error_mean_mm"], rel=0.02
    )
    capsys.readouterr()
    assert main(["report", str(study), "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| default | high | " in md and "gp, 4+2, low-high (seed 0) | high" in md
    for png in ("best_cost.png", "importance.png", "tracking_error.png"):
        assert (tmp_path / "rep" / png).stat().st_size > 1000


def test_a_study_at_the_cheap_fidelity_reports_its_best_over_the_whole_task(tmp_path, capsys):
    study = tmp_path / "low"
    args = ["tune", "--fidelity", "low", "--init", "3", "--iterations", "1", "--workers",
            "2", "--stop-time", "1.5", "--mpc-latency", "0", "--study", str(study),
            "--quiet"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    result = json.loads((study / "result.json").read_text())
    full = result["full_task"]
    assert result["best_fidelity"] == "low" and full["fidelity"] == "low"
    assert result["reference"]["metrics"]["simulated_time"] == pytest.approx(0.5, abs=0.002)
    # the defaults over the whole 1.5 s on the same twin, as `run` gives them
    high_twin = ["--plant", "fmus/ur10e.fmu", "--friction", "--delay", "0.004"]
    run_args = ["run", "--stop-time", "1.5", "--mpc-latency", "0", *high_twin]
    assert main([*run_args, "--out", str(tmp_path / "default"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "default" / "summary.json").read_text())
    assert full["default"]["error_mean_mm"] == pytest.approx(
        summary["tracking_error_mm"]["mean"], rel=1e-6
    )
    assert full["default"]["error_mean_mm"] != pytest.approx(
        result["reference"]["metrics"]["error_mean_mm"], rel=1e-3
    )  # not the first third's
    assert "over the whole task (the study ran its first part): tracking " in out
    assert f"twin-cosim robustness --params {study / 'best_params.toml'}\n" in out
    assert f"(default {full['default']['error_mean_mm']:.2f} mm avg" in out
    n = result["deployable"]["trials"]
    assert f"within deploy's default watchdogs: {n} trial{'' if n == 1 else 's'}" in out


@pytest.mark.parametrize(("robust", "seed", "flag"), [(0, 0, ""), (4, 0, " --seed 100"),
                                                    (4, 100, " --seed 101")])  # fmt: skip
def test_tune_ends_with_the_robustness_check_on_twins_it_was_not_tuned_on(
    tmp_path, capsys, robust, seed, flag
):
    from twin_cosim.cli.tune import _print_result
    from twin_cosim.controller.run_config import RunConfig
    from twin_cosim.tuning import TwinProblem

    (tmp_path / "best_params.toml").write_text("")
    result = {"trials": 5, "failed": 0, "stopped_early": False,
              "best": {"J": 0.5, "fidelity": "high", "metrics": {}}}  # fmt: skip
    _print_result(result, tmp_path, TwinProblem(task=RunConfig(), robust=robust, robust_seed=seed))
    out = capsys.readouterr().out
    params = tmp_path / "best_params.toml"
    assert (
        f"before deploy, on perturbed twins: twin-cosim robustness --params {params}{flag}\n" in out
    )


@pytest.mark.heavy
def test_report_compares_methods_over_seeds(tmp_path):
    from twin_cosim.tuning.report import (
        busy_seconds,
        make_report,
        trial_seconds,
        trials_to_fraction,
    )

    # best so far 1, 0.6, 0.6, 0.2, 0.19 at trials 0, 3, 5, 8, 9: the final gain is 0.81,
    # 95% of it (0.7695) is first reached at trial 8
    idx, best = np.array([0, 3, 5, 8, 9]), np.array([1.0, 0.6, 0.6, 0.2, 0.19])
    assert trials_to_fraction(idx, best) == 8
    assert trials_to_fraction(idx, best, 0.4) == 3
    assert trials_to_fraction(np.array([0]), np.array([1.0])) is None  # no improvement
    # wall time over sittings: overlapping trials once, the pause between sittings not
    spans = [(0.0, 2.0), (1.0, 3.0), (1.5, 2.5), (10.0, 11.0)]
    assert busy_seconds([{"started": a, "finished": b} for a, b in spans]) == 4.0
    results = {}
    for seed in (1, 2):
        _, results[seed] = run_study(tmp_path, f"s{seed}", seed=seed, n_init=8, iterations=4)
    _, results[3] = run_study(tmp_path, "v", seed=1, n_init=8, iterations=4, method="vanilla")
    folders = [tmp_path / "s1", tmp_path / "s2", tmp_path / "v"]
    md = make_report(folders, tmp_path / "rep", runs=False).read_text()
    rows = [line for line in md.splitlines() if line.startswith("| gp, 8+4, low |")]
    assert len(rows) == 1  # one row for the method over its two seeds
    cells = [c.strip() for c in rows[0].split("|")[1:-1]]
    assert cells[1] == "1,2"
    J = [results[1]["best"]["J"], results[2]["best"]["J"]]
    assert cells[3] == f"{max(J):.4f}"  # the worst seed
    assert cells[2].startswith(f"{np.mean(J):.4f} +- {np.std(J, ddof=1):.4f}")
    # the twin's time summed over workers beside the wall time (workers in their column)
    core = [trial_seconds(StudyStore(f).trials()) / 60 for f in folders[:2]]
    assert cells[-3] == "2"
    assert cells[-1] == f"{np.mean(core):.1f} +- {np.std(core, ddof=1):.1f}"
    timed = [{"metrics": {"wall": w}} for w in (2.0, 0.5)] + [{"status": "running"}]
    assert trial_seconds(timed) == 2.5  # each trial's own time; one still running: none
    assert "| vanilla, 8+4, low | 1 |" in md  # a method with one seed has its row too
    assert (tmp_path / "rep" / "methods.png").stat().st_size > 1000
    # the same study twice is not two seeds ("seeds 1,1"): refused before anything is written
    with pytest.raises(StudyError, match=r"study '.*s1' is given twice"):
        make_report([tmp_path / "s1", tmp_path / "x" / ".." / "s1"], tmp_path / "rep2", runs=False)
    # nothing to report: refused, nothing written
    settings = json.loads((tmp_path / "s1" / "study.json").read_text())
    StudyStore.create(tmp_path / "empty", settings)
    with pytest.raises(StudyError, match=r"nothing to report: .*empty' has no finished trial"):
        make_report([tmp_path / "empty"], tmp_path / "rep2", runs=False)
    assert not (tmp_path / "rep2").exists()
    # unfinished studies: reported as far as they ran, each with a note
    shutil.copytree(tmp_path / "s2", tmp_path / "killed")
    (tmp_path / "killed" / "result.json").unlink()
    md = make_report(
        [tmp_path / "s1", tmp_path / "empty", tmp_path / "killed"], tmp_path / "rep2", runs=False
    ).read_text()
    assert "empty' has no trials yet: not in the report" in md
    assert "killed' is unfinished (no result.json): its row is its best trial so far" in md
    best = min(
        (t for t in StudyStore(tmp_path / "killed").trials() if t["fidelity"] == "low"),
        key=lambda t: t["J"],
    )
    assert f"(seed 2) (unfinished) | low | - +- - | - | {best['J']:.4f} |" in md


@pytest.mark.parametrize("method", ["vanilla", "saasbo-map"])
def test_refit_schedule_holds_hyperparameters_between_fits(method):
    import torch

    from twin_cosim.tuning.surrogates import make_surrogate

    problem = SyntheticProblem(fail_above=1.0)
    X = latin_hypercube(25, 12, 1)
    y = -np.log([problem.evaluate(x, "low")["L"] for x in X])
    y = torch.tensor((y - y.mean()) / y.std(ddof=1)).unsqueeze(-1)
    X = torch.tensor(X)
    s = make_surrogate(method, refit_every=3)
    s.fit(X[:20], y[:20])
    ls = s.lengthscales()
    s.fit(X[:22], y[:22])
    assert not s.last.full_fit
    np.testing.assert_array_equal(s.lengthscales(), ls)  # held...
    assert s.model.train_inputs[0].shape[-2] == 22  # ...on the new data
    post = s.model.posterior(X[21:22]).mean.detach().numpy().reshape(-1)
    assert abs(post.mean() - float(y[21])) < 1e-2  # the GP interpolates the new point
    s.fit(X[:23], y[:23])
    s.fit(X, y)
    assert s.last.full_fit


def _synthetic_training(n: int, outputs: int = 1):
    import torch

    problem = SyntheticProblem(fail_above=1.0)
    X = latin_hypercube(n, 12, 1)
    y = -np.log([problem.evaluate(x, "low")["L"] for x in X])
    columns = [y, X[:, 0] + X[:, 1] ** 2, np.sin(6 * X[:, 2])][:outputs]
    Y = np.stack([(c - c.mean()) / c.std(ddof=1) for c in columns], axis=-1)
    return torch.tensor(X), torch.tensor(Y)


def test_a_batched_gp_is_each_output_fitted_alone():
    """A constraint GP (an output and hyperparameters per constraint) takes the
    hyperparameters each output's own fit finds: its posterior is the single-output GPs'
    to 1e-9. (``vanilla``'s batched GP shares its kernel: one fit, as before.)"""
    import torch

    from twin_cosim.tuning.surrogates import make_surrogate

    X, Y = _synthetic_training(30, outputs=3)
    batched = make_surrogate("gp")
    batched.fit(X, Y, seed=4)
    test = torch.tensor(latin_hypercube(7, 12, 2))
    post = batched.model.posterior(test)
    for j in range(3):
        one = make_surrogate("gp")
        one.fit(X, Y[:, j : j + 1], seed=4)
        alone = one.model.posterior(test)
        with torch.no_grad():
            np.testing.assert_allclose(post.mean[:, j], alone.mean[:, 0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(post.variance[:, j], alone.variance[:, 0], rtol=0, atol=1e-9)
    # the outputs are not one fit: the three lengthscale vectors differ
    ls = batched.model.covar_module.state_dict()
    raw = next(v for k, v in ls.items() if k.endswith("raw_lengthscale"))
    assert raw.shape[0] == 3 and not torch.allclose(raw[0], raw[1])


def _counting(monkeypatch, owner, name: str) -> list:
    """Patch ``owner.name`` to note each call in the returned list."""
    calls, method = [], getattr(owner, name)

    def counted(self, *args, **kwargs):
        calls.append(1)
        return method(self, *args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_a_hyperparameter_fit_stops_at_its_iteration_cap(monkeypatch):
    """``gp``'s fits stop at ``fit_maxiter`` L-BFGS-B iterations, and a fit stopped there
    is done: BoTorch does not retry it from the priors."""
    import torch
    from gpytorch.mlls import ExactMarginalLogLikelihood

    from twin_cosim.tuning.surrogates import DimensionScaledGP

    assert DimensionScaledGP.fit_maxiter == 300
    X, Y = _synthetic_training(60)
    calls = _counting(monkeypatch, ExactMarginalLogLikelihood, "forward")

    def fitted(cap):
        gp = DimensionScaledGP()
        gp.fit_maxiter = cap
        calls.clear()
        model = gp.fit(X, Y, seed=3)
        evaluations = len(calls)
        model.train()
        with torch.no_grad():
            out = model(*model.train_inputs)
            mll = ExactMarginalLogLikelihood(model.likelihood, model)(out, model.train_targets)
        return evaluations, float(mll), gp.last.full_fit

    free, free_mll, _ = fitted(None)
    capped, capped_mll, full = fitted(3)
    assert full and capped <= 3 * 20 < free  # 3 iterations of at most 20 line-search steps
    assert capped_mll < free_mll - 1e-3  # it stopped short, and kept what it had


def test_the_acquisition_tolerance_keeps_the_candidate(monkeypatch):
    """Proposals stop at ``ACQ_FTOL`` (relative change of log EI an iteration): the same
    candidate as at scipy's default tolerance, to 0.02 in [0, 1]^d, in fewer evaluations."""
    import torch

    from twin_cosim.tuning import acquisition
    from twin_cosim.tuning.surrogates import make_surrogate

    X, Y = _synthetic_training(40)
    gp = make_surrogate("gp")
    gp.fit(X, Y, seed=2)
    pending = torch.tensor(latin_hypercube(2, 12, 5))
    calls = _counting(monkeypatch, type(gp.model), "posterior")

    def proposed(ftol):
        monkeypatch.setattr(acquisition, "ACQ_FTOL", ftol)
        calls.clear()
        x = acquisition.propose(gp.model, float(Y.max()), 12, pending, seed=7)
        return x.numpy(), len(calls)

    ours, n_ours = proposed(acquisition.ACQ_FTOL)
    scipys, n_scipy = proposed(2.220446049250313e-09)  # scipy's factr 1e7 times eps
    assert np.abs(ours - scipys).max() < 0.02
    assert n_ours < n_scipy


def test_the_constrained_acquisition_samples_each_models_posterior():
    """The objective's GP and the constraints' (a batched GP) are sampled model by model:
    the moments are each model's own posterior's, exactly, at q = 2 (a candidate and a
    pending point), and so are the QMC samples'. (BoTorch 0.18's ``ModelListGP`` over a
    batched member gives point 0's variance of output 2 as point 1's of output 1.)"""
    import torch

    from twin_cosim.tuning.acquisition import _model_list, _sampler
    from twin_cosim.tuning.surrogates import make_surrogate

    X, Y = _synthetic_training(30, outputs=3)
    objective, constraint = make_surrogate("gp"), make_surrogate("gp")
    objective.fit(X, Y[:, :1])
    constraint.fit(X, Y[:, 1:])
    models = _model_list(objective.model, [(constraint.model, [0.0, 0.0])])
    test = torch.tensor(latin_hypercube(4, 12, 3)).reshape(2, 2, 12)  # 2 batches of q = 2
    with torch.no_grad():
        own = [objective.model.posterior(test), constraint.model.posterior(test)]
        mean = torch.cat([p.mean for p in own], dim=-1)
        variance = torch.cat([p.variance for p in own], dim=-1)
        listed = models.posterior(test)
        np.testing.assert_array_equal(listed.mean, mean)
        np.testing.assert_array_equal(listed.variance, variance)
        samples = _sampler(models, 4096, seed=0)(listed)
    assert samples.shape == (4096, 2, 2, 3)
    np.testing.assert_allclose(samples.mean(0), mean, rtol=0, atol=0.01)
    np.testing.assert_allclose(samples.var(0), variance, rtol=0.02)
    # the objective's samples are independent of the constraints', as in the posterior
    flat = samples.reshape(4096, 2 * 2, 3)
    for point in range(4):
        corr = np.corrcoef(flat[:, point].T.numpy())[0, 1:]  # objective against each
        assert np.abs(corr).max() < 0.05, (point, corr)


def test_auto_refit_schedule_refits_every_fit_below_100_points():
    from twin_cosim.tuning.surrogates import full_fit_due

    def fulls(n0: int, calls: int, k: int | str = "auto") -> list[int]:
        """Which of ``calls`` fits, one more point each from n0, are full ones."""
        fitted_on, held, out = None, 0, []
        for n in range(n0, n0 + calls):
            if full_fit_due(fitted_on, held, k):
                fitted_on, held = n, 0
                out.append(n)
            else:
                held += 1
        return out

    assert fulls(10, 30) == list(range(10, 40))  # every fit below 100 points
    assert fulls(95, 20) == [95, 96, 97, 98, 99, 100, 110]  # every 10th from there
    assert fulls(10, 30, k=10) == [10, 20, 30]  # an explicit K is every K-th at any size
    assert StudySettings().refit_every == "auto"
    with pytest.raises(InputError, match=r"refit_every must be 'auto' or an"):
        StudySettings(refit_every="sometimes")


def test_cost_with_the_maximum_and_the_cpu_time_term():
    from twin_cosim.controller.run_config import RunConfig
    from twin_cosim.tuning.objective import TwinProblem, objective

    ref = {"status": "ok", "L": 2.0, "L_max": 4.0, "S": 1.0}
    half_max = {**ref, "L_max": 2.0}
    # J = 0.8 (0.5 L/L_ref + 0.5 e_max/e_max_ref) + 0.2 S/S_ref
    assert objective(half_max, ref, 0.8) == pytest.approx(0.8 * 0.75 + 0.2, abs=1e-12)
    assert objective({**ref, "L": 1.0}, {**ref}, 0.8) == pytest.approx(0.8 * 0.75 + 0.2)
    plain = {k: v for k, v in ref.items() if k != "L_max"}
    assert objective({**plain, "L": 1.0}, plain, 0.8) == pytest.approx(0.8 * 0.5 + 0.2)
    problem = TwinProblem(task=RunConfig(stop_time=0.3), cost="tracking-max", time_term="cpu")
    problem.check(("ideal",))
    m = problem.evaluate(problem.reference_x(), "ideal")
    assert m["status"] == "ok" and m["L_max"] == m["error_max_mm"] > 0.5
    assert m["S"] == m["solve_cpu_ms"] and 0.05 < m["S"] < 5.0  # a 0.3 ms solve, on CPU
    with pytest.raises(InputError, match="unknown time term 'wall'"):
        TwinProblem(task=RunConfig(), time_term="wall").check(("ideal",))


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--workers", "2"], "--workers 2 contradicts --preset paper (--workers 1); drop one"),
        # the README: a flag that contradicts the preset is refused; the budget is part of it
        (["--init", "3"], "--init 3 contradicts --preset paper (--init 100); drop one"),
        (["--iterations", "5"], "--iterations 5 contradicts --preset paper (--iterations 200)"),
        (["--cost", "tracking"], "--cost tracking contradicts --preset paper (--cost mpc)"),
    ],
)
def test_a_flag_that_contradicts_the_preset_is_refused(tmp_path, capsys, flags, message):
    rc = main(["tune", "--preset", "paper", *flags, "--study", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and not (tmp_path / "x").exists()
    assert err.count("\n") == 1 and message in err


def test_preset_paper_is_the_papers_settings(tmp_path, monkeypatch):
    """The preset is the library's (``StudySettings.preset``); the CLI maps the flag."""
    from twin_cosim import tuning
    from twin_cosim.tuning.study import PRESETS

    s = StudySettings.preset("paper")
    assert (s.method, s.nuts_warmup, s.nuts_samples, s.nuts_thinning) == ("saasbo", 1024, 1024, 16)
    assert (s.fidelity, s.workers, s.n_init, s.iterations) == ("ideal", 1, 100, 200)
    assert PRESETS["paper"].problem == {"cost": "mpc"}
    assert StudySettings.preset("paper", n_init=100, seed=3).seed == 3  # agrees, or beside it
    # the library speaks of its parameters (the CLI says --init 3 ... --preset paper)
    with pytest.raises(InputError, match=r"^n_init 3 contradicts preset paper \(n_init 100\)"):
        StudySettings.preset("paper", n_init=3)
    seen = {}

    def run_study(settings, problem, folder, progress):
        seen.update(settings=settings, problem=problem)
        return {"trials": 0, "failed": 0, "stopped_early": False, "best": None}

    monkeypatch.setattr(tuning, "run_study", run_study)
    args = ["tune", "--preset", "paper", "--init", "100", "--seed", "3", "--stop-time", "0.2",
            "--study", str(tmp_path / "paper"), "--quiet", "--mpc-latency", "0"]  # fmt: skip
    assert main(args) == 0
    assert seen["settings"] == StudySettings.preset("paper", seed=3)
    assert seen["problem"].cost == "mpc"


def test_robust_trials_run_on_the_perturbed_twins(tmp_path):
    """tune --robust N: a trial's metrics are the mean over N perturbed twins (the ones
    `robustness` draws from the same seed), the worst with --robust-stat worst."""
    from twin_cosim.controller.closed_loop import simulate
    from twin_cosim.controller.run_config import RunConfig
    from twin_cosim.tuning.objective import Fidelity, TwinProblem
    from twin_cosim.tuning.robustness import perturbed_twins
    from twin_cosim.twin.friction import FrictionParams
    from twin_cosim.twin.twin_config import TwinConfig

    twin = TwinConfig(friction=FrictionParams(), delay=0.004)
    fid = (Fidelity("high", "pinocchio", twin),)
    task = RunConfig(stop_time=0.2)
    mean = TwinProblem(task=task, fidelities=fid, robust=2, robust_seed=5)
    worst = TwinProblem(task=task, fidelities=fid, robust=2, robust_seed=5, robust_stat="worst")
    mean.check()
    x = mean.reference_x()
    m, w = mean.evaluate(x, "high"), worst.evaluate(x, "high")
    each = [
        simulate(t.run_config(mean.config(mean.space.params(x), "high")), progress=False)
        for t in perturbed_twins(twin, 2, 5)
    ]
    errors = [r.summary["tracking_error_mm"]["mean"] for r in each]
    assert m["status"] == "ok" and m["robust_error_mean_mm"] == pytest.approx(errors, rel=1e-12)
    assert m["error_mean_mm"] == pytest.approx(np.mean(errors), rel=1e-12)
    assert w["error_mean_mm"] == pytest.approx(max(errors), rel=1e-12)
    assert abs(errors[0] - errors[1]) > 1e-3  # the twins differ
    with pytest.raises(InputError, match="--robust draws the payload"):
        TwinProblem(task=RunConfig(payload_mass=1.0), fidelities=fid, robust=2).check()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        # drawing 1e9 twins ran out of memory (29.8 GiB)
        (["--robust", "1000000000"], "--robust must be an integer in [0, 100] perturbed twins"),
        (["--robust", "-1"], "--robust must be an integer in [0, 100] perturbed twins, got -1"),
        # tune has no --ranges: what the user can do instead
        (["--robust", "2", "--fidelity", "ideal"],
         "the ideal-fidelity twin by x0.5-x2, and that twin has none; tune on the realistic "
         "twin (--fidelity high or low-high), or drop --robust"),
    ],
)  # fmt: skip
def test_robust_is_checked_before_anything_is_measured_or_written(tmp_path, capsys, flags, message):
    rc = main(["tune", *flags, "--study", str(tmp_path / "s")])
    out, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert "ranges" not in err
    assert not out and list(tmp_path.iterdir()) == []  # no latency measured, nothing written


def test_raw_points_are_evaluated_in_chunks_that_bound_memory_not_the_candidate(monkeypatch):
    import math

    import torch
    from botorch.models.fully_bayesian import SaasFullyBayesianSingleTaskGP

    import twin_cosim.tuning.acquisition as acquisition

    # The paper's 64 NUTS draws at n = 240: unchunked, 256 raw points peaked at 8.1 GB
    # (bench/bench_propose_memory.py); chunks of 8 keep one chunk's covariances at 256 MB.
    assert acquisition.init_batch_limit(64, 240, 256) == 8
    assert 8 * 64 * 8 * 241**2 <= acquisition.CHUNK_BYTES < 8 * 64 * 9 * 241**2
    assert acquisition.init_batch_limit(1, 300, 256) == 256  # one GP: never chunked
    assert acquisition.init_batch_limit(64, 5000, 256) == 1
    assert acquisition.init_batch_limit(8, 300, 256, pending=2) == 43

    g = torch.Generator().manual_seed(0)
    X = torch.rand(40, 12, generator=g, dtype=torch.double)
    y = torch.randn(40, 1, generator=g, dtype=torch.double)
    model = SaasFullyBayesianSingleTaskGP(X, y, train_Yvar=torch.full_like(y, 1e-4))
    model.load_mcmc_samples(
        {
            "lengthscale": torch.rand(16, 12, generator=g, dtype=torch.double) + 0.5,
            "outputscale": torch.ones(16, dtype=torch.double),
            "mean": torch.zeros(16, dtype=torch.double),
            "noise": torch.full((16,), 1e-4, dtype=torch.double),
        }
    )
    model.eval()
    import botorch.optim

    seen = []
    real = botorch.optim.optimize_acqf

    def spy(*args, **kwargs):
        seen.append(kwargs["options"]["init_batch_limit"])
        return real(*args, **kwargs)

    monkeypatch.setattr(botorch.optim, "optimize_acqf", spy)
    monkeypatch.setattr(acquisition, "CHUNK_BYTES", 8 * 16 * 41**2 * 5)  # chunks of 5
    chunked = acquisition.propose(model, float(y.max()), 12, seed=3, raw_samples=64)
    monkeypatch.setattr(acquisition, "CHUNK_BYTES", math.inf)
    whole = acquisition.propose(model, float(y.max()), 12, seed=3, raw_samples=64)
    assert seen == [5, 64]
    assert torch.equal(chunked, whole)


def test_best_cost_plot_has_one_entry_per_study_and_takes_any_fidelity(tmp_path, monkeypatch):
    import twin_cosim.tuning.report as report

    run_study(tmp_path, "ideal", fidelity="ideal", n_init=4, iterations=1)  # was a ValueError
    run_study(tmp_path, "two", fidelity="low-high", n_init=6, iterations=4, promote_after=1)
    legends = []
    monkeypatch.setattr(report, "add_legend", lambda ax: legends.append(
        ax.get_legend_handles_labels()[1]))  # fmt: skip
    report.make_report([tmp_path / "ideal", tmp_path / "two"], tmp_path / "rep", runs=False)
    fids = {t["fidelity"] for t in StudyStore(tmp_path / "two").trials()}
    assert fids == {"low", "high"}  # two fidelities, still one entry
    assert legends[0] == [
        "gp, 4+1, ideal (seed 1) [ideal]",
        "gp, 6+4, low-high (seed 1) [low/high]",
    ]


def test_report_refuses_a_study_json_without_a_setting_before_writing(tmp_path):
    from twin_cosim.tuning.report import make_report

    run_study(tmp_path, "a", n_init=4, iterations=1)
    run_study(tmp_path, "b", n_init=4, iterations=1)
    study_json = tmp_path / "b" / "study.json"
    settings = json.loads(study_json.read_text())
    del settings["workers"]  # an edited or truncated file: was a KeyError, after 3 plots
    study_json.write_text(json.dumps(settings))
    with pytest.raises(StudyError, match=r"b' is corrupt: study.json: workers must be"):
        make_report([tmp_path / "a", tmp_path / "b"], tmp_path / "rep", runs=False)
    assert not (tmp_path / "rep").exists()


def _archive(folder):
    """The study's trial log stored as bench/results stores it (gzip -9 -n)."""
    import gzip

    log = folder / "trials.jsonl"
    (folder / "trials.jsonl.gz").write_bytes(gzip.compress(log.read_bytes(), 9, mtime=0))
    log.unlink()


def _synthetic_study(folder):
    args = ["tune", "--problem", "synthetic", "--method", "vanilla", "--fidelity", "low",
            "--init", "6", "--iterations", "2", "--workers", "1", "--quiet"]  # fmt: skip
    assert main([*args, "--study", str(folder)]) == 0


def test_an_archived_study_reads_and_reports_as_its_plain_copy(tmp_path, capsys):
    from twin_cosim.tuning.report import make_report

    _synthetic_study(tmp_path / "plain")
    (tmp_path / "plain" / "result.json").unlink()  # unfinished: its row comes from the trials
    with open(tmp_path / "plain" / "trials.jsonl", "a") as f:
        f.write('{"key": "bo:9", "J"')  # killed mid-write: dropped from both, same rule
    shutil.copytree(tmp_path / "plain", tmp_path / "arch")
    _archive(tmp_path / "arch")
    plain, arch = StudyStore.open(tmp_path / "plain"), StudyStore.open(tmp_path / "arch")
    assert arch.archived and not plain.archived
    assert arch.trials() == plain.trials() and len(plain.trials()) == 9
    md = {n: make_report([tmp_path / n], tmp_path / f"rep-{n}", runs=False).read_text()
          for n in ("plain", "arch")}  # fmt: skip
    table = {n: [x for x in md[n].splitlines() if x.startswith("| ")] for n in md}
    assert table["arch"] == table["plain"] and "(unfinished) | low |" in table["plain"][2]
    # the note on the unfinished study says how to resume an archive: gunzip first
    assert f"gunzip {tmp_path / 'arch' / 'trials.jsonl.gz'}, then tune --resume" in md["arch"]
    # an archive that is not whole, or holds a line that is not JSON, is corruption
    gz = tmp_path / "arch" / "trials.jsonl.gz"
    gz.write_bytes(gz.read_bytes()[:-20])
    with pytest.raises(StudyError, match=r"corrupt: trials\.jsonl\.gz is not a whole gzip file"):
        StudyStore.open(tmp_path / "arch")
    (tmp_path / "arch" / "trials.jsonl").write_text('{"key": "a"}\nnot json\n{"key": "b"}\n')
    gz.unlink()
    _archive(tmp_path / "arch")
    with pytest.raises(StudyError, match=r"corrupt: trials\.jsonl\.gz line 2 is not JSON"):
        StudyStore.open(tmp_path / "arch")


def test_an_archived_study_is_not_resumed_and_two_logs_are_refused(tmp_path, capsys):
    study = tmp_path / "s"
    _synthetic_study(study)
    _archive(study)
    before = sorted(p.name for p in study.iterdir())
    gz = (study / "trials.jsonl.gz").read_bytes()
    capsys.readouterr()
    assert main(["tune", "--resume", str(study), "--quiet"]) == 2
    assert capsys.readouterr().err == (
        f"twin-cosim tune: error: study {str(study)!r} is archived (trials.jsonl.gz) and "
        f"read-only; gunzip {study / 'trials.jsonl.gz'} to resume it\n"
    )
    # nothing written: no lock file, no new trials.jsonl, the archive as it was
    assert sorted(p.name for p in study.iterdir()) == before
    assert (study / "trials.jsonl.gz").read_bytes() == gz
    with pytest.raises(StudyError, match="archived"):
        StudyStore.open(study).append({"key": "x"})
    assert not (study / "trials.jsonl").exists()
    # both logs: neither is taken for the study's, by resume or report
    (study / "trials.jsonl").write_text("")
    assert main(["tune", "--resume", str(study), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "holds both trials.jsonl and trials.jsonl.gz: ambiguous" in err
    assert err.count("\n") == 1
    assert main(["report", str(study), "--no-runs", "--out", str(tmp_path / "rep")]) == 2
    assert "ambiguous" in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()


JAX_CACHE_PROBE = """
import jax, jax.numpy as jnp
from twin_cosim.tuning.runtime import use_jax_compilation_cache
print(use_jax_compilation_cache())
jax.jit(lambda x: 2.0 * x)(jnp.ones(3)).block_until_ready()
"""


@pytest.mark.parametrize(
    ("env", "folder"),
    [
        ({"JAX_COMPILATION_CACHE_DIR": "{tmp}/mine"}, "{tmp}/mine"),
        ({"XDG_CACHE_HOME": "{tmp}/home"}, "{tmp}/home/twin-cosim/jax"),
        ({"JAX_ENABLE_COMPILATION_CACHE": "false", "XDG_CACHE_HOME": "{tmp}/home"}, None),
    ],
)
def test_jax_keeps_what_it_compiles_where_the_user_says(tmp_path, env, folder):
    """The cache is the user's own folder, else the user cache; however quick a program
    is to compile, it is kept; turned off, nothing is written."""
    env = {k: v.format(tmp=tmp_path) for k, v in env.items()}
    base = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    out = subprocess.run(
        [sys.executable, "-c", JAX_CACHE_PROBE], env={**base, **env},
        capture_output=True, text=True, timeout=120, check=True,
    ).stdout.split()  # fmt: skip
    if folder is None:
        assert out == ["None"] and not (tmp_path / "home").exists()
    else:
        folder = folder.format(tmp=tmp_path)
        assert out == [folder]
        assert any(p.name.endswith("-cache") for p in Path(folder).iterdir())

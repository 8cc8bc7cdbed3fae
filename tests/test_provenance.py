"""best_params.toml's [provenance] (written by a study) and the deploy gate that reads it."""

import json
import re
from dataclasses import replace
from datetime import datetime

import numpy as np
import pytest

from twin_cosim.cli import main
from twin_cosim.controller.params import (
    MpcParams,
    ParamsError,
    load_params,
    load_params_with_provenance,
    portable,
)
from twin_cosim.controller.provenance import RETUNE, SATURATED_MAX, check_provenance, recorded_task
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.tuning import StudySettings, TwinProblem, run_study
from twin_cosim.tuning.objective import FIDELITIES
from twin_cosim.tuning.study import Study
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import TwinConfig
from twin_cosim.twin.versions import versions

STOP = 0.5  # simulated seconds per trial: a 3-trial study takes ~3 s here
TASK = RunConfig(stop_time=STOP)


def tiny_study(folder, fidelity: str) -> tuple[dict, TwinProblem]:
    """The reference and 2 Latin-hypercube trials, no BO: the study's end as in a full one."""
    settings = StudySettings(
        method="vanilla", n_init=2, iterations=0, workers=2, seed=0, fidelity=fidelity
    )
    problem = TwinProblem(task=TASK)
    return run_study(settings, problem, folder), problem


@pytest.fixture(scope="module")
def high(tmp_path_factory):
    folder = tmp_path_factory.mktemp("prov") / "high"
    result, problem = tiny_study(folder, "high")
    return folder, result, problem


@pytest.fixture
def prov(high):
    """A fresh copy of the high-fidelity study's provenance, to spoil."""
    return load_params_with_provenance(high[0] / "best_params.toml")[1]


def test_best_params_carries_its_provenance(high):
    folder, result, problem = high
    path = folder / "best_params.toml"
    params, prov = load_params_with_provenance(path)
    best = result["best"]
    assert best["fidelity"] == "high" and best["status"] == "ok"
    # The values are those of the best trial, at the top level as before.
    assert load_params(path) == params == problem.space.params(np.array(best["x"]))
    np.testing.assert_allclose(params.theta(), best["theta"], rtol=1e-12)
    assert prov["study"] == str(folder.resolve())
    assert (prov["trial"], prov["fidelity"], prov["J"]) == (best["index"], "high", best["J"])
    assert prov["theta"] == params.theta().tolist()
    high_twin = FIDELITIES["high"]
    assert prov["plant"] == high_twin.plant
    assert TwinConfig.from_dict(prov["twin"]) == high_twin.twin
    assert prov["task"] == portable(problem.describe()["task"])
    assert RunConfig.from_dict(prov["task"]) == TASK
    m = prov["metrics"]
    for k in ("status", "outcome", "error_mean_mm", "error_max_mm", "iterations"):
        assert m[k] == best["metrics"][k]
    # the objective records the saturated share of every trial
    assert m["saturated_fraction"] == best["metrics"]["saturated_fraction"]
    assert 0.0 <= m["saturated_fraction"] <= 1.0 and m["saturated_from"] == "trial"
    assert prov["versions"] == versions()
    assert datetime.fromisoformat(prov["written"]).tzinfo is not None
    # The file is TOML a person can read: the twin as a twin file's tables.
    text = path.read_text()
    assert "\n[provenance]\n" in text and "\n[provenance.twin.delay]\nseconds = 0.004\n" in text


def test_a_trial_stored_without_its_saturation_gets_it_from_one_rerun(high):
    """A study stored before the objective recorded ``saturated_fraction`` (resumed, or
    finished again): the provenance re-runs the best parameters at the trial's fidelity,
    and the deterministic twin gives the share the trial itself would have recorded."""
    from twin_cosim.tuning.store import StudyStore

    folder, result, problem = high
    settings = StudySettings(method="vanilla", n_init=2, iterations=0, workers=2, seed=0)
    study = Study(replace(settings, fidelity="high"), problem, StudyStore.open(folder), None)
    best = next(t for t in study.trials if t["index"] == result["best"]["index"])
    recorded = best["metrics"].pop("saturated_fraction")
    params = problem.space.params(np.array(best["x"]))
    m = study.provenance(best, params)["metrics"]
    assert m["saturated_from"] == "rerun"
    assert m["saturated_fraction"] == pytest.approx(recorded, abs=1e-12)
    assert m["status"] == best["metrics"]["status"]  # an ok re-run leaves the verdict


def test_run_params_reads_the_tuned_file(high, tmp_path):
    path = high[0] / "best_params.toml"
    out = tmp_path / "run"
    assert (
        main(["run", "--params", str(path), "--stop-time", "0.2", "--out", str(out), "--quiet"])
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["params"] == load_params(path).to_dict()


def test_recorded_task_is_what_the_study_ran_or_none(prov, tmp_path):
    """deploy's default task: the provenance's task fields, stop time and MPC settings
    (not its threads); None for one that cannot be read or used, which the gate then
    refuses, naming why."""
    prov["task"].update(trajectory="circle", size=0.05, mpc_rate=500.0, payload_mass=2.0)
    prov["task"]["mpc"].update(horizon=30, nthreads=64)
    task = recorded_task(prov)
    assert (task.task.trajectory, task.task.size, task.mpc_rate, task.payload_mass) == (
        "circle", 0.05, 500.0, 2.0)  # fmt: skip
    assert task.mpc.horizon == 30 and task.mpc.nthreads == 1  # the deploying machine's
    assert task.stop_time == STOP and task.mpc_latency == 0.0
    assert task.plant == "pinocchio" and task.twin == TwinConfig()  # the deploy's own
    assert check_provenance(tmp_path / "p.toml", prov, task, force=False) == []
    spoils = [({"size": "x"}, "size"), ({"mpc": {"horizon": 0}}, "horizon"),
              ({"trajectory": "star"}, "star"), ({"center": [1.0]}, "center"),
              ({"mpc": {"warp": 1}}, "warp"), ({"mpc": 3}, "mpc is 3, not a table"),
              ({"mpc": None}, "mpc is null"), ({"size": 10**400}, "size must be a number"),
              ({"duration": 10**400}, "duration"),
              ({"center": [0.1] * 10**5}, " ...)")]  # fmt: skip
    for spoil, named in spoils:
        bad = json.loads(json.dumps(prov))
        bad["task"].update(spoil)
        assert recorded_task(bad) is None, spoil
        with pytest.raises(InputError, match=r"its \[provenance.task\] cannot be read \(") as e:
            check_provenance(tmp_path / "p.toml", bad, RunConfig(stop_time=STOP), force=False)
        assert named in str(e.value) and "\n" not in str(e.value)
    assert recorded_task(None) is None and recorded_task({"task": 3}) is None
    assert recorded_task({"task": {}}) is None  # records nothing of the task


def test_the_gate_compares_the_mpc_settings_and_the_stop_time(prov, tmp_path):
    path = tmp_path / "p.toml"
    other_mpc = replace(TASK, mpc=replace(TASK.mpc, horizon=40, max_iter=2))
    with pytest.raises(InputError, match=re.escape(
        "tuned for another task (mpc.horizon 20 there, 40 here, mpc.max_iter 10 there, 2 here)"
    )):  # fmt: skip
        check_provenance(path, prov, other_mpc, force=False)
    assert check_provenance(path, prov, replace(TASK, stop_time=0.2), force=False) == []
    whole = json.loads(json.dumps(prov))
    del whole["task"]["stop_time"]  # a study of the whole task: it ran its 30 s
    assert check_provenance(path, whole, RunConfig(), force=False) == []
    assert check_provenance(path, {**whole, "task": {**whole["task"], "stop_time": None}},
                            RunConfig(), force=False) == []  # a JSON null: the same  # fmt: skip
    with pytest.raises(InputError, match=re.escape("ran 30 s of the task, this run 1000 s")):
        check_provenance(path, whole, RunConfig(stop_time=1000.0), force=False)
    here = TwinConfig.from_dict({"payload": {"mass": 5.0}})  # a --twin file's payload
    with pytest.raises(InputError, match=re.escape("with a 0 kg payload, this run with 5 kg")):
        check_provenance(path, prov, replace(TASK, twin=here), force=False)
    for longer in (RunConfig(), replace(TASK, stop_time=STOP + 0.1)):
        with pytest.raises(InputError, match=re.escape(
            f"ran {STOP:g} s of the task, this run "
        )):  # fmt: skip
            check_provenance(path, prov, longer, force=False)
        assert len(check_provenance(path, prov, longer, force=True)) == 1


def test_the_study_file_passes_the_gate(high):
    path = high[0] / "best_params.toml"
    params, prov = load_params_with_provenance(path)
    # The task to deploy is the study's: its first 0.5 s (the seed does not count).
    assert check_provenance(path, prov, TASK, force=False, params=params) == []
    assert check_provenance(path, prov, replace(TASK, seed=3), force=True) == []


def spoil_none(p):
    return None


def spoil_ideal_twin(p):
    p["twin"] = {}  # the low fidelity's twin: Pinocchio, no friction, no delay
    p["fidelity"] = "low"
    return p


def spoil_no_delay(p):
    del p["twin"]["delay"]
    return p


def spoil_task(p):
    p["task"]["size"] = 0.2
    p["task"]["mpc_rate"] = 500.0
    return p


def spoil_payload_not_recorded(p):
    del p["task"]["payload_mass"]
    return p


def spoil_no_saturation(p):
    del p["metrics"]["saturated_fraction"]
    return p


def spoil_no_metrics(p):
    del p["metrics"]
    return p


def spoil_diverged(p):
    p["metrics"].update(status="failed", outcome="diverged", reason="joint 2 beyond its limit")
    return p


def spoil_failed(p):
    p["metrics"].update(status="failed", outcome="error")
    p["metrics"].pop("reason", None)
    return p


def spoil_saturated(p):
    p["metrics"]["saturated_fraction"] = 0.05
    return p


def spoil_saturated_nan(p):
    p["metrics"]["saturated_fraction"] = float("nan")
    return p


def spoil_fraction_text(p):
    p["task_fraction"] = "0.33"
    return p


def spoil_fraction_nan(p):
    p["task_fraction"] = float("nan")
    return p


def spoil_twin_payload(p):  # the trial's twin carried 3 kg; this run's carries none
    p["twin"]["payload"] = {"mass": 3.0, "com": [0.0, 0.0, 0.05]}
    return p


def spoil_diverged_on_an_ideal_twin(p):
    return spoil_diverged(spoil_ideal_twin(p))


# (spoil, what the message says, whether --force deploys it anyway)
GATE = [
    (spoil_none, "it has no [provenance]: it was not written by a study", True),
    (spoil_ideal_twin, "fidelity 'low' ran on a twin without friction or delay", True),
    (spoil_no_delay, "ran on a twin without delay: an ideal-twin result does not transfer", True),
    (
        spoil_task,
        "tuned for another task (size 0.2 there, 0.1 here, mpc_rate 500.0 there, 250.0 here)",
        True,
    ),
    (spoil_payload_not_recorded, "payload_mass not recorded there, 0.0 here", True),
    (spoil_no_saturation, "no saturated_fraction: the saturation cannot be checked", True),
    (spoil_no_metrics, "has no metrics: the twin run cannot be checked", True),
    (spoil_diverged, "diverged: joint 2 beyond its limit", False),
    (spoil_failed, "failed (status 'failed')", False),
    (spoil_saturated, "saturated the torque in 5.0% of the control periods (at most 1%)", False),
    (spoil_saturated_nan, "saturated the torque in nan%", False),
    (spoil_diverged_on_an_ideal_twin, "diverged", False),
    (spoil_fraction_text, "its task_fraction '0.33' is not a number", True),
    (spoil_fraction_nan, "ran the first nan% of the task only", True),
    (spoil_twin_payload, "ran with a 3 kg payload, this run with 0 kg (a twin file's", True),
]


@pytest.mark.parametrize(
    ("spoil", "message", "forceable"), GATE, ids=lambda v: getattr(v, "__name__", "")
)
def test_gate(prov, tmp_path, spoil, message, forceable):
    path = tmp_path / "p.toml"
    spoilt = spoil(prov)
    task = TASK  # the study's own (its first 0.5 s)
    with pytest.raises(InputError, match=re.escape(message)) as e:
        check_provenance(path, spoilt, task, force=False)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"params file {str(path)!r}: ")
    if forceable:
        assert text.endswith(RETUNE)
        warnings = check_provenance(path, spoilt, task, force=True)
        assert len(warnings) == 1 and message in warnings[0]
        assert warnings[0].endswith("(deployed anyway: --force)")
    else:
        assert "--force does not deploy" in text
        with pytest.raises(InputError, match=re.escape(message)):
            check_provenance(path, spoilt, task, force=True)


def test_gate_reports_every_forceable_reason(prov, tmp_path):
    spoilt = spoil_no_saturation(spoil_ideal_twin(prov))
    task = TASK.with_fields(plane="yz", tilt_deg=10.0)
    with pytest.raises(InputError) as e:
        check_provenance(tmp_path / "p.toml", spoilt, task, force=False)
    for what in ("saturated_fraction", "without friction or delay", "plane 'xy' there, 'yz' here"):
        assert what in str(e.value)
    assert len(check_provenance(tmp_path / "p.toml", spoilt, task, force=True)) == 3


def test_gate_saturation_bound_is_inclusive(prov, tmp_path):
    prov["metrics"]["saturated_fraction"] = SATURATED_MAX
    assert check_provenance(tmp_path / "p.toml", prov, TASK, force=False) == []


def test_gate_refuses_values_edited_after_the_study(high, tmp_path):
    params, prov = load_params_with_provenance(high[0] / "best_params.toml")
    edited = tmp_path / "edited.toml"
    replace(params, Kp=params.Kp * 2).save(edited, prov)
    p2, prov2 = load_params_with_provenance(edited)
    with pytest.raises(InputError, match=r"its values are not those of trial \d+"):
        check_provenance(edited, prov2, TASK, force=False, params=p2)
    assert len(check_provenance(edited, prov2, TASK, force=True, params=p2)) == 1


def test_an_ideal_twin_study_is_refused_unless_forced(tmp_path):
    tiny_study(tmp_path / "ideal", "ideal")
    path = tmp_path / "ideal" / "best_params.toml"
    params, prov = load_params_with_provenance(path)
    assert prov["fidelity"] == "ideal" and prov["twin"] == {} and prov["plant"] == "pinocchio"
    with pytest.raises(InputError, match="an ideal-twin result does not transfer"):
        check_provenance(path, prov, TASK, force=False, params=params)
    assert len(check_provenance(path, prov, TASK, force=True, params=params)) == 1


def test_a_low_fidelity_study_ran_part_of_the_task_and_is_refused_unless_forced(tmp_path):
    tiny_study(tmp_path / "low", "low")
    path = tmp_path / "low" / "best_params.toml"
    params, prov = load_params_with_provenance(path)
    assert prov["fidelity"] == "low" and "friction" in prov["twin"]  # the realistic twin
    assert prov["task_fraction"] == pytest.approx(1 / 3)
    with pytest.raises(InputError, match="ran the first 33% of the task only"):
        check_provenance(path, prov, TASK, force=False, params=params)
    assert len(check_provenance(path, prov, TASK, force=True, params=params)) == 1


@pytest.mark.parametrize("suffix", [".toml", ".yaml", ".json"])
def test_provenance_round_trip_is_exact(prov, tmp_path, suffix):
    p = MpcParams(w_pos=4.1e4, Kp=28.7, Kp_c=(7.8, 6.5, 89.2))
    prov["odd"] = {"key with space": 'quote " and \\ and \x7f and é', "inf": float("inf")}
    path = tmp_path / f"params{suffix}"
    p.save(path, prov)
    assert load_params_with_provenance(path) == (p, prov)
    assert load_params(path) == p


def test_save_leaves_none_out(tmp_path):
    path = tmp_path / "p.toml"
    MpcParams().save(path, {"trial": 1, "task": {"integrator": None, "stop_time": None}})
    assert load_params_with_provenance(path)[1] == {"trial": 1, "task": {}}
    with pytest.raises(ParamsError, match=r"provenance.l\[1\]: None cannot be written"):
        MpcParams().save(path, {"l": [1, None]})


def test_a_file_without_provenance_reads_none(tmp_path):
    path = tmp_path / "p.toml"
    MpcParams(Kp=3.0).save(path)
    assert "provenance" not in path.read_text()
    assert load_params_with_provenance(path) == (MpcParams(Kp=3.0), None)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("Kp = 2.0\nw_poss = 1.0\n[provenance]\ntrial = 1\n", "unknown key 'w_poss'"),
        ("Kp = 2.0\n[provenance]\ntrial = 1\n[extra]\na = 1\n", "unknown key 'extra'"),
        ("Kp = 2.0\nprovenance = 1\n", "provenance must be a table"),
    ],
)
def test_other_unknown_keys_are_still_refused(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    for read in (load_params, load_params_with_provenance):
        with pytest.raises(ParamsError, match=re.escape(message)):
            read(path)


def test_yaml_null_provenance_is_refused(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("Kp: 2.0\nprovenance:\n")
    with pytest.raises(ParamsError, match="provenance must be a table"):
        load_params(path)


class _Diverges:
    """A problem whose re-run diverges (the saturation cannot be trusted)."""

    def simulate(self, params, fidelity, full_task=False):
        from types import SimpleNamespace

        reason = "joint 3 beyond its limit"
        return SimpleNamespace(summary={"status": "diverged", "reason": reason, "exit_code": 3})


def test_a_rerun_that_diverges_marks_the_metrics_failed():
    study = Study.__new__(Study)
    study.problem = _Diverges()
    out = study._saturation_rerun(MpcParams(), "high")
    assert out["status"] == "failed" and out["outcome"] == "diverged"
    assert "joint 3 beyond its limit" in out["reason"]
    assert out["saturated_from"] == "rerun" and out["saturated_fraction"] is None


@pytest.mark.parametrize("command", ["deploy", "robustness"])
def test_a_command_reads_the_parameter_file_once(high, tmp_path, monkeypatch, capsys, command):
    """The CLI reads the file (for the task it was tuned for) and hands what it read to
    the library, which refuses here after its own checks: one read, not one each."""
    import twin_cosim.controller.params as params_module
    import twin_cosim.controller.provenance as provenance_module

    reads = []
    read = params_module.read_params_file

    def counted(path):
        reads.append(str(path))
        return read(path)

    # every read of a parameter file goes through read_params_file
    monkeypatch.setattr(params_module, "read_params_file", counted)
    monkeypatch.setattr(provenance_module, "read_params_file", counted)
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "mine.txt").write_text("not a result folder")
    path = str(high[0] / "best_params.toml")
    args = {
        "deploy": ["deploy", "--params", path, "--out", str(taken), "--center", "2", "0", "0.5"],
        "robustness": ["robustness", "--params", path, "--out", str(taken), "--twins", "1"],
    }[command]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert ("tuned for another task" if command == "deploy" else str(taken)) in err, err
    assert reads == [path]


def test_a_study_says_which_trials_deploys_watchdogs_would_accept(high):
    """result.json's deployable: the trials within every default watchdog bound at the
    final fidelity and the best of them; each trial records its excess over the bounds."""
    from twin_cosim.tuning.store import StudyStore

    folder, result, _ = high
    trials = [t for t in StudyStore.open(folder).trials() if t["fidelity"] == "high"]
    within = [
        t
        for t in trials
        if t["status"] == "ok" and max(t["metrics"]["watchdog_excess"].values()) <= 0
    ]
    assert result["deployable"]["trials"] == len(within)
    reference = next(t for t in trials if t["kind"] == "reference")
    assert reference["metrics"]["watchdog_excess"]["velocity_fraction"] > 0  # the defaults
    # seed 0: the reference too fast, one design trial within every bound, one failed
    assert len(within) == 1 and result["deployable"]["best"]["index"] == within[0]["index"]
    assert result["deployable"]["best"]["J"] == within[0]["J"] < 1.0


def test_the_gate_judges_the_trials_margins_by_deploys_watchdogs(prov, tmp_path):
    from twin_cosim.controller.watchdogs import Watchdogs

    path = tmp_path / "p.toml"
    margins = prov["metrics"]["margins"]
    assert set(margins) >= {"joint_speed_fraction", "joint_position_margin_rad"}  # recorded
    lenient = Watchdogs(velocity_fraction=1.0, max_tracking_error_m=0.5)
    assert check_provenance(path, prov, TASK, force=False, watchdogs=lenient) == []
    fast = json.loads(json.dumps(prov))
    fast["metrics"]["margins"]["joint_speed_fraction"]["wrist_1"] = 1.25
    with pytest.raises(InputError, match=r"went past deploy's watchdogs \(velocity_fraction by 0"):
        check_provenance(path, fast, TASK, force=False, watchdogs=lenient)
    forced = check_provenance(path, fast, TASK, force=True, watchdogs=lenient)
    assert len(forced) == 1 and "velocity_fraction by 0.25" in forced[0]
    for where, bad in (
        ("joint_speed_fraction", "fast"),
        ("joint_speed_fraction", {"wrist_1": True}),  # not a speed of 1
        ("joint_speed_fraction", {}),
        ("saturated_longest_s", "0.1"),
    ):
        spoilt = json.loads(json.dumps(prov))
        spoilt["metrics"]["margins"][where] = bad
        with pytest.raises(InputError, match=r"its \[provenance.metrics.margins\] cannot be read"):
            check_provenance(path, spoilt, TASK, force=False, watchdogs=lenient)
    spoilt = json.loads(json.dumps(prov))
    spoilt["metrics"]["margins"] = [1.0]
    with pytest.raises(InputError, match=r"its \[provenance.metrics.margins\] cannot be read"):
        check_provenance(path, spoilt, TASK, force=False, watchdogs=lenient)
    older = json.loads(json.dumps(prov))
    del older["metrics"]["margins"]  # a study before margins were recorded: the dry run judges
    assert check_provenance(path, older, TASK, force=False, watchdogs=lenient) == []

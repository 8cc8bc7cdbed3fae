"""Outcome constraints: their values, the constrained study (the best feasible trial, not
the best one), their record in best_params.toml and the deploy gate that reads it."""

import json
import math
import re

import pytest

from twin_cosim.cli import main
from twin_cosim.controller.constraints import CLIP, OutcomeConstraints
from twin_cosim.controller.params import load_params_with_provenance
from twin_cosim.controller.provenance import check_provenance
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.tuning import StudySettings, TwinProblem, run_study
from twin_cosim.tuning.environment import RiskSet
from twin_cosim.tuning.objective import SyntheticProblem
from twin_cosim.twin.outcome import InputError

JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")


def margins(speed=0.5, room=1.0, saturated=0.0, turn=0.01):
    return {
        "joint_speed_fraction": {j: speed if j == "wrist_1" else 0.1 for j in JOINTS},
        "joint_position_margin_rad": {j: room if j == "elbow" else 3.0 for j in JOINTS},
        "saturated_longest_s": saturated,
        "tool_rotation_rad": {"max": turn, "end": turn},
    }


def test_values_are_logs_of_quantity_over_bound():
    c = OutcomeConstraints()
    v = c.values(margins(speed=1.16, room=0.03, saturated=0.0, turn=3.14), 3.19)
    assert v["velocity_fraction"] == pytest.approx(math.log(1.16 / 0.9), abs=1e-12)
    assert v["joint_margin_rad"] == pytest.approx(math.log(0.05 / 0.03), abs=1e-12)
    assert v["max_saturated_s"] == -CLIP  # never saturated
    assert v["max_tracking_error_m"] == pytest.approx(math.log(3.19e-3 / 0.02), abs=1e-12)
    assert v["max_tool_rotation_rad"] == pytest.approx(math.log(3.14 / math.radians(5)), 1e-12)
    assert OutcomeConstraints.past(v) == ["velocity_fraction", "joint_margin_rad",
                                          "max_tool_rotation_rad"]  # fmt: skip
    ok = c.values(margins(), 2.0)
    assert OutcomeConstraints.holds(ok) and OutcomeConstraints.past(ok) == []
    # no room left, a NaN: broken; no samples: no values, and not feasible
    assert c.values(margins(room=-0.1), 2.0)["joint_margin_rad"] == CLIP
    assert c.values(margins(speed=float("nan")), 2.0)["velocity_fraction"] == CLIP
    assert c.values(None, None) is None and not OutcomeConstraints.holds(None)


def test_a_task_that_turns_the_tool_adds_its_turn_to_the_bound():
    c = OutcomeConstraints(max_tool_rotation_rad=math.radians(5))
    assert c.values(margins(turn=math.radians(14)), 2.0)["max_tool_rotation_rad"] > 0
    tilted = c.values(margins(turn=math.radians(14)), 2.0, task_turn_rad=math.radians(10))
    assert tilted["max_tool_rotation_rad"] == pytest.approx(math.log(14 / 15), abs=1e-12)


def test_looser_bounds_than_deploys_are_named():
    mine = OutcomeConstraints(Watchdogs(velocity_fraction=1.0, joint_margin_rad=0.01))
    assert mine.looser_than(Watchdogs()) == [
        "velocity_fraction 1 (deploy: 0.9)", "joint_margin_rad 0.01 (deploy: 0.05)"
    ]  # fmt: skip
    assert OutcomeConstraints().looser_than(Watchdogs(velocity_fraction=1.0)) == []
    back = OutcomeConstraints.from_dict(json.loads(json.dumps(mine.to_dict())))
    assert back == mine
    with pytest.raises(InputError, match=r"max_tool_rotation must be in \(0, 180\] degrees"):
        OutcomeConstraints(max_tool_rotation_rad=4.0)


@pytest.mark.heavy
def test_the_constrained_study_finds_the_feasible_optimum_not_the_nominal_one(tmp_path):
    """L's minimum is at x_a = 0.2, outside x_a >= 0.4: the best feasible point is at
    x_a = 0.4, x_b = 0.7, J = 0.6 (L = 1.8 against the reference's 3.6)."""
    settings = StudySettings(n_init=10, iterations=12, fidelity="low", workers=1, seed=1)
    result = run_study(settings, SyntheticProblem(min_x_a=0.4), tmp_path / "c")
    best = result["best"]
    x_a, x_b = best["x"][4], best["x"][8]
    assert 0.4 <= x_a < 0.45 and abs(x_b - 0.7) < 0.05, best["x"]
    assert 0.6 <= best["J"] < 0.63
    c = result["constraints"]
    assert c["reference_broke"] == [] and 0 < c["feasible"] < c["trials"] == 23
    # unconstrained, the same design and budget end at the infeasible optimum
    free = run_study(settings, SyntheticProblem(), tmp_path / "u")["best"]
    assert free["x"][4] < 0.3 and free["J"] < 0.5 and free["metrics"].get("constraints") is None


def test_a_paper_method_with_constraints_is_refused_before_anything_is_written(tmp_path):
    settings = StudySettings(method="saasbo-map", n_init=2, iterations=0, fidelity="high")
    with pytest.raises(InputError, match="method saasbo-map models no outcome constraints"):
        run_study(settings, TwinProblem(task=RunConfig(stop_time=0.2)), tmp_path / "s")
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--method", "saasbo", "--constraints", "on"], "--method saasbo models no constraints"),
        (["--method", "saasbo", "--max-tool-rotation", "10"],
         "--max-tool-rotation: no effect with --method saasbo, which tunes the paper's"),
        (["--constraints", "off", "--watchdogs", "w.toml"],
         "--watchdogs: no effect with --constraints off"),
        (["--max-tool-rotation", "0"], "--max-tool-rotation must be in (0, 180] degrees"),
        (["--problem", "synthetic", "--constraints", "on"],
         "--constraints, --mpc-latency: no effect with --problem synthetic"),
        (["--risk-alpha", "0.9"], "--risk-alpha acts only with --uncertainty"),
        (["--uncertainty", "ranges", "--method", "saasbo"],
         "method saasbo models no environmental inputs"),
        (["--uncertainty", "ranges", "--robust", "4"], "--robust and --uncertainty are two"),
        (["--uncertainty", "ranges", "--risk-alpha", "1.0"], "risk alpha must be in [0, 1)"),
        (["--uncertainty", "nope.toml"], "nope.toml"),
    ],
)  # fmt: skip
def test_tune_refuses_flags_that_cannot_act(tmp_path, capsys, flags, message):
    code = main(["tune", "--study", str(tmp_path / "s"), "--quiet", "--mpc-latency", "0.0005",
                 *flags])  # fmt: skip
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    """A constrained study of the task's first 0.3 s, where the defaults hold a wide
    turn bound (60 degrees) and deploy's watchdogs: the reference and 2 design points."""
    folder = tmp_path_factory.mktemp("c") / "s"
    code = main(["tune", "--study", str(folder), "--quiet", "--fidelity", "high",
                 "--init", "2", "--iterations", "0", "--stop-time", "0.3",
                 "--max-tool-rotation", "60", "--mpc-latency", "0.0005"])  # fmt: skip
    return code, folder


def test_a_constrained_study_records_its_constraints_for_deploy(short_study, tmp_path, capsys):
    code, folder = short_study
    assert code == 0
    result = json.loads((folder / "result.json").read_text())
    c = result["constraints"]
    assert c["bounds"]["max_tool_rotation_rad"] == pytest.approx(math.radians(60), abs=1e-12)
    assert c["bounds"]["watchdogs"]["velocity_fraction"] == 0.9
    assert result["best"]["metrics"]["constraints"]["max_tool_rotation_rad"] <= 0.0
    path = folder / "best_params.toml"
    params, prov = load_params_with_provenance(path)
    assert prov["constraints"] == c["bounds"]
    task = RunConfig(stop_time=0.3)
    assert check_provenance(path, prov, task, False, params=params, watchdogs=Watchdogs()) == []
    # bounds looser than deploy's: refused, and forced through with the reason
    strict = Watchdogs(velocity_fraction=0.5)
    with pytest.raises(InputError, match=re.escape("velocity_fraction 0.9 (deploy: 0.5)")):
        check_provenance(path, prov, task, force=False, params=params, watchdogs=strict)
    del prov["constraints"]
    with pytest.raises(InputError, match="its study did not hold its trials to deploy's"):
        check_provenance(path, prov, task, force=False, params=params, watchdogs=Watchdogs())
    warned = check_provenance(path, prov, task, force=True, params=params, watchdogs=Watchdogs())
    assert any("did not hold its trials" in w for w in warned)


def test_resume_keeps_the_constraints_a_study_began_with(short_study, capsys):
    _, folder = short_study
    code = main(["tune", "--resume", str(folder), "--quiet", "--max-tool-rotation", "10"])
    assert code == 2
    err = capsys.readouterr().err
    assert "a study keeps the constraints and the twin's uncertainty it began" in err


def test_no_trial_within_the_constraints_writes_no_parameters(tmp_path, capsys):
    folder = tmp_path / "s"
    code = main(["tune", "--study", str(folder), "--quiet", "--fidelity", "high",
                 "--init", "2", "--iterations", "0", "--stop-time", "0.3",
                 "--max-tool-rotation", "0.01", "--mpc-latency", "0.0005"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 5, out
    assert "0 of 3 trials at high fidelity held them" in out
    assert "the defaults broke velocity_fraction, max_tool_rotation_rad" in out
    assert not (folder / "best_params.toml").exists()
    assert json.loads((folder / "result.json").read_text())["best"] is None


@pytest.mark.heavy
def test_a_study_of_the_uncertainty_finds_the_robust_point_not_the_nominal_one(tmp_path):
    """L gains 40 w^2 (1 - x_a)^2 with w uniform in [0, 1]: the nominal optimum (w = 0.5)
    is at x_a = 0.47, CVaR-0.75's at 0.69 (over the 8-twin risk set too), the worst
    case's (w = 1) at 0.73; one evaluation per trial. The best x_a of 25 trials, seeds
    0-2: 0.762, 0.665, 0.734 (0.677, 0.791, 0.624 with scipy's L-BFGS-B tolerance in
    the proposals): the robust side, the nominal optimum far outside."""
    settings = StudySettings(n_init=10, iterations=15, fidelity="low", workers=1, seed=0)
    result = run_study(settings, SyntheticProblem(uncertainty=RiskSet()), tmp_path / "r")
    best = result["best"]
    assert 0.6 < best["x"][4] < 0.8, best["x"]
    trials = [json.loads(line) for line in (tmp_path / "r" / "trials.jsonl").open()]
    # one w per trial: the reference at the nominal, the design's from the Sobol
    # sequence, each BO trial's the risk set's twin where its x is likeliest to do worst
    design = [t["w"][0] for t in trials if t["kind"] == "design"]
    assert trials[0]["w"] == [0.5] and len(set(design)) == len(design) == 10
    risk_set = RiskSet().risk_set(0)[:, 0].tolist()
    assert all(t["w"][0] in risk_set for t in trials if t["kind"] == "bo")
    assert best["trial_metrics"] is not None and math.isfinite(best["risk"])
    # checked on 3 twins of the set, the worst of them kept: L grows with w
    assert best["checked_on"]["twins"] == 3 and best["checked_on"]["w"][0] in risk_set
    assert best["checked_on"]["w"][0] >= sorted(risk_set)[-3]


def test_a_study_of_the_uncertainty_runs_each_trial_on_its_own_twin(tmp_path, capsys):
    folder = tmp_path / "u"
    code = main(["tune", "--study", str(folder), "--quiet", "--fidelity", "high",
                 "--init", "3", "--iterations", "1", "--stop-time", "0.3",
                 "--max-tool-rotation", "60", "--uncertainty", "ranges",
                 "--mpc-latency", "0.0005"])  # fmt: skip
    trials = [json.loads(line) for line in (folder / "trials.jsonl").open()]
    ref = trials[0]
    assert ref["w"] == pytest.approx([0.0, 0.5, 0.375, 0.5])  # the nominal twin: 4 ms
    assert "factors" not in ref["metrics"]
    delays = [t["metrics"]["factors"]["delay_s"] for t in trials[1:]]
    assert all(round(d * 500) in (1, 2, 3, 4) for d in delays)
    study = json.loads((folder / "study.json").read_text())
    assert study["problem"]["uncertainty"]["alpha"] == 0.75
    assert code == 0
    out = capsys.readouterr().out
    assert f"(trial {json.loads((folder / 'result.json').read_text())['best']['index']}: " in out
    assert "the best CVaR over the twins' uncertainty" in out and "not among them" not in out
    best = json.loads((folder / "result.json").read_text())["best"]
    # the best CVaR's parameters, re-run on the nominal twin, within the constraints there
    assert "factors" not in best["metrics"] and math.isfinite(best["risk"])
    assert "factors" in best["trial_metrics"]
    assert OutcomeConstraints.holds(best["metrics"]["constraints"])


def test_the_report_tells_constrained_and_uncertain_studies_apart():
    from twin_cosim.tuning.report import method_label

    base = {"method": "gp", "n_init": 100, "iterations": 80, "fidelity": "low-high"}
    problem = {"constraints": OutcomeConstraints().to_dict(), "uncertainty": {"alpha": 0.75}}
    assert method_label({**base, "problem": {"constraints": None}}) == "gp, 100+80, low-high"
    assert method_label({**base, "problem": problem}) == (
        "gp, 100+80, low-high, constrained, uncertainty (CVaR 0.75)"
    )


def test_a_twin_files_uncertainty_is_what_tune_tunes_over(tmp_path, capsys):
    from dataclasses import replace

    from twin_cosim.controller.run_config import realistic_twin
    from twin_cosim.twin.uncertainty import Ranges

    twin = tmp_path / "calibrated.toml"
    known = Ranges(delay_s=(0.004, 0.004))  # a calibration that knows the delay
    twin.write_text(replace(realistic_twin()[1], uncertainty=known).to_toml())
    base = ["tune", "--quiet", "--fidelity", "high", "--init", "2", "--iterations", "0",
            "--stop-time", "0.3", "--mpc-latency", "0.0005", "--twin", str(twin)]  # fmt: skip
    paper = tmp_path / "paper"
    assert main([*base, "--study", str(paper), "--method", "saasbo-map"]) == 2
    err = capsys.readouterr().err
    assert "the twin file's [uncertainty] is tuned over by --method gp or vanilla" in err
    assert "give --uncertainty off" in err and not paper.exists()
    folder = tmp_path / "u"
    code = main([*base, "--study", str(folder), "--max-tool-rotation", "60"])
    assert code == 0, capsys.readouterr()
    study = json.loads((folder / "study.json").read_text())
    assert study["problem"]["uncertainty"]["ranges"] == known.to_dict()
    trials = [json.loads(line) for line in (folder / "trials.jsonl").open()]
    assert {t["metrics"]["factors"]["delay_s"] for t in trials[1:]} == {0.004}

"""``twin-cosim robustness`` and ``tuning.robustness``: the perturbed twins' sampler, the
runs on them, the summary, bad input, Ctrl-C."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from twin_cosim.cli import main
from twin_cosim.controller.closed_loop import simulate
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.controller.task import Task
from twin_cosim.tuning.robustness import (
    DEFAULT_RANGES,
    FACTORS,
    LOG_UNIFORM,
    Ranges,
    load_ranges,
    nominal_twin,
    perturbed_twins,
    report_markdown,
    summarize,
)
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import (
    PayloadParams,
    TwinConfig,
    check_delay_period,
    load_twin_config,
)

BASE = TwinConfig(friction=FrictionParams(), delay=0.004)  # the realistic twin
QUICK = ["--plant", "pinocchio", "--stop-time", "0.5", "--workers", "1", "--quiet"]
ROOT = Path(__file__).resolve().parents[1]


def _unit(name, value, ranges=DEFAULT_RANGES):
    lo, hi = getattr(ranges, name)
    if name in LOG_UNIFORM:
        return np.log(value / lo) / np.log(hi / lo)
    return (value - lo) / (hi - lo)


def test_the_sampler_spans_the_box_one_twin_per_stratum_and_is_reproducible():
    n = 16
    twins = perturbed_twins(BASE, n, seed=3)
    assert [t.name for t in twins] == [f"twin_{i:02d}" for i in range(1, n + 1)]
    for name in ("payload_kg", "friction_scale", "armature_scale"):
        lo, hi = getattr(DEFAULT_RANGES, name)
        values = np.array([t.factors[name] for t in twins])
        assert np.all((values >= lo) & (values <= hi)), name
        # A Latin hypercube: exactly one twin in each of the n strata of the factor
        # (log strata for the scales), so the draws span the whole range.
        strata = np.floor(_unit(name, values) * n).astype(int)
        assert sorted(strata) == list(range(n)), name
    again = perturbed_twins(BASE, n, seed=3)
    assert [t.factors for t in again] == [t.factors for t in twins]
    assert [t.twin for t in again] == [t.twin for t in twins]
    other = perturbed_twins(BASE, n, seed=4)
    assert other[0].factors["payload_kg"] != twins[0].factors["payload_kg"]
    # The scales are log-uniform: as many twins below x1 as above it.
    below = sum(t.factors["friction_scale"] < 1.0 for t in twins)
    assert below == n // 2


def test_the_delay_is_on_the_2ms_grid_and_each_period_count_equally_likely():
    twins = perturbed_twins(BASE, 40, seed=0)
    delays = [t.factors["delay_s"] for t in twins]
    for d, t in zip(delays, twins):
        check_delay_period(d)  # raises off the grid
        assert t.twin.delay == d
    ms = [round(d * 1e3, 9) for d in delays]
    assert {x: ms.count(x) for x in set(ms)} == {2.0: 10, 4.0: 10, 6.0: 10, 8.0: 10}
    fixed = perturbed_twins(BASE, 3, seed=0, ranges=Ranges(delay_s=(0.006, 0.006)))
    assert [t.factors["delay_s"] for t in fixed] == [0.006] * 3


def test_a_perturbed_twin_is_the_base_twin_with_the_factors_applied():
    base_mass = pin.computeTotalMass(RunConfig().robot_description().build().model)
    base = TwinConfig(
        friction=FrictionParams(), delay=0.004, payload=PayloadParams(1.0, (0.0, 0.0, 0.05))
    )
    for t in perturbed_twins(base, 4, seed=1):
        f = t.factors
        config = t.run_config(RunConfig(), params=None)
        model = config.robot_description().build().model
        # The payload is the twin's: the model the plant and the MPC share carries it.
        assert pin.computeTotalMass(model) == pytest.approx(base_mass + f["payload_kg"], abs=1e-12)
        assert t.payload_mass == f["payload_kg"] and t.twin.payload.com == (0.0, 0.0, 0.05)
        assert config.payload_mass == 0.0
        np.testing.assert_allclose(model.armature, np.full(6, 0.1 * f["armature_scale"]))
        s = f["friction_scale"]
        np.testing.assert_allclose(t.twin.friction.viscous, np.array(BASE.friction.viscous) * s)
        np.testing.assert_allclose(t.twin.friction.coulomb, np.array(BASE.friction.coulomb) * s)
        assert t.twin.friction.viscous_scale == BASE.friction.viscous_scale
        assert t.twin.delay == f["delay_s"] and t.twin.noise is None
        # The twin file reads back as the same twin (the run it reproduces).
        assert TwinConfig.from_dict(_toml(t.twin.to_toml())) == t.twin
    with pytest.raises(InputError, match="leave the task's payload at 0"):
        t.run_config(RunConfig(payload_mass=2.0))


def _toml(text):
    import tomllib

    return tomllib.loads(text)


def test_what_cannot_be_drawn_is_refused():
    with pytest.raises(InputError, match="no friction to scale"):
        perturbed_twins(TwinConfig(delay=0.004), 2, seed=0)
    fixed = Ranges(friction_scale=(1.0, 1.0))
    assert perturbed_twins(TwinConfig(), 2, seed=0, ranges=fixed)[0].twin.friction is None
    with pytest.raises(InputError, match="at least 1"):
        perturbed_twins(BASE, 0, seed=0)
    with pytest.raises(InputError, match="beyond the twin's bound"):
        perturbed_twins(BASE, 2, seed=0, ranges=Ranges(armature_scale=(1.0, 200.0)))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("payload = [0, 5]\n", "unknown key 'payload'; the keys are payload_kg, friction_scale"),
        ("delay_s = [0.002, 0.005]\n", "delay_s: delay 0.005 s is not a whole number of 2 ms"),
        ("friction_scale = [2.0, 0.5]\n", "friction_scale is inverted"),
        ("armature_scale = [0.0, 2.0]\n", "armature_scale must be scale factors > 0"),
        ("payload_kg = 5\n", "payload_kg must be [low, high], got 5"),
    ],
)
def test_a_ranges_file_is_checked_strictly(tmp_path, text, message):
    path = tmp_path / "ranges.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message.replace("[", r"\[")):
        load_ranges(path)
    path.write_text("payload_kg = [1.0, 2.0]\n")
    assert load_ranges(path) == Ranges(payload_kg=(1.0, 2.0))


_INPUTS = {"params_file": "p.toml", "n_twins": 2, "seed": 0, "ranges": DEFAULT_RANGES.to_dict(),
           "plant": "pinocchio", "task": "the hexagon"}  # fmt: skip


@pytest.mark.parametrize(("tuned_nominal", "kept"), [(1.0, [0.6, -0.2]), (1.99, None)])
def test_the_share_kept_is_said_only_of_an_improvement_worth_keeping(tuned_nominal, kept):
    twins = [nominal_twin(BASE), *perturbed_twins(BASE, 2, 0)]
    mm = {"nominal": (2.0, tuned_nominal), "twin_01": (3.0, 2.1), "twin_02": (1.0, 1.1)}
    records = [
        {"twin": t, "params": ps, "status": "ok", "mean_mm": v, "max_mm": 2 * v}
        for t, pair in mm.items()
        for ps, v in zip(("default", "tuned"), pair)
    ]
    s = summarize(records, twins, 6)
    imp = s["improvement"]
    assert imp["nominal"] == pytest.approx(1 - tuned_nominal / 2.0, abs=1e-12)
    assert [imp["perturbed"]["median"], imp["perturbed"]["worst"]] == pytest.approx([0.1, -0.1])
    report = report_markdown({**s, "status": "complete", "inputs": _INPUTS})
    if kept is None:  # 0.5% better on the nominal twin: a share of it says nothing
        assert imp["kept"]["median"] is None and all(r["kept"] is None for r in s["twins"])
        assert "not computed (the tuned parameters improve on the defaults by 0.5%" in report
    else:  # 50%: twin_01 keeps 30 / 50 of it, twin_02 loses 10 / 50
        assert [r["kept"] for r in s["twins"][1:]] == pytest.approx(kept)
        assert imp["kept"]["worst"] == pytest.approx(-0.2)


def _cli(args, capsys):
    rc = main(["robustness", *args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def twin_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("twin") / "twin.toml"
    path.write_text(BASE.to_toml())
    return path


def _tiny(params, twin_file, out):
    return ["--params", str(params), "--twin", str(twin_file), "--twins", "2", "--out", str(out),
            "--mpc-latency", "0"]  # fmt: skip


def test_end_to_end_on_a_tiny_budget(tmp_path, capsys, twin_file):
    params = tmp_path / "best_params.toml"
    params.write_text("w_pos = 3e5\nKd = 2.0\n")
    out = tmp_path / "rob"
    rc, stdout, _ = _cli([*_tiny(params, twin_file, out), *QUICK], capsys)
    assert rc == 0, stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["runs"] == {"done": 6, "total": 6}
    runs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert sorted((r["twin"], r["params"]) for r in runs) == sorted(
        (t, p) for t in ("nominal", "twin_01", "twin_02") for p in ("default", "tuned")
    )
    by = {(r["twin"], r["params"]): r for r in runs}
    for ps in ("default", "tuned"):
        mine = [by[(t, ps)] for t in ("twin_01", "twin_02")]
        p = s["params"][ps]
        assert p["runs"] == 2
        assert p["diverged"] == sum(r["status"] == "diverged" for r in mine)
        assert p["failed"] == sum(r["status"] != "ok" for r in mine)
        ok = [r["mean_mm"] for r in mine if r["status"] == "ok"]
        assert p["mean_error_mm"]["worst"] == pytest.approx(max(ok), rel=1e-15)
        # deploy's default watchdogs, judged on each run that ran to its end
        stopped = [
            r for r in mine if r["status"] == "ok" and max(r["watchdog_excess"].values()) > 0
        ]
        assert (p["watchdog_stops"], p["watchdogs_unknown"]) == (len(stopped), 0)
        assert p["mean_error_mm"]["median"] == pytest.approx(np.median(ok), rel=1e-15)
    # The default parameters on the nominal twin are a plain run of the same task.
    plain = simulate(
        RunConfig(plant="pinocchio", stop_time=0.5, twin=load_twin_config(twin_file)),
        progress=False,
    ).summary["tracking_error_mm"]
    nominal = s["params"]["default"]["nominal"]
    assert nominal["status"] == "ok"
    assert abs(nominal["mean_mm"] - plain["mean"]) < 1e-9
    assert abs(nominal["max_mm"] - plain["max"]) < 1e-9
    # the defaults' wrists pass 0.9 of their speed limit: a watchdog stop, said per twin
    assert "velocity_fraction" in nominal["watchdogs_past"]
    assert "watchdog stops" in (out / "report.md").read_text()
    gain = 1.0 - by[("nominal", "tuned")]["mean_mm"] / by[("nominal", "default")]["mean_mm"]
    assert s["improvement"]["nominal"] == pytest.approx(gain, rel=1e-12)
    assert gain > 0.05  # the stiffer gains track better on the nominal twin
    # A perturbed twin's file reproduces its run.
    twin = load_twin_config(out / "twins" / "twin_02.toml")
    again = simulate(RunConfig(plant="pinocchio", stop_time=0.5, twin=twin), progress=False).summary
    assert again["status"] == by[("twin_02", "default")]["status"]
    assert again["tracking_error_mm"]["mean"] == pytest.approx(
        by[("twin_02", "default")]["mean_mm"], abs=1e-9
    )
    assert twin.payload.mass > 0 and twin.delay in (0.002, 0.004, 0.006, 0.008)
    record = json.loads((out / "robustness.json").read_text())
    assert record["params_file_text"] == params.read_text() and record["seed"] == 0
    assert [t["name"] for t in record["twins"]] == ["nominal", "twin_01", "twin_02"]
    assert set(record["twins"][1]["factors"]) == set(FACTORS)
    assert record["params"]["tuned"]["w_pos"] == 3e5 and "crocoddyl" in record["versions"]
    assert (out / "tuned_params.toml").read_text() == params.read_text()
    report = (out / "report.md").read_text()
    assert "| default | " in report and "| twin_02 | " in report
    assert (out / "robustness.png").stat().st_size > 10_000
    assert "results:" in stdout and not list(tmp_path.glob("*.partial-*"))


def test_divergences_are_counted_per_parameter_set(tmp_path, capsys, twin_file):
    params = tmp_path / "wild.toml"
    params.write_text("Kd = 2000.0\n")  # far past what a 2 ms loop can damp stably
    out = tmp_path / "rob"
    rc, stdout, _ = _cli(
        [*_tiny(params, twin_file, out), *QUICK, "--mpc-latency", "measured"], capsys
    )
    assert rc == 0  # diverged runs are results, not a failure of the command
    s = json.loads((out / "summary.json").read_text())
    assert 1e-5 < s["inputs"]["mpc_latency"] < 0.05  # measured here, as tune does
    assert s["params"]["tuned"]["diverged"] == s["params"]["tuned"]["failed"] == 2
    assert s["params"]["tuned"]["nominal"]["status"] == "diverged"
    assert s["params"]["default"]["diverged"] == s["params"]["default"]["failed"] == 0
    assert s["params"]["tuned"]["mean_error_mm"]["median"] is None
    imp = s["improvement"]
    assert imp["nominal"] is None and imp["compared"] == 0 and imp["only_tuned_failed"] == 2
    assert "**diverged** at" in (out / "report.md").read_text()
    assert "2 of 2 failed (2 diverged)" in stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--params", "missing.toml"], "params file 'missing.toml' not found; give the"),
        (["--twins", "0"], "--twins must be between 1 and 10000, got 0"),
        (["--workers", "0"], "--workers must be at least 1, got 0"),
        (["--seed", "-1"], "--seed must be an integer in [0, 2147483647]"),
        (["--seed", "100000000000000000000"], "--seed must be an integer in [0, 2147483647]"),
        (["--params", "FOLDER"], "is a folder; give the file in it: --params"),
        (["--payload", "2"], "--payload: the payload is one of the perturbations"),
        (["--delay", "0.003"], "--delay: delay 0.003 s is not a whole number"),
        (["--ranges", "RANGES"], "unknown key 'mass'; the keys are payload_kg"),
        (["--twin", "NOFRICTION"], "the base twin has no friction to scale"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, args, message):
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    ranges = tmp_path / "ranges.toml"
    ranges.write_text("mass = [0, 1]\n")
    nofriction = tmp_path / "nf.toml"
    nofriction.write_text("[delay]\nseconds = 0.004\n")
    folder = tmp_path / "study"
    folder.mkdir()
    (folder / "best_params.toml").write_text("w_pos = 3e5\n")
    args = [
        {"RANGES": str(ranges), "NOFRICTION": str(nofriction), "FOLDER": str(folder)}.get(x, x)
        for x in (["--params", str(params), *args] if args[0] != "--params" else args)
    ]
    before = sorted(tmp_path.iterdir())
    out = tmp_path / "out"
    rc, stdout, err = _cli([*QUICK, *args, "--out", str(out)], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("twin-cosim robustness: error: ")
    assert message in err
    assert sorted(tmp_path.iterdir()) == before and not stdout


def test_an_earlier_result_is_replaced_only_with_overwrite(tmp_path, capsys):
    out = tmp_path / "rob"
    out.mkdir()
    (out / "robustness.json").write_text("{}\n")
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    rc, _, err = _cli(["--params", str(params), "--out", str(out), *QUICK], capsys)
    assert rc == 2 and "holds an earlier result; pass --overwrite" in err
    assert [p.name for p in out.iterdir()] == ["robustness.json"]


@pytest.mark.parametrize(
    ("sig", "code", "twice"),
    [(signal.SIGINT, 130, False), (signal.SIGTERM, 143, False), (signal.SIGTERM, 143, True)],
)
def test_ctrl_c_keeps_the_finished_runs_in_a_whole_folder(tmp_path, twin_file, sig, code, twice):
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    out = tmp_path / "rob"
    proc = subprocess.Popen(
        [sys.executable, "-m", "twin_cosim", "robustness", "--params", str(params),
         "--twin", str(twin_file), "--plant", "pinocchio", "--twins", "20",
         "--stop-time", "3", "--workers", "1", "--quiet", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    log = tmp_path / f"rob.partial-{proc.pid}" / "runs.jsonl"
    deadline = time.monotonic() + 40
    while not (log.exists() and log.read_text().count("\n") >= 1):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    os.kill(proc.pid, sig)
    if twice:  # as `timeout` does (the process, then its group), or an impatient user
        time.sleep(0.02)
        os.kill(proc.pid, sig)
    _, stderr = proc.communicate(timeout=30)  # a second SIGTERM had hung it, or cut it short
    assert proc.returncode == code, stderr
    assert "interrupted; partial results in" in stderr
    assert f"go on with: twin-cosim robustness --resume {out}" in stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["exit_code"] == code
    assert 1 <= s["runs"]["done"] < s["runs"]["total"] == 42
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == s["runs"]["done"] and all(json.loads(x)["status"] for x in lines)
    assert (out / "report.md").exists() and (out / "robustness.png").exists()
    assert not list(tmp_path.glob("rob.partial-*"))


def test_a_resumed_check_runs_what_was_left_and_ends_as_an_uninterrupted_one(
    tmp_path, capsys, twin_file
):
    params = tmp_path / "best_params.toml"
    params.write_text("w_pos = 3e5\nKd = 2.0\n")
    full = tmp_path / "full"
    assert _cli([*_tiny(params, twin_file, full), *QUICK], capsys)[0] == 0
    # What a check killed after two runs leaves: its staging folder, a torn third line.
    pid = subprocess.Popen(["true"])
    pid.wait()
    partial = tmp_path / f"rob.partial-{pid.pid}"
    shutil.copytree(full, partial)
    for name in ("summary.json", "report.md", "robustness.png"):
        (partial / name).unlink()
    lines = (full / "runs.jsonl").read_text().splitlines()
    (partial / "runs.jsonl").write_text("\n".join(lines[:2]) + '\n{"twin": "twin_0')
    rc, stdout, err = _cli(["--resume", str(partial), "--quiet"], capsys)
    assert rc == 0, err
    out = tmp_path / "rob"
    assert not partial.exists() and "results: " + str(out) in stdout
    again = (out / "runs.jsonl").read_text().splitlines()
    assert len(again) == 6 and again[:2] == lines[:2]
    key = [(json.loads(x)["twin"], json.loads(x)["params"]) for x in lines]
    assert sorted(key) == sorted((json.loads(x)["twin"], json.loads(x)["params"]) for x in again)
    a, b = (json.loads((f / "summary.json").read_text()) for f in (full, out))
    assert b["status"] == "complete" and b["runs"] == {"done": 6, "total": 6}
    assert b["inputs"] == a["inputs"]  # what it ran with, read back whole
    for ps in ("default", "tuned"):  # the same simulations: the same numbers
        for k in ("mean_error_mm", "max_error_mm"):
            assert b["params"][ps][k] == pytest.approx(a["params"][ps][k], abs=1e-12)
    assert b["improvement"]["nominal"] == pytest.approx(a["improvement"]["nominal"], abs=1e-12)
    assert (out / "report.md").exists() and (out / "twins" / "twin_02.toml").exists()
    # Done: resuming again runs nothing and leaves the folder as it is.
    before = {f: f.stat().st_mtime_ns for f in out.rglob("*")}
    rc, stdout, _ = _cli(["--resume", str(out), "--quiet"], capsys)
    assert rc == 0 and "nothing was left to run" in stdout
    assert {f: f.stat().st_mtime_ns for f in out.rglob("*")} == before


@pytest.mark.parametrize(
    ("args", "change", "message"),
    [
        (["--twins", "4", "--seed", "3"], None, "--twins, --seed cannot apply; leave them out"),
        (["--delay", "0.006"], None, "--delay cannot apply; leave it out"),
        (["--seed", "0"], None, "--seed cannot apply; leave it out"),  # 0 is given too
        ([], "marker", "holds no robustness check (robustness.json)"),
        ([], "missing", "rob-gone' does not exist; give the --out of an earlier robustness"),
        ([], "foreign", "line 2: tuned on twin_09 is not a run of this check; it was changed"),
        ([], "torn", "line 1 does not read as JSON; it was changed"),
        ([], "garbage", "line 2 does not read as JSON; it was changed"),  # whole: not torn
        ([], "number", "line 2 has a run that ran to its end without a finite 'mean_mm' ('abc')"),
        ([], "key", "line 1 has no text 'twin'"),
        ([], "task", "disagrees with itself (its run_config is not the task it names"),
    ],
)
def test_a_resume_that_cannot_go_on_is_one_line_and_writes_nothing(
    tmp_path, capsys, twin_file, args, change, message
):
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    out = tmp_path / "rob"
    assert _cli([*_tiny(params, twin_file, out), *QUICK], capsys)[0] == 0
    runs = out / "runs.jsonl"
    lines = runs.read_text().splitlines()
    if change == "marker":
        (out / "robustness.json").unlink()
    if change == "foreign":
        foreign = {**json.loads(lines[0]), "twin": "twin_09", "params": "tuned"}
        runs.write_text(lines[0] + "\n" + json.dumps(foreign) + "\n")
    if change == "torn":
        runs.write_text('{"twin": \n' + lines[1] + "\n")
    if change == "garbage":
        runs.write_text(lines[0] + "\nnot a run\n")
    if change == "number":  # found before any run is made, not after all of them
        bad = {**json.loads(lines[1]), "status": "ok", "mean_mm": "abc"}
        runs.write_text(lines[0] + "\n" + json.dumps(bad) + "\n")
    if change == "key":
        runs.write_text(json.dumps({**json.loads(lines[0]), "twin": ["nominal"]}) + "\n")
    if change == "task":
        record = json.loads((out / "robustness.json").read_text())
        record["run_config"]["stop_time"] = 2.0
        (out / "robustness.json").write_text(json.dumps(record))
    if change:  # as a check stopped halfway leaves it: runs left to run
        (out / "runs.jsonl").write_text("\n".join(runs.read_text().splitlines()[:2]) + "\n")
    before = {f: f.stat().st_mtime_ns for f in tmp_path.rglob("*")}
    target = tmp_path / "rob-gone" if change == "missing" else out
    rc, stdout, err = _cli(["--resume", str(target), *args], capsys)
    assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert {f: f.stat().st_mtime_ns for f in tmp_path.rglob("*")} == before and not stdout


def test_a_resume_refuses_the_runs_of_another_check_and_finds_a_killed_ones_folder(
    tmp_path, capsys, twin_file
):
    """Each run's record carries its run's digest: a runs.jsonl copied from a check of
    another seed (the same names, twin_01 another twin) is refused; and with only the
    OUT.partial-PID a killed check left, --resume OUT goes on from it."""
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    mine, other = tmp_path / "rob", tmp_path / "other"
    assert _cli([*_tiny(params, twin_file, mine), *QUICK], capsys)[0] == 0
    assert _cli([*_tiny(params, twin_file, other), "--seed", "1", *QUICK], capsys)[0] == 0
    lines = (mine / "runs.jsonl").read_text().splitlines()
    foreign = (other / "runs.jsonl").read_text().splitlines()
    (mine / "runs.jsonl").write_text("\n".join(foreign[:4]) + "\n")
    rc, stdout, err = _cli(["--resume", str(mine), "--quiet"], capsys)
    assert rc == 2 and err.count("\n") == 1 and not stdout
    assert "line 1: default on nominal is not this check's run" in err
    untied = {k: v for k, v in json.loads(lines[0]).items() if k != "run"}
    (mine / "runs.jsonl").write_text(json.dumps(untied) + "\n")
    rc, _, err = _cli(["--resume", str(mine), "--quiet"], capsys)
    assert rc == 2 and "is not this check's run" in err
    # killed outright: only rob.partial-PID is there (its process gone)
    pid = subprocess.Popen(["true"])
    pid.wait()
    (mine / "runs.jsonl").write_text("\n".join(lines[:3]) + "\n")
    for name in ("summary.json", "report.md", "robustness.png"):
        (mine / name).unlink()
    partial = mine.rename(tmp_path / f"rob.partial-{pid.pid}")
    rc, stdout, err = _cli(["--resume", str(mine), "--quiet"], capsys)
    assert rc == 0, err
    assert "resumed" in stdout and "3 runs kept, 3 run now" in stdout
    assert not partial.exists() and len((mine / "runs.jsonl").read_text().splitlines()) == 6
    # two of them: which one is for the user to say
    for n in (1, 2):
        shutil.copytree(mine, tmp_path / f"gone.partial-{n}")
    rc, _, err = _cli(["--resume", str(tmp_path / "gone"), "--quiet"], capsys)
    assert rc == 2 and "gone.partial-1', " in err and "give one of them to --resume" in err


def test_a_signal_while_the_folder_is_written_changes_nothing(
    tmp_path, capsys, twin_file, monkeypatch
):
    import twin_cosim.tuning.robustness as rb

    plot = rb.plot_robustness

    def signalled(summary, path):  # SIGTERM lands while the folder is being written
        os.kill(os.getpid(), signal.SIGTERM)
        return plot(summary, path)

    monkeypatch.setattr(rb, "plot_robustness", signalled)
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    out = tmp_path / "rob"
    rc, stdout, err = _cli([*_tiny(params, twin_file, out), *QUICK], capsys)
    assert rc == 0 and "results: " + str(out) in stdout, err  # had been 143, no summary
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["runs"]["done"] == 6
    assert (out / "robustness.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def tuned_file(tmp_path_factory):
    """best_params.toml of a tiny study on a task and twin unlike the defaults: a circle
    for 0.3 s, Pinocchio with friction and a 6 ms delay, 0.4 ms MPC latency."""
    from twin_cosim.tuning import StudySettings
    from twin_cosim.tuning.api import run_study
    from twin_cosim.tuning.objective import Fidelity, TwinProblem

    folder = tmp_path_factory.mktemp("study") / "s"
    twin = TwinConfig(friction=FrictionParams(), delay=0.006)
    task = RunConfig(task=Task(trajectory="circle"), stop_time=0.3, mpc_latency=0.0004)
    problem = TwinProblem(task=task, fidelities=(Fidelity("high", "pinocchio", twin),))
    settings = StudySettings(method="vanilla", n_init=2, iterations=0, workers=1, seed=0,
                             fidelity="high")  # fmt: skip
    run_study(settings, problem, folder)
    return folder / "best_params.toml"


def test_the_nominal_run_is_the_one_the_parameters_were_tuned_on(tmp_path, capsys, tuned_file):
    out = tmp_path / "rob"
    args = ["--params", str(tuned_file), "--twins", "1", "--workers", "1", "--quiet"]
    rc, stdout, err = _cli([*args, "--out", str(out)], capsys)
    assert rc == 0, err
    record = json.loads((out / "robustness.json").read_text())
    rc_ = record["run_config"]
    assert (rc_["trajectory"], rc_["stop_time"], rc_["plant"]) == ("circle", 0.3, "pinocchio")
    assert rc_["twin"]["delay"] == {"seconds": 0.006} and "friction" in rc_["twin"]
    assert record["mpc_latency"] == 0.0004
    assert "the parameters' provenance" in stdout and "changed by" not in stdout
    # the defaults' nominal run is a plain run of that task on that twin
    plain = RunConfig(
        plant="pinocchio", task=Task(trajectory="circle"), stop_time=0.3, mpc_latency=0.0004,
        twin=TwinConfig(friction=FrictionParams(), delay=0.006),
    )  # fmt: skip
    expect = simulate(plain, progress=False).summary["tracking_error_mm"]["mean"]
    got = json.loads((out / "summary.json").read_text())["params"]["default"]["nominal"]
    assert abs(got["mean_mm"] - expect) < 1e-9
    # a flag changes one thing: --delay alone keeps the tuned twin's friction
    out2 = tmp_path / "rob2"
    rc, stdout, err = _cli([*args, "--delay", "0.002", "--mpc-latency", "0", "--out",
                            str(out2)], capsys)  # fmt: skip
    assert rc == 0, err
    rc_ = json.loads((out2 / "robustness.json").read_text())["run_config"]
    assert rc_["twin"]["delay"] == {"seconds": 0.002} and "friction" in rc_["twin"]
    assert rc_["trajectory"] == "circle" and rc_["mpc_latency"] == 0.0
    assert "changed by --twin/--friction/--delay/--noise, --mpc-latency" in stdout


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("[provenance.task", "[provenance.taskx",
         "its [provenance] has no task; give the best_params.toml a study wrote, or delete"),
        ('trajectory = "circle"', 'trajectory = "circle"\nwobble = 1',
         "its [provenance.task] cannot be read ("),
        ("size = 0.1\n", 'size = "big"\n',
         "its [provenance] size must be a number, got 'big'; give the best_params.toml"),
        ('plan_mode = "interpolate"', "plan_mode = 3",
         "its [provenance] plan_mode must be a name, got 3"),
        ("horizon = 20", "horizon = 0",  # Crocoddyl: a segfault
         "its [provenance] mpc horizon must be an integer in [1, 1000], got 0"),
        ("max_iter = 10", 'max_iter = "x"',
         "its [provenance] mpc max_iter must be an integer in [1, 1000], got 'x'"),
        ("payload_mass = 0.0", 'payload_mass = "x"',
         "its [provenance] payload_mass must be a number, got 'x'"),
        ("mpc_latency = 0.0004", 'mpc_latency = "fast"',
         "its [provenance] mpc_latency must be a number, got 'fast'"),
        ("seconds = 0.006", "seconds = 0.003",
         "its [provenance.twin] [delay] seconds: delay 0.003 s is not a whole number of 2 ms"),
        ("payload_mass = 0.0", "payload_mass = 2.0",
         "was tuned with a 2 kg payload (tune --payload), and the payload is one of the"),
        ('plant = "pinocchio"', 'plant = "/nowhere/ur10e.fmu"',
         "the plant the parameters were tuned on, '/nowhere/ur10e.fmu' (their provenance), "
         "is not there; give --plant"),
    ],
)  # fmt: skip
def test_a_provenance_that_cannot_be_used_is_refused_in_one_line(
    tmp_path, capsys, tuned_file, old, new, message
):
    params = tmp_path / "p.toml"
    assert old in tuned_file.read_text()  # the edit finds its line
    params.write_text(tuned_file.read_text().replace(old, new))
    out = tmp_path / "out"
    args = ["--params", str(params), "--twins", "1", *QUICK[2:], "--out", str(out)]
    rc, stdout, err = _cli(args, capsys)  # QUICK less --plant: it would mend the third
    assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists() and not stdout


def test_start_values_are_refused_for_the_tuned_plant_that_has_none(tmp_path, capsys, tuned_file):
    """The plant comes from the provenance (Pinocchio here), so the check that `run` makes
    of --start-value against --plant is made against it."""
    out = tmp_path / "out"
    args = ["--params", str(tuned_file), "--start-value", "internal_step=0.0005", "--quiet",
            "--out", str(out)]  # fmt: skip
    rc, stdout, err = _cli(args, capsys)
    assert rc == 2 and "--start-value sets parameters of an FMU plant; the pinocchio" in err
    assert err.count("\n") == 1 and not out.exists() and not stdout


def test_the_twin_files_uncertainty_is_the_box_unless_ranges_replace_it(tmp_path, capsys):
    from twin_cosim.twin.uncertainty import Ranges

    twin = tmp_path / "calibrated.toml"
    known = Ranges(delay_s=(0.006, 0.006), payload_kg=(1.0, 1.0))
    twin.write_text(replace(BASE, uncertainty=known).to_toml())
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    out = tmp_path / "rob"
    rc, stdout, _ = _cli([*_tiny(params, twin, out), *QUICK, "--stop-time", "0.1"], capsys)
    assert rc == 0, stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["inputs"]["ranges"] == known.to_dict()
    record = json.loads((out / "robustness.json").read_text())
    for t in record["twins"][1:]:
        assert (t["factors"]["delay_s"], t["factors"]["payload_kg"]) == (0.006, 1.0)
        # a perturbed twin is one twin of the box: its file carries no box of its own
        assert "uncertainty" not in (out / "twins" / f"{t['name']}.toml").read_text()
    ranges = tmp_path / "ranges.toml"
    ranges.write_text("delay_s = [0.002, 0.002]\n")
    out2 = tmp_path / "rob2"
    args = [*_tiny(params, twin, out2), *QUICK, "--stop-time", "0.1", "--ranges", str(ranges)]
    assert _cli(args, capsys)[0] == 0
    s = json.loads((out2 / "summary.json").read_text())
    assert s["inputs"]["ranges"]["delay_s"] == [0.002, 0.002]
    assert s["inputs"]["ranges"]["payload_kg"] == [0.0, 5.0]  # --ranges's, not the twin's


def test_a_check_runs_on_a_studys_executors_local_or_ray(tmp_path, capsys, twin_file):
    params = tmp_path / "p.toml"
    params.write_text("w_pos = 3e5\n")
    bad = [*_tiny(params, twin_file, tmp_path / "bad"), *QUICK, "--executor", "rayy"]
    rc, _, err = _cli(bad, capsys)
    assert rc == 2 and "unknown executor 'rayy'; use local, ray or ray://HOST:PORT" in err
    assert not (tmp_path / "bad").exists()
    pytest.importorskip("ray")
    means = {}
    for executor in ("local", "ray"):
        out = tmp_path / executor
        args = [*_tiny(params, twin_file, out), *QUICK, "--stop-time", "0.1"]
        assert _cli([*args, "--executor", executor], capsys)[0] == 0
        assert json.loads((out / "summary.json").read_text())["inputs"]["executor"] == executor
        runs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
        means[executor] = {(r["twin"], r["params"]): r["mean_mm"] for r in runs}
    assert len(means["ray"]) == 6 and means["ray"].keys() == means["local"].keys()
    for k, v in means["local"].items():
        assert abs(means["ray"][k] - v) < 1e-9, k  # the same runs, wherever they ran

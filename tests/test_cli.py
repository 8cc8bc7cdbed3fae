import json
import os
import re
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from twin_cosim.cli import main

QUICK = ["--stop-time", "1.5", "--quiet"]


def run(args, capsys):
    rc = main(["run", *args])
    captured = capsys.readouterr()
    run.out = captured.out
    return rc, captured.err


def test_run_end_to_end(tmp_path, capsys):
    out = tmp_path / "run"
    rc, _ = run(["--out", str(out), *QUICK], capsys)
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["exit_code"] == 0
    assert s["simulated_time"] == pytest.approx(1.5)
    e = s["tracking_error_mm"]
    assert e["samples"] == 750
    # The first 1.5 s of the paper's task, as measured before the outcome/recorder rework
    # (commit c63219e): a change of the loop that moves these numbers changed the method.
    assert e["mean"] == pytest.approx(2.5862939782260925, rel=1e-9)
    assert e["max"] == pytest.approx(3.786232421074684, rel=1e-9)
    m = s["mpc"]
    assert m["calls"] == 375 and m["rate_hz"] == 250.0
    assert m["iterations_mean"] == pytest.approx(1.0693333333333332, rel=1e-12)
    assert m["solve_time_ms"]["median"] > 0 and s["cost_L"] > 0
    assert s["params"]["w_pos"] == 1e5 and "crocoddyl" in s["versions"]
    for name in (
        "timeseries.parquet",
        "mpc_calls.parquet",
        "config.json",
        "params.toml",
        "path.png",
        "tracking_error.png",
        "solve_time.png",
    ):
        assert (out / name).stat().st_size > 0, name
    ts = pq.read_table(out / "timeseries.parquet").to_pandas()
    assert len(ts) == 750 and {"q_elbow", "u_wrist_3", "p_z", "p_des_z"} <= set(ts.columns)
    # The error of summary.json is the recorded p against the recorded reference.
    err = np.linalg.norm(
        ts[["p_x", "p_y", "p_z"]].to_numpy() - ts.filter(like="p_des").to_numpy(), axis=1
    )
    assert err.mean() * 1e3 == pytest.approx(e["mean"], rel=1e-12)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["seed"] == 0 and cfg["versions"]["pin"] == "4.0.0"


def test_runs_are_bit_identical(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", "--out", str(a), "--stop-time", "0.5", "--quiet"]) == 0
    assert main(["run", "--out", str(b), "--stop-time", "0.5", "--quiet"]) == 0
    assert (a / "timeseries.parquet").read_bytes() == (b / "timeseries.parquet").read_bytes()
    timed = ["solve_time", "solve_cpu_time"]
    ca = pq.read_table(a / "mpc_calls.parquet").to_pandas().drop(columns=timed)
    cb = pq.read_table(b / "mpc_calls.parquet").to_pandas().drop(columns=timed)
    assert ca.equals(cb)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--plant", "mujoco"], "unknown plant 'mujoco'"),
        (["--plant", "missing.fmu"], "plant FMU 'missing.fmu' not found"),
        (["--size", "0"], "trajectory size must be > 0 m"),
        (["--duration", "-3"], "duration must be > 0 s"),
        (["--center", "2.5,0,0.2"], "out of reach of the UR10e"),
        (["--center", "1,2"], "--center must be 3 finite numbers"),
        (["--center", "-0.6", "nan", "0.4"], "--center must be 3 finite numbers"),
        (["--params", "nowhere.toml"], "params file 'nowhere.toml' not found"),
        (["--start-value", "delay"], "--start-value expects NAME=VALUE"),
        (["--mpc-latency", "soon"], "--mpc-latency must be 'measured' or seconds in [0, 0.1]"),
        (["--mpc-latency", "0.5"], "--mpc-latency must be 'measured' or seconds in [0, 0.1]"),
    ],
)
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    rc, err = run(["--out", str(out), *args, *QUICK], capsys)
    assert rc == 2
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_bad_params_file(tmp_path, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text("w_pos = 1e5\nKp_gain = 3\n")
    rc, err = run(["--out", str(tmp_path / "o"), "--params", str(bad), *QUICK], capsys)
    assert rc == 2 and "unknown key 'Kp_gain'" in err
    bad.write_text("Kd = 'soft'\n")
    rc, err = run(["--out", str(tmp_path / "o"), "--params", str(bad), *QUICK], capsys)
    assert rc == 2 and "Kd must be a number" in err


def test_argparse_rejects_an_unsupported_rate(capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", "--mpc-rate", "300"])
    assert e.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["run", "--plnat", "pinocchio"], "twin-cosim run: error: unrecognized arguments "
         "--plnat pinocchio; --plnat: did you mean --plant? (see --help)"),
        (["fmu", "build", "--outt", "x.fmu"], "twin-cosim fmu build: error: unrecognized "
         "arguments --outt x.fmu; --outt: did you mean --output? (see --help)"),
        (["tune", "extra"], "twin-cosim tune: error: unrecognized argument extra (see --help)"),
    ],
)  # fmt: skip
def test_an_unknown_flag_names_the_command_and_the_flag_meant(capsys, args, line):
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2 and capsys.readouterr().err == line + "\n"


def test_a_new_study_into_an_existing_one_is_refused_before_anything_runs(tmp_path, capsys):
    study = tmp_path / "s"
    study.mkdir()
    (study / "study.json").write_text("{}")
    rc = main(["tune", "--plant", "pinocchio", "--study", str(study), "--quiet"])
    out, err = capsys.readouterr()
    assert rc == 2 and not out  # the MPC latency was not measured first (seconds)
    assert err.startswith(f"twin-cosim tune: error: study {str(study)!r} already exists")


def test_divergence_stops_with_exit_3_and_keeps_the_log(tmp_path, capsys):
    params = tmp_path / "wild.toml"
    params.write_text("Kd = 400.0\n")  # far past what a 2 ms loop can damp stably
    out = tmp_path / "run"
    rc, _ = run(["--out", str(out), "--params", str(params), *QUICK], capsys)
    assert rc == 3
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "diverged" and s["exit_code"] == 3
    assert 0 < s["stopped_at"] < 1.5 and s["reason"]
    ts = pq.read_table(out / "timeseries.parquet").to_pandas()
    assert len(ts) == s["tracking_error_mm"]["samples"] > 0
    assert np.isfinite(ts.to_numpy()).all()
    assert "status: diverged" in run.out


def _interrupt_a_run(tmp_path, sig):
    """Start a 30 s run, send ``sig`` once its progress says 0.5 s of the twin's time
    have run (the twin's clock, not a wall-clock wait), return (rc, stdout, stderr, out)."""
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "twin_cosim", "run", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    staging = tmp_path / f"run.partial-{proc.pid}"
    said, deadline = "", time.monotonic() + 120
    while not [t for t in re.findall(r"([0-9.]+)/30\.0 sim s", said) if float(t) >= 0.5]:
        ready, _, _ = select.select([proc.stderr], [], [], deadline - time.monotonic())
        chunk = os.read(proc.stderr.fileno(), 4096).decode() if ready else ""
        assert chunk, f"the run ended or hung before 0.5 s: {said!r}"
        said += chunk
    assert staging.is_dir() and not out.exists()  # results appear whole, at the end
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert not staging.exists()
    return proc.returncode, stdout, stderr, out


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_ctrl_c_and_sigterm_keep_partial_results(tmp_path, sig, code):
    rc, stdout, stderr, out = _interrupt_a_run(tmp_path, sig)
    assert rc == code
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["exit_code"] == code
    assert 0.5 <= s["simulated_time"] < 30  # the signal came after 0.5 s of the twin
    # The parquet file has its footer: it reads back whole.
    ts = pq.read_table(out / "timeseries.parquet").to_pandas()
    assert len(ts) == s["tracking_error_mm"]["samples"] > 0
    assert "status: interrupted" in stdout
    assert stderr.strip().splitlines()[-1].startswith("twin-cosim run: interrupted")


def test_mpc_latency_holds_the_previous_plan(tmp_path):
    """--mpc-latency: each plan acts from its state's time + the latency, the previous
    one until then (the first at once); 0 is the run without it, bit for bit."""
    from twin_cosim.controller.components import PlanHolder

    h = PlanHolder()
    h.publish("plan0", 4_000_000)
    assert h.at(0) == "plan0"  # the first acts at once
    h.publish("plan1", 4_000_000 + 3_000_000)
    assert h.at(4_000_000) == "plan0" and h.at(6_000_000) == "plan0"
    assert h.at(7_000_000) == "plan1"
    runs = {}
    for latency in ("0", "0.006", "measured"):
        out = tmp_path / latency
        assert main(["run", "--out", str(out), "--stop-time", "0.5", "--quiet",
                     "--mpc-latency", latency]) == 0  # fmt: skip
        cfg = json.loads((out / "config.json").read_text())["config"]
        runs[latency] = (out / "timeseries.parquet").read_bytes(), cfg["mpc_latency"]
    assert runs["0"][1] == 0.0 and runs["0.006"][1] == 0.006
    assert 1e-5 < runs["measured"][1] < 0.05  # a solve on this machine, recorded
    assert main(["run", "--out", str(tmp_path / "plain"), "--stop-time", "0.5", "--quiet"]) == 0
    assert (tmp_path / "plain" / "timeseries.parquet").read_bytes() == runs["0"][0]
    assert runs["0.006"][0] != runs["0"][0]


def test_help_states_each_default_once_and_never_none(capsys):
    from twin_cosim.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():
        text = " ".join(parser.format_help().split())  # argparse wraps at the terminal
        assert "(default: None)" not in text and "(default: False)" not in text, name
        assert "(default: [])" not in text, name
        for chunk in text.split("  -")[1:]:  # one flag's help each
            assert chunk.count("default") <= 1, (name, chunk)
    run_help = " ".join(sub.choices["run"].format_help().split())
    assert "--mpc-latency measured|SECONDS" in run_help
    assert "MPC update rate [Hz] (default 250)" in run_help
    # a default of 0 is a default (0 == False in Python): still printed
    run_help = " ".join(sub.choices["run"].format_help().split())
    assert "--seed SEED seed for every random block (default: 0)" in run_help


HEAVY = ("pinocchio", "crocoddyl", "scipy", "torch", "botorch", "jax", "matplotlib", "pandas",
         "pyarrow", "fmpy", "exudyn", "ray", "rtde_control", "rtde_receive")  # fmt: skip


@pytest.mark.parametrize("command", ["", "run", "fmu", "tune", "report", "validate", "deploy",
                                     "serve", "robustness"])  # fmt: skip
def test_a_commands_help_loads_none_of_the_heavy_libraries(command):
    """`twin-cosim COMMAND --help` builds that command's parser alone, from modules that
    import no solver, surrogate, plotting or log-numerics library (each took 3.5-5 s)."""
    code = (
        "import sys\nfrom twin_cosim.cli import build_parser\n"
        f"build_parser(only={command!r})\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_every_command_is_listed_and_runs_through_its_own_parser(capsys):
    from twin_cosim.cli import COMMANDS

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert e.value.code == 0 and all(name in text for name in COMMANDS)
    assert main(["fmu", "info", "nothing.fmu"]) == 2  # parsed by fmu's own parser
    assert "twin-cosim fmu info: error" in capsys.readouterr().err

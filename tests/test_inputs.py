"""Input that used to be misread: every case ends with exit code 2, one line on stderr
naming the flag or file and the problem, and nothing written to --out."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from twin_cosim.cli import main
from twin_cosim.controller.trajectories import make_trajectory
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import TwinConfig, load_twin_config

# Short enough that a case the checks let through would end quickly (and then fail).
QUICK = ["--stop-time", "0.01", "--quiet"]

BINARY = bytes(range(0x80, 0x100))  # not UTF-8 from its first byte
FOLDER = object()  # marks a case whose "file" is a folder


def run_refused(tmp_path: Path, capsys: pytest.CaptureFixture, args: list[str]) -> str:
    """Run ``twin-cosim run`` with ``args``; assert it was refused as bad input with one
    line on stderr and no output folder; return that line."""
    out = tmp_path / "run"
    # args after QUICK, so that a case's own --stop-time is the one argparse keeps.
    rc = main(["run", *QUICK, *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("twin-cosim run: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert not out.exists()
    return err


def write_input(tmp_path: Path, name: str, content: str | bytes | object) -> Path:
    path = tmp_path / name
    if content is FOLDER:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


# --- numeric flags: NaN, inf, out of range --------------------------------------------

FLAG_CASES = [
    (["--mpc-threads", "0"], "--mpc-threads (the MPC's threads) must be an integer >= 1, got 0"),
    (["--tilt", "400"], "--tilt: tilt must be between -90 and 90 degrees"),
    (["--tilt", "nan"], "--tilt: tilt must be between -90 and 90 degrees"),
    (["--tilt=-inf"], "--tilt: tilt must be between"),  # '=': -inf is no option
    (["--trajectory", "circle", "--tilt", "5"], "--tilt applies to the vertices"),
    (["--seed", "-1"], "--seed must be a non-negative integer, got -1"),
    (["--size", "-0.1"], "--size: trajectory size must be > 0 m"),
    (["--size", "nan"], "--size: trajectory size must be > 0 m"),
    (["--size", "inf"], "--size: trajectory size must be > 0 m"),
    (["--duration", "inf"], "--duration: duration must be > 0 s"),
    (["--duration", "nan"], "--duration: duration must be > 0 s"),
    (["--stop-time", "nan"], "--stop-time: stop time must be > 0 and < 1e+06 s"),
    (["--stop-time", "-1"], "--stop-time: stop time must be > 0 and < 1e+06 s"),
    (["--stop-time", "inf"], "--stop-time: stop time must be > 0 and < 1e+06 s"),
    (["--payload", "-1"], "--payload: payload mass must be in [0, 25] kg"),
    (["--payload", "nan"], "--payload: payload mass must be in [0, 25] kg"),
    (["--payload", "1000"], "--payload: payload mass must be in [0, 25] kg"),
    (["--delay", "nan"], "--delay: delay must be in [0, 1] s"),
    (["--delay", "-0.002"], "--delay: delay must be in [0, 1] s"),
    (["--delay", "5"], "--delay: delay must be in [0, 1] s"),
    (["--delay", "0.003"], "--delay: delay 0.003 s is not a whole number of 2 ms"),
    (["--start-value", "internal_step=0.0005"], "--start-value sets parameters of an FMU"),
    (["--plant", "exudyn", "--start-value", "a=1"], "the exudyn plant has none"),
]


@pytest.mark.parametrize(
    ("args", "message"), FLAG_CASES, ids=[" ".join(args) for args, _ in FLAG_CASES]
)
def test_bad_flag_is_refused_naming_it(tmp_path, capsys, args, message):
    assert message in run_refused(tmp_path, capsys, args)


def test_start_value_must_be_finite_and_given_once(tmp_path, capsys):
    # Checked before the plant, so no FMU needs to exist for these.
    fmu = ["--plant", str(tmp_path / "ur10e.fmu")]
    err = run_refused(tmp_path, capsys, [*fmu, "--start-value", "x=inf"])
    assert "--start-value x: must be a finite number" in err
    err = run_refused(tmp_path, capsys, [*fmu, "--start-value", "x=1", "--start-value", "x=2"])
    assert "--start-value x is given twice" in err


# --- twin files ---------------------------------------------------------------------

TWIN_CASES = [
    ("twin.toml", "[delay]\nseconds = true\n", "[delay] seconds must be a number, got true"),
    ("twin.toml", '[delay]\nseconds = "0.004"\n', "seconds must be a number, got '0.004'"),
    ("twin.toml", "[delay]\nseconds = 0.003\n", "not a whole number of 2 ms control periods"),
    ("twin.toml", "[delay]\nseconds = nan\n", "[delay] seconds must be a finite number"),
    ("twin.toml", "[delay]\n", "[delay] needs seconds"),
    ("twin.toml", "delay = true\n", "[delay] must be a table like seconds = 0.004"),
    ("twin.toml", "[friction]\ncompensation = 1\n", "compensation must be true or false"),
    ("twin.toml", '[friction]\ncompensation = "yes"\n', "compensation must be true or false"),
    ("twin.toml", "[friction]\nsmoothing = true\n", "smoothing must be a number, got true"),
    ("twin.toml", "[friction]\nsmoothing = 0.0\n", "smoothing must be > 0 rad/s"),
    ("twin.toml", "[friction]\nviscous = [1, 1, 1, true, 1, 1]\n", "viscous[3] must be a number"),
    ("twin.toml", '[friction]\ncoulomb = ["1", 1, 1, 1, 1, 1]\n', "coulomb[0] must be a number"),
    ("twin.toml", "[friction]\nviscous = 8.0\n", "viscous must be a list of 6 numbers"),
    ("twin.toml", "[noise]\nq_std = true\n", "[noise] q_std must be a number, got true"),
    ("twin.toml", '[noise]\nv_std = "1e-3"\n', "[noise] v_std must be a number, got '1e-3'"),
    ("twin.toml", "[noise]\nq_std = -1e-5\n", "[noise] q_std must be a finite number >= 0"),
    ("twin.toml", "noise = 3\n", "[noise] must be a table"),
    ("twin.toml", BINARY, "is not a UTF-8 text file"),
    ("twin.toml", FOLDER, "is a folder, not a file"),
    ("twin.toml", "", "is empty"),
    ("twin.toml", " \n\n", "is empty"),
    ("twin.yaml", "- friction\n- delay\n", "must hold key = value pairs at its top level"),
    ("twin.json", "[1, 2]", "must hold key = value pairs at its top level, got a list"),
    ("twin.yaml", "delay:\n  seconds: yes\n", "[delay] seconds must be a number, got true"),
]


@pytest.mark.parametrize(("name", "content", "message"), TWIN_CASES)
def test_bad_twin_file_is_refused_naming_it(tmp_path, capsys, name, content, message):
    path = write_input(tmp_path, name, content)
    err = run_refused(tmp_path, capsys, ["--twin", str(path)])
    assert f"twin file '{path}'" in err and message in err


def test_twin_file_accepts_yaml_floats_without_a_dot(tmp_path):
    # PyYAML (YAML 1.1) reads 4e-3 as a string; the twin reader uses YAML 1.2 floats.
    path = write_input(tmp_path, "twin.yaml", "delay:\n  seconds: 4e-3\nnoise:\n  q_std: 2e-5\n")
    cfg = load_twin_config(path)
    assert cfg.delay == 0.004 and cfg.noise.q_std == 2e-5


def test_twin_config_round_trips_through_its_dict():
    # What study.json stores must read back unchanged under the stricter checks.
    text = "[friction]\ncompensation = false\n[delay]\nseconds = 0.004\n[noise]\n"
    cfg = TwinConfig.from_dict(tomllib.loads(text))
    assert TwinConfig.from_dict(cfg.to_dict()) == cfg


def test_twin_config_in_python_refuses_a_boolean_delay():
    with pytest.raises(InputError, match="delay must be a number, got true"):
        TwinConfig(delay=True)


# --- params files -------------------------------------------------------------------

PARAMS_CASES = [
    ("p.toml", BINARY, "is not a UTF-8 text file"),
    ("p.toml", FOLDER, "is a folder; give a parameter file"),
    ("p.toml", "", "is empty"),
    ("p.yaml", "- 1\n- 2\n", "must hold key = value pairs at its top level, got a list"),
    ("p.yaml", "just a string\n", "must hold key = value pairs at its top level, got a string"),
    ("p.yaml", "Kp: yes\n", "Kp must be a number, got true (a boolean)"),
    ("p.json", '{"Kd": true}', "Kd must be a number, got true (a boolean)"),
    ("p.toml", 'w_pos = "1e5"\n', "w_pos must be a number, got '1e5' (a string); write e.g."),
    ("p.toml", "Kp_c = [1.0, true, 1.0]\n", "Kp_c[1] must be a number"),
    ("p.json", '{"Kp": NaN}', "Kp must be finite and >= 0"),
]


@pytest.mark.parametrize(("name", "content", "message"), PARAMS_CASES)
def test_bad_params_file_is_refused_naming_it(tmp_path, capsys, name, content, message):
    path = write_input(tmp_path, name, content)
    err = run_refused(tmp_path, capsys, ["--params", str(path)])
    assert f"params file '{path}'" in err and message in err


# --- the trajectory's own checks (the Python API, e.g. for tune) ---------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"tilt_deg": 400.0}, "tilt must be a finite angle between -90 and 90"),
        ({"tilt_deg": float("nan")}, "tilt must be a finite angle"),
        ({"kind": "circle", "tilt_deg": 5.0}, "a circle has none"),
        ({"size": float("nan")}, "trajectory size must be > 0 m"),
    ],
)
def test_make_trajectory_refuses_as_input_error(kwargs, message):
    with pytest.raises(InputError, match=message):
        make_trajectory(**kwargs)

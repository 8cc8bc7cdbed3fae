import re

import numpy as np
import pytest

from twin_cosim.controller.params import MpcParams, ParamsError, load_params


@pytest.mark.parametrize("suffix", [".toml", ".yaml", ".json"])
def test_round_trip(tmp_path, suffix):
    p = MpcParams(w_pos=4.1e4, Kp=28.7, Kp_c=(7.8, 6.5, 89.2))
    path = tmp_path / f"params{suffix}"
    p.save(path)
    assert load_params(path) == p


def test_defaults_are_the_papers():
    np.testing.assert_array_equal(
        MpcParams().theta(), [1e5, 1e-4, 1e-2, 1e-3, 1, 1, 1, 1, 1, 1, 1, 1]
    )
    p = MpcParams()
    assert (p.w_lim_tau, p.w_lim_x) == (10.0, 10.0)


def test_theta_round_trip():
    theta = np.arange(1.0, 13.0)
    assert np.array_equal(MpcParams.from_theta(theta).theta(), theta)


def test_partial_file_keeps_defaults(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("Kp = 12.3\n")
    p = load_params(path)
    assert p.Kp == 12.3 and p.w_pos == 1e5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("w_poss = 1.0\n", "unknown key 'w_poss'"),
        ("Kp = 'high'\n", "Kp must be a number"),
        ("Kd = -1.0\n", "Kd must be finite and >= 0"),
        ("Kp_c = [1.0, 2.0]\n", "Kp_c must be a list of 3 numbers"),
        ("w_pos = nan\n", "w_pos must be finite"),
        ("Kp = = 1\n", "is not valid"),
    ],
)
def test_bad_files(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParamsError, match=message):
        load_params(path)


def test_missing_file(tmp_path):
    with pytest.raises(ParamsError, match="not found"):
        load_params(tmp_path / "nope.toml")


def test_params_error_is_bad_input():
    # The CLI maps InputError to exit code 2 with one line; a ParamsError must be one.
    from twin_cosim.twin.outcome import InputError

    assert issubclass(ParamsError, InputError)


@pytest.mark.parametrize("text", ["w_pos: 1e5\n", "w_pos: 1E+5\n", "w_pos: 100000\n"])
def test_yaml_reads_exponents_without_a_dot_as_numbers(tmp_path, text):
    # PyYAML alone (YAML 1.1) reads 1e5 as the string '1e5'; YAML 1.2, TOML and JSON
    # read a number, and so does the params reader.
    path = tmp_path / "p.yaml"
    path.write_text(text + "w_rot: 1e-4\nKp_c: [1e1, 2, 3.5]\n")
    p = load_params(path)
    assert (p.w_pos, p.w_rot, p.Kp_c) == (1e5, 1e-4, (10.0, 2.0, 3.5))


def test_yaml_keeps_strings_and_special_floats(tmp_path):
    # The 1.2 float rule must not turn words into numbers, nor lose .inf/.nan.
    from twin_cosim.twin.config_files import read_mapping

    path = tmp_path / "x.yaml"
    path.write_text("a: e5\nb: 1e\nc: .inf\nd: -.5\ne: '1e5'\n")
    data = read_mapping(path, "test file")
    assert data["a"] == "e5" and data["b"] == "1e" and data["e"] == "1e5"
    assert data["c"] == float("inf") and data["d"] == -0.5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("Kp = true\n", "Kp must be a number, got true (a boolean)"),
        ('w_pos = "1e5"\n', "write e.g. w_pos = 100000 (no quotes)"),
        ("Kd_c = [1.0, 1.0, false]\n", "Kd_c[2] must be a number"),
        ("Kp_c = 1.0\n", "write e.g. Kp_c = [1.0, 1.0, 1.0]"),
    ],
)
def test_booleans_and_strings_are_not_numbers(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParamsError, match=re.escape(message)):
        load_params(path)


def test_binary_file_names_the_file(tmp_path):
    path = tmp_path / "p.toml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ParamsError, match=re.escape(f"params file '{path}' is not a UTF-8")):
        load_params(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # 0 iterations per call and a run that read "ok" (the MPC doing nothing)
        ("w_pos = 1e308\n", "w_pos = 1e+308 is outside its range (0, 1e+20]"),
        ("w_rot = 1e40\n", "w_rot = 1e+40 is outside its range [0, 1e+20]"),
        ("w_lim_x = 2e20\n", "w_lim_x = 2e+20 is outside its range [0, 1e+20]"),
        ("w_pos = 0.0\n", "w_pos = 0 is outside its range (0, 1e+20] (without it the MPC"),
    ],
)
def test_values_outside_their_range_are_refused_naming_key_value_and_range(tmp_path, text, message):
    from twin_cosim.controller.params import MAX_WEIGHT

    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ParamsError) as e:
        load_params(path)
    assert message in str(e.value) and "\n" not in str(e.value)
    assert MpcParams(w_pos=MAX_WEIGHT, w_tau=0.0, Kp=1e300).w_pos == MAX_WEIGHT  # the ends


def test_a_folder_given_as_the_params_file_names_the_file_to_give(tmp_path):
    with pytest.raises(ParamsError, match="is a folder; give a parameter file"):
        load_params(tmp_path)
    (tmp_path / "best_params.toml").write_text("Kp = 2.0\n")
    with pytest.raises(ParamsError) as e:
        load_params(tmp_path)
    assert f"is a folder; give the file in it: --params {tmp_path / 'best_params.toml'}" in str(
        e.value
    )

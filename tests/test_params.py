import numpy as np
import pytest

from controller.params import MpcParams, ParamsError, load_params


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

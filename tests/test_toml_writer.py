"""The one TOML writer (``twin.config_files.toml_dumps``): what it writes reads back equal
through ``tomllib``, floats bit for bit, and looks as a person writes the project's files."""

import math
import random
import re
import struct
import tomllib

import numpy as np
import pytest

from twin_cosim.controller.params import MpcParams, load_params_with_provenance
from twin_cosim.twin.config_files import toml_dumps
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.model import DhDeltas
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.twin_config import NoiseParams, PayloadParams, TwinConfig

FLOATS = [1e-05, 0.1, 1e308, -0.0, 0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308]
FLOATS += [-1.5e-7, 1e16, 123456789.125, 0.30000000000000004, math.inf, -math.inf]
STRINGS = ['say "hi"', "C:\\temp\\x", "two\nlines\r\n", "tab\tbell\x07 del\x7f", "é ü 漢 \u2028 🙂"]
STRINGS += ["", "'single'", '"""', "\\u0041 stays text", "nul\x00", "\x1f\x1b[0m"]
KEYS = ["bare_key-1", "key with space", "dotted.key", "", "é", 'quote"key', "back\\slash", "1"]


def bits(value: object) -> object:
    """``value`` with each float as its 8 bytes: equal only if bit for bit (-0.0, nan)."""
    if isinstance(value, float):
        return struct.pack("<d", value)
    if isinstance(value, dict):
        return {k: bits(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [bits(v) for v in value]
    return value


def round_trip(value: dict) -> dict:
    back = tomllib.loads(toml_dumps(value))
    assert bits(back) == bits(value)
    return back


def test_every_kind_of_value_reads_back_bit_for_bit():
    nested = {
        "floats": FLOATS,
        "strings": STRINGS,
        "ints": [0, -1, 2**63 - 1, -(2**63)],
        "flags": [True, False],
        "empty": [],
        "nested": [[1, 2], [3.5], []],
        "inline": [{"a": 1, "key with space": {"b": [0.1]}}, {}],
        "nan": math.nan,
        "negative_nan": -math.nan,
        **{k: k for k in KEYS},
        "deeper": {"empty_table": {}, "only_tables": {"leaf": {"x": 1e-05}}},
    }
    value = {"top": 1.0, "s": STRINGS[0], "table": nested, "dotted.table": {"x": -0.0}}
    back = round_trip(value)
    assert math.copysign(1.0, back["table"]["negative_nan"]) == -1.0
    assert back["table"]["deeper"]["empty_table"] == {}


def test_random_float_bit_patterns_read_back_exactly():
    rng = random.Random(0)
    patterns = (rng.getrandbits(64).to_bytes(8, "little") for _ in range(3000))
    values = [struct.unpack("<d", b)[0] for b in patterns]
    values = [x for x in values if not math.isnan(x)]  # nan payloads: TOML has one nan
    round_trip({"x": values, "t": {f"k{i}": x for i, x in enumerate(values[:300])}})


def test_numpy_and_tuples_are_written_as_plain_toml():
    text = toml_dumps({"a": np.float64(0.1), "b": (np.int64(3), 2.0), "c": np.float32(0.5)})
    assert text == "a = 0.1\nb = [3, 2.0]\nc = 0.5\n"


def test_lists_stay_on_one_line_and_tables_follow_the_plain_keys():
    text = toml_dumps({"t": {"deep": {"x": 1}}, "Kp_c": [1.0, 1.0, 1.0], "t2": {"v": [0.1] * 6}})
    assert text == (
        "Kp_c = [1.0, 1.0, 1.0]\n\n[t.deep]\nx = 1\n\n[t2]\nv = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n"
    )


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ({"a": {"b": [1, None]}}, "a.b[1]: None cannot be written to a TOML file"),
        ({"a": object()}, "a: <object object"),
        ({"p": "/data/caf\udce9"}, "p: '/data/caf\\udce9' is not valid Unicode"),
        ({"t": {1: 2.0}}, "t.1: the key 1 is not a string"),
        ({"l": [{"k": None}]}, "l[0].k: None cannot be written"),
    ],
)
def test_what_toml_cannot_hold_is_refused_naming_the_key(value, message):
    with pytest.raises(InputError, match=re.escape(message)):
        toml_dumps(value)


def test_a_twin_file_with_every_table_reads_back_equal_and_looks_the_same():
    twin = TwinConfig(
        friction=FrictionParams(),
        delay=0.004,
        noise=NoiseParams(),
        payload=PayloadParams(2.5, (0.0, 0.0, 0.05)),
        armature=(0.1,) * 6,
        kinematics=DhDeltas(a=(0.0, 1e-4, -2e-4, 0.0, 0.0, 0.0)),
    )
    text = twin.to_toml()
    assert TwinConfig.from_dict(tomllib.loads(text)) == twin
    assert bits(tomllib.loads(text)) == bits(twin.to_dict())
    for line in (
        "[payload]\nmass = 2.5\ncom = [0.0, 0.0, 0.05]\n\n[armature]\n",
        "\na = [0.0, 0.0001, -0.0002, 0.0, 0.0, 0.0]\n",
        "\nviscous = [8.0, 8.0, 4.0, 1.5, 1.5, 1.5]\n",
        "\ncompensation = true\n",
        "\n\n[delay]\nseconds = 0.004\n\n[noise]\nq_std = 2e-05\nv_std = 0.001\n",
    ):
        assert line in text


def test_best_params_with_its_provenance_reads_back_exactly(tmp_path):
    twin = TwinConfig(friction=FrictionParams(compensation=False), delay=0.004)
    prov = {
        "study": '/studies/"quoted" \\ and\nnewline',
        "trial": 7,
        "J": 0.1,
        "theta": [1e5, 1e-4, 1e-2, 1e-3, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        "twin": twin.to_dict(),
        "metrics": {"saturated_fraction": -0.0, "error_max_mm": 1e308, "worst": math.inf},
        "odd": {"key with space": 1e-05},
    }
    params = MpcParams(w_pos=4.1e4, Kp=28.7, Kp_c=(7.8, 6.5, 89.2))
    path = tmp_path / "best_params.toml"
    params.save(path, prov)
    back, back_prov = load_params_with_provenance(path)
    assert back == params and bits(back_prov) == bits(prov)
    text = path.read_text()
    assert text.startswith("# twin-cosim controller parameters (SI units)\nw_pos = 41000.0\n")
    assert "\nKp_c = [7.8, 6.5, 89.2]\n" in text
    assert "\n\n# where these values come from (twin-cosim tune)\n[provenance]\n" in text
    assert "\n\n[provenance.twin.delay]\nseconds = 0.004\n" in text
    assert '\n"key with space" = 1e-05\n' in text


def test_a_study_path_toml_cannot_hold_is_refused_before_writing(tmp_path):
    """A folder named in another encoding reaches Python as a lone surrogate: one line
    naming the key, not a UnicodeEncodeError from deep in the write."""
    path = tmp_path / "best_params.toml"
    with pytest.raises(InputError, match=r"provenance\.study: .* is not valid Unicode"):
        MpcParams().save(path, {"study": "/studies/caf\udce9"})
    assert list(tmp_path.iterdir()) == []

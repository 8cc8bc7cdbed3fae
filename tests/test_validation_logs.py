"""validation.logs.read_log: the three formats round-trip exact values, columns= reads only
what is asked, and every kind of bad log is one InputError naming the file and the problem."""

import gzip
import math
import re

import numpy as np
import pyarrow.parquet as pq
import pytest

from twin_cosim.twin.outcome import InputError
from twin_cosim.validation.logs import RUN_JOINTS, RobotLog, read_log

Q = np.array(
    [
        [-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411],
        [-0.0070412, -1.66363039, 2.06674713, -1.97391308, -1.57079634, -0.0070412],
        [-0.0070413, -1.6636304, 2.06674714, -1.97391309, -1.57079635, 3.14159265358979],
    ]
)
T = np.array([1234.002, 1234.004, 1234.006])


def header(delim=","):
    cols = ["timestamp"]
    cols += [f"actual_q_{i}" for i in range(6)]
    cols += [f"actual_qd_{i}" for i in range(6)]
    cols += ["speed_scaling", "output_int_register_12", "output_int_register_13"]
    return delim.join(cols)


def rows(delim=","):
    out = []
    for k in range(len(T)):
        vals = [T[k], *Q[k], *(0.1 * Q[k] + k), 1.0 - 0.25 * k, 7.0 + k, -k]
        out.append(delim.join(repr(float(v)) for v in vals))
    return out


def write(path, lines, compress=False):
    text = "\n".join(lines) + "\n"
    if compress:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


def good(tmp_path, name="log.csv", delim=",", compress=False):
    return write(tmp_path / name, [header(delim), *rows(delim)], compress)


def check_values(log: RobotLog):
    assert len(log) == 3 and log.duplicates_dropped == 0
    np.testing.assert_array_equal(log.t, T)
    np.testing.assert_array_equal(log.get("actual_q"), Q)
    np.testing.assert_array_equal(log.get("actual_qd"), 0.1 * Q + np.arange(3)[:, None])
    assert log.get("speed_scaling").shape == (3, 1)
    np.testing.assert_array_equal(log.get("speed_scaling")[:, 0], [1.0, 0.75, 0.5])
    # register 12 is not component 12 of a vector: it keeps its own name
    np.testing.assert_array_equal(log.get("output_int_register_12")[:, 0], [7.0, 8.0, 9.0])
    assert not log.has("output_int_register")


@pytest.mark.parametrize(
    ("name", "delim", "compress", "fmt"),
    [
        ("log.csv", ",", False, "ur_rtde"),
        ("log.csv", " ", False, "record.py"),
        ("log.csv.gz", ",", True, "ur_rtde"),
        ("log.csv.gz", " ", True, "record.py"),
    ],
)
def test_csv_round_trip(tmp_path, name, delim, compress, fmt):
    path = good(tmp_path, name, delim, compress)
    log = read_log(str(path))
    assert log.format == fmt and log.path == path
    check_values(log)
    assert log.has("actual_q", "actual_qd") and not log.has("actual_q", "target_q")
    assert set(log.columns) == {
        "speed_scaling",
        "output_int_register_12",
        "output_int_register_13",
        "actual_q",
        "actual_qd",
    }


def test_columns_reads_only_those(tmp_path, monkeypatch):
    import pyarrow.csv as pacsv

    path = good(tmp_path)
    included = []
    real = pacsv.read_csv

    def spy(*args, **kwargs):
        included.append(list(kwargs["convert_options"].include_columns))
        return real(*args, **kwargs)

    monkeypatch.setattr(pacsv, "read_csv", spy)
    log = read_log(path, columns=["actual_q", "timestamp"])
    assert included == [["timestamp", *(f"actual_q_{i}" for i in range(6))]]
    assert list(log.columns) == ["actual_q"]
    np.testing.assert_array_equal(log.get("actual_q"), Q)
    with pytest.raises(InputError, match=r"has no column 'actual_qd' \(read: actual_q\)"):
        log.get("actual_qd")


def test_exact_duplicates_are_dropped(tmp_path):
    r = rows()
    path = write(tmp_path / "dup.csv", [header(), r[0], r[1], r[1], r[1], r[2]])
    log = read_log(path)
    assert log.duplicates_dropped == 2
    check_values(RobotLog(log.path, log.format, log.t, log.columns, 0))


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    from twin_cosim.controller.closed_loop import simulate
    from twin_cosim.controller.run_config import RunConfig

    out = tmp_path_factory.mktemp("run") / "run"
    simulate(RunConfig(stop_time=0.05), out_dir=out, progress=False)
    return out


def test_run_folder_round_trip(run_folder):
    ts = pq.read_table(run_folder / "timeseries.parquet").to_pandas()
    for given in (run_folder, run_folder / "timeseries.parquet"):
        log = read_log(given)
        assert log.format == "run" and log.path == run_folder / "timeseries.parquet"
        assert len(log) == len(ts) == 25 and log.duplicates_dropped == 0
        np.testing.assert_array_equal(log.t, ts["t"].to_numpy())
        np.testing.assert_array_equal(
            log.get("actual_q"), ts[[f"q_{j}" for j in RUN_JOINTS]].to_numpy()
        )
        np.testing.assert_array_equal(
            log.get("actual_qd"), ts[[f"v_{j}" for j in RUN_JOINTS]].to_numpy()
        )
        np.testing.assert_array_equal(
            log.get("target_moment"), ts[[f"u_{j}" for j in RUN_JOINTS]].to_numpy()
        )
        np.testing.assert_array_equal(
            log.get("actual_TCP_position"), ts[["p_x", "p_y", "p_z"]].to_numpy()
        )
        assert log.get("saturated").shape == (25, 1)
        assert not log.has("actual_TCP_pose")
    log = read_log(run_folder, columns=["actual_q"])
    assert list(log.columns) == ["actual_q"]


def test_run_missing_columns_asked_for(run_folder):
    with pytest.raises(InputError, match=r"lacks the column\(s\) asked for: actual_TCP_pose;"):
        read_log(run_folder, columns=["actual_TCP_pose"])


# --- bad input, one by one -----------------------------------------------------------


def bad(path, pattern, **kwargs):
    with pytest.raises(InputError) as e:
        read_log(path, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    assert re.search(pattern, msg), msg
    return msg


def test_missing_path(tmp_path):
    bad(tmp_path / "nope.csv", r"not found")


def test_folder_without_timeseries(tmp_path):
    bad(tmp_path, r"is a folder without timeseries.parquet; give a run folder .*\.csv\.gz")


def test_empty_file(tmp_path):
    (tmp_path / "e.csv").write_text("")
    bad(tmp_path / "e.csv", r"is empty")
    write(tmp_path / "e.csv.gz", [""], compress=True)
    bad(tmp_path / "e.csv.gz", r"is empty")


def test_header_only(tmp_path):
    bad(write(tmp_path / "h.csv", [header()]), r"has a header but no data rows")


def test_semicolons(tmp_path):
    path = write(tmp_path / "s.csv", [header(";"), *rows(";")])
    bad(path, r"is semicolon-separated .*re-export it with commas")


def test_binary_file(tmp_path):
    (tmp_path / "b.csv").write_bytes(bytes(range(256)) * 10)
    bad(tmp_path / "b.csv", r"is not a text CSV file")
    (tmp_path / "b.csv.gz").write_bytes(b"PK\x03\x04 not gzip at all")
    bad(tmp_path / "b.csv.gz", r"is not a readable gzip file")


def test_unsupported_suffix(tmp_path):
    (tmp_path / "log.xlsx").write_text("x")
    bad(tmp_path / "log.xlsx", r"unsupported suffix; give \.csv, \.csv\.gz, \.parquet")


def test_no_timestamp(tmp_path):
    path = write(tmp_path / "n.csv", ["time,actual_q_0", "0,1"])
    bad(path, r"has no timestamp column \(header: 'time', 'actual_q_0'\)")


def test_vector_missing_component(tmp_path):
    cols = ["timestamp", *(f"actual_q_{i}" for i in range(5))]
    path = write(tmp_path / "m.csv", [",".join(cols), ",".join(["0.0"] * 6)])
    bad(path, r"actual_q with missing components: no actual_q_5 \(a vector needs actual_q_0")


def test_non_numeric(tmp_path):
    r = rows()
    r[1] = r[1].replace(repr(float(Q[1, 2])), "abc")
    path = write(tmp_path / "x.csv", [header(), *r])
    bad(path, r"non-numeric value 'abc' in column actual_q_2 at line 3")


def test_row_cut_off(tmp_path):
    r = rows()
    path = write(tmp_path / "c.csv", [header(), *r, r[0][:20]])
    bad(path, r"row of 3 fields at line 5 where the header has 16")


@pytest.mark.parametrize(
    ("value", "shown"), [("", "is empty"), ("nan", "is nan"), ("inf", "is inf")]
)
def test_empty_or_nan_cell(tmp_path, value, shown):
    r = rows()
    r[2] = r[2].replace(repr(float(0.1 * Q[2, 4] + 2)), value)
    path = write(tmp_path / "e.csv", [header(), *r])
    bad(path, rf"actual_qd_4 {shown} at line 4; a log needs a finite number")


def test_time_backwards(tmp_path):
    r = rows()
    path = write(tmp_path / "t.csv", [header(), r[0], r[2], r[1]])
    bad(path, r"time goes backwards at line 4: 1234.004 s after 1234.006 s at line 3")


def test_repeated_time_different_values_keeps_the_first(tmp_path):
    """ur_rtde's recorder writes such rows (an old timestamp with newer values): the
    first row of a time is kept, the others dropped and counted, apart from exact
    duplicates."""
    r = rows()
    torn = r[1].replace(",0.75,", ",0.5,")
    assert torn != r[1]
    path = write(tmp_path / "t.csv", [header(), r[0], r[1], torn, r[1], r[2]])
    log = read_log(path)
    assert len(log) == 3 and log.repeated_times_dropped == 2 and log.duplicates_dropped == 0
    np.testing.assert_array_equal(log.t, [1234.002, 1234.004, 1234.006])
    assert ",0.75," in r[1] and 0.5 not in log.get("actual_qd")[1]


def test_degrees(tmp_path):
    r = rows()
    r[1] = r[1].replace(repr(float(Q[1, 1])), "-95.3")
    path = write(tmp_path / "d.csv", [header(), *r])
    bad(path, r"actual_q_1 = -95.3 at line 3 looks like degrees .*ur_rtde logs radians")
    # a wrist at pi (Q[2, 5]) is radians: read without complaint
    assert math.isclose(read_log(good(tmp_path)).get("actual_q")[2, 5], math.pi)


def test_over_2_gib(tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as f:
        f.truncate(2 * 1024**3 + 1)  # sparse: no disk used
    bad(path, r"is 2\.0 GiB, over the 2 GiB a log may have; cut it into time windows")


def test_columns_the_log_lacks(tmp_path):
    path = good(tmp_path)
    bad(
        path,
        r"lacks the column\(s\) asked for: target_q, joint_temperatures; it has: "
        r"speed_scaling, .*actual_q, actual_qd",
        columns=["actual_q", "target_q", "joint_temperatures"],
    )


def test_not_parquet(tmp_path):
    (tmp_path / "timeseries.parquet").write_text("t,q\n0,1\n")
    bad(tmp_path, r"is not a readable Parquet file")

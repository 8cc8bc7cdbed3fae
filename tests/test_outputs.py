"""Result folders: one writer at a time, a result of one command never replaced by
another's, and nothing at the destination lost at the commit."""

import subprocess
import sys
import time

import pytest

from twin_cosim.cli import main
from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.outputs import STAMP, DestinationTakenError, ResultFolder

RUN = ["run", "--plant", "pinocchio", "--quiet"]


def _committed(path, marker="config.json", **kw):
    folder = ResultFolder(path, marker=marker, **kw)
    staging = folder.open()
    (staging / marker).write_text("{}")
    return folder.commit()


def test_a_second_writer_of_one_folder_is_refused_until_the_first_commits(tmp_path):
    out = tmp_path / "runs" / "x"
    first = ResultFolder(out)
    second = ResultFolder(out)  # both pass the checks: nothing is there yet
    staging = first.open()
    with pytest.raises(InputError, match=r"is being written by process \d+; wait for it"):
        second.open()
    (staging / "config.json").write_text("{}")
    first.commit()
    assert not (tmp_path / "runs" / ".x.lock").exists()
    # the first result is now there: the second, checked before it, is judged again
    with pytest.raises(InputError, match="holds an earlier result; pass --overwrite"):
        second.open()
    assert sorted(p.name for p in out.iterdir()) == [STAMP, "config.json"]


def test_a_folder_that_appears_at_the_destination_meanwhile_is_kept(tmp_path):
    out = tmp_path / "x"
    folder = ResultFolder(out)
    staging = folder.open()
    (staging / "config.json").write_text("{}")
    out.mkdir()
    (out / "notes.txt").write_text("someone else's")
    with pytest.raises(DestinationTakenError, match=r"holds no earlier result.*kept in"):
        folder.commit()
    assert (out / "notes.txt").read_text() == "someone else's"
    assert (staging / "config.json").exists()  # this result, staged, named in the message


def test_overwrite_replaces_only_a_result_of_the_same_command(tmp_path):
    out = _committed(tmp_path / "x", "config.json")  # a run's folder
    (out / "summary.json").write_text("{}")  # a run writes one too
    with pytest.raises(InputError, match="holds a result of 'run', not of 'deploy'"):
        ResultFolder(out, overwrite=True, marker="summary.json", what="deploy folder")
    assert (out / STAMP).read_text() == "run\n"
    _committed(out, "config.json", overwrite=True)  # the same command may


@pytest.mark.parametrize("stamp", [b"\xff\xfebin", b"", b"a b\n"])
def test_a_stamp_that_does_not_name_a_command_is_refused_in_one_line(tmp_path, capsys, stamp):
    out = _committed(tmp_path / "x", "config.json")
    (out / STAMP).write_bytes(stamp)
    rc = main([*RUN, "--stop-time", "0.1", "--out", str(out), "--overwrite"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "holds a .twin-cosim file that does not read as the name of a command" in err
    assert (out / STAMP).read_bytes() == stamp  # nothing replaced, nothing staged beside
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


def test_two_runs_into_one_folder_one_is_refused(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen(
        [sys.executable, "-m", "twin_cosim", *RUN, "--stop-time", "3", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob("run.partial-*")):
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        rc = main([*RUN, "--stop-time", "0.1", "--out", str(out)])
    finally:
        assert first.wait(timeout=120) == 0, first.stderr.read()
    assert rc == 2
    assert (out / "summary.json").exists() and (out / STAMP).read_text() == "run\n"

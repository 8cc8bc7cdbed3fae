"""One outcome model: every failure classified once, result folders whole or untouched,
and a time series whose rows belong to their own time."""

import json
import os
import signal
import zipfile

import numpy as np
import pinocchio as pin
import pyarrow.parquet as pq
import pytest

from twin_cosim.cli import main
from twin_cosim.controller.closed_loop import RunConfig, simulate
from twin_cosim.twin.component import Component, ComponentError
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.master import Execution, Observer
from twin_cosim.twin.model import Ur10eDescription
from twin_cosim.twin.outcome import ExitCode, InputError, Terminated, classify, deferred_signals
from twin_cosim.twin.outputs import ResultFolder
from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant
from twin_cosim.twin.twin_config import NoiseParams, TwinConfig

QUICK = ["--stop-time", "0.2", "--quiet"]


class Failing(Component):
    name = "flaky"

    def __init__(self, at_ns: int) -> None:
        super().__init__()
        self.at_ns = at_ns

    def step(self, t_ns, dt_ns):
        if t_ns >= self.at_ns:
            raise np.linalg.LinAlgError("Singular matrix")


def test_a_component_exception_becomes_a_component_failure_naming_it():
    ex = Execution(0.002)
    ex.add(Failing(10_000_000), 500.0)
    out = ex.run(1.0)
    assert isinstance(out.stopped, ComponentError) and out.stopped.code == "error"
    assert out.stopped.reason == "flaky failed at t = 0.010 s: LinAlgError: Singular matrix"
    assert out.t_end_ns == 10_000_000
    # A LinAlgError is a ValueError, yet inside a run it is not bad input.
    assert classify(out.stopped)[0] == ExitCode.COMPONENT_FAILED
    assert classify(InputError("x"))[0] == ExitCode.BAD_INPUT
    assert classify(Terminated())[0] == ExitCode.TERMINATED == 143
    assert classify(KeyboardInterrupt())[0] == ExitCode.INTERRUPTED == 130
    code, msg = classify(RuntimeError("boom"))
    assert code == ExitCode.PROBLEMS and msg.startswith("internal error: RuntimeError: boom")


def test_a_plant_exception_in_a_run_is_exit_4_on_stderr_with_the_log_kept(
    tmp_path, capsys, monkeypatch
):
    real_step = PinocchioPlant.step

    def step(self, t_ns, dt_ns):
        if t_ns >= 100_000_000:
            raise np.linalg.LinAlgError("Singular matrix")
        real_step(self, t_ns, dt_ns)

    monkeypatch.setattr(PinocchioPlant, "step", step)
    out = tmp_path / "run"
    rc = main(["run", "--out", str(out), *QUICK])
    err = capsys.readouterr().err
    assert rc == 4
    assert err.strip() == (
        "twin-cosim run: error: pinocchio failed at t = 0.100 s: LinAlgError: Singular matrix"
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "error" and s["exit_code"] == 4 and s["stopped_at"] == 0.1
    # Rows 0 .. 100 ms: the row of t = 0.1 s (state and command) is recorded before the
    # plant's failing step.
    assert len(pq.read_table(out / "timeseries.parquet")) == 51 == s["tracking_error_mm"]["samples"]


@pytest.mark.parametrize("plant", ["pinocchio", "fmus/ur10e.fmu"])
def test_a_blow_up_is_diverged_exit_3_on_every_plant(plant, fmu_path):
    """Explicit Euler with stiff viscous friction blows up: the one monitor judges it,
    whatever the plant (it was 'component failed' on some plants)."""
    stiff = TwinConfig(friction=FrictionParams(viscous=(500.0,) * 6, compensation=False))
    cfg = RunConfig(
        plant=str(fmu_path) if plant.endswith(".fmu") else plant,
        stop_time=0.1,
        integrator="explicit-euler",
        twin=stiff,
    )
    r = simulate(cfg, progress=False)
    assert r.summary["status"] == "diverged" and r.exit_code == ExitCode.DIVERGED
    reason = r.summary["reason"]
    assert reason.startswith("joint wrist_1 is far beyond its velocity limit at t = 0.004")


def test_an_earlier_run_is_refused_without_overwrite_and_replaced_whole_with_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--out", str(out), "--stop-time", "0.1", "--quiet"]) == 0
    (out / "stale.png").write_text("from an older run")
    before = (out / "summary.json").read_text()
    rc = main(["run", "--out", str(out), *QUICK])
    err = capsys.readouterr().err
    assert rc == 2 and "holds an earlier result; pass --overwrite" in err
    assert (out / "summary.json").read_text() == before
    assert main(["run", "--out", str(out), "--overwrite", *QUICK]) == 0
    assert not (out / "stale.png").exists()
    assert json.loads((out / "summary.json").read_text())["simulated_time"] == 0.2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging left


def test_a_folder_of_other_files_is_never_touched(tmp_path, capsys):
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("...")
    rc = main(["run", "--out", str(mine), "--overwrite", *QUICK])
    assert rc == 2
    assert "is not empty and holds no earlier result" in capsys.readouterr().err
    assert [p.name for p in mine.iterdir()] == ["chapter1.tex"]


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: (d / "f").write_text("x") and d / "f", "is a file; give a folder"),
        (lambda d: d / "f" / "sub", "is a file, not a folder"),
        (lambda d: d / ("n" * 300), "longer than 255 bytes"),
        (lambda d: __import__("pathlib").Path("/proc/twin-cosim-run"), "cannot be written"),
    ],
)
def test_unwritable_output_folders_are_one_line_exit_2(tmp_path, capsys, make, message):
    (tmp_path / "f").write_text("x")
    out = make(tmp_path)
    rc = main(["run", "--out", str(out), *QUICK])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_a_plant_that_cannot_start_writes_nothing(tmp_path, capsys, fmu_path):
    out = tmp_path / "run"
    args = ["--plant", str(fmu_path), "--start-value", "internal_step=-1", *QUICK]
    rc = main(["run", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2 and "the plant cannot start" in err and "internal_step" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_rows_hold_the_state_of_their_own_time_and_the_reference(tmp_path):
    """Row t: the true q at t (the first row is the start pose at t = 0), the true tool0
    position FK(q) of that same row, and p_des(t); with sensor noise too."""
    cfg = RunConfig(stop_time=0.1, twin=TwinConfig(noise=NoiseParams()), seed=3)
    r = simulate(cfg, progress=False)
    cols = r.columns
    ts = r.timeseries
    robot = Ur10eDescription().build()
    data = robot.create_data()
    iq, ip, ides = cols.index("q_shoulder_pan"), cols.index("p_x"), cols.index("p_des_x")
    assert ts[0, 0] == 0.0 and len(ts) == 50
    for row in ts[[0, 17, 49]]:
        pin.framesForwardKinematics(robot.model, data, row[iq : iq + 6])
        np.testing.assert_allclose(
            row[ip : ip + 3], data.oMf[robot.tool_id].translation, atol=1e-12
        )
    from twin_cosim.controller.trajectories import make_trajectory

    traj = make_trajectory("hexagon", 0.10, cfg.task.center, 30.0, "xy", 0.0)
    np.testing.assert_allclose(ts[:, ides : ides + 3], traj.sample(ts[:, 0])[0], atol=1e-15)
    err = np.linalg.norm(ts[:, ip : ip + 3] - ts[:, ides : ides + 3], axis=1)
    np.testing.assert_allclose(r.error, err, atol=0)
    # Without noise, the feedback's measured p is the true one: the same bits.
    r0 = simulate(RunConfig(stop_time=0.1), progress=False)
    row = r0.timeseries[25]
    ip = r0.columns.index("p_x")
    pin.framesForwardKinematics(robot.model, data, row[iq : iq + 6])
    np.testing.assert_allclose(row[ip : ip + 3], data.oMf[robot.tool_id].translation, atol=1e-12)


def test_signals_are_held_while_a_result_is_written():
    seen = []
    with pytest.raises(Terminated), deferred_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        seen.append("finished writing")
    assert seen == ["finished writing"]
    with pytest.raises(KeyboardInterrupt), deferred_signals():
        os.kill(os.getpid(), signal.SIGINT)
        seen.append("again")
    assert seen == ["finished writing", "again"]


_STOPPING = """
import os, signal, sys
from twin_cosim.twin.outcome import Terminated, deferred_signals, stop_on_first_interrupt
with stop_on_first_interrupt():
    try:
        os.kill(os.getpid(), signal.SIGTERM)
    except Terminated:
        print("stopping", flush=True)
        if sys.argv[1] == "held":
            with deferred_signals():  # a second, held while a result is written: then ignored
                os.kill(os.getpid(), signal.SIGINT)
        else:
            os.kill(os.getpid(), signal.SIGINT)  # a second: ignored
        print("wrote what finished", flush=True)
        os.kill(os.getpid(), signal.SIGTERM)  # a third abandons at once
        print("never")
"""


@pytest.mark.parametrize("second", ["held", "direct"])
def test_a_second_signal_while_stopping_is_ignored_and_a_third_abandons(second):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", _STOPPING, second], capture_output=True, text=True)
    assert p.returncode == 143  # the first signal's code
    assert p.stdout.split() == ["stopping", "wrote", "what", "finished"]
    assert p.stderr.count("twin-cosim: stopping, writing what finished") == 1, p.stderr


def test_ctrl_c_inside_a_recorder_write_loses_no_row(tmp_path, monkeypatch):
    """The interrupt lands while a chunk is written (pyarrow's first write): the chunk is
    written whole, then the interrupt is delivered; teardown writes the rest."""
    import pyarrow.parquet as pq_module

    from twin_cosim.twin.observers import TimeSeriesRecorder

    x = np.zeros(2)
    rec = TimeSeriesRecorder({"x": (x, ["a", "b"])}, path=tmp_path / "ts.parquet", chunk_rows=3)
    rec.setup(0)
    real_writer = pq_module.ParquetWriter

    def interrupted_writer(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return real_writer(*args, **kwargs)

    monkeypatch.setattr(pq_module, "ParquetWriter", interrupted_writer)
    with pytest.raises(KeyboardInterrupt):
        for i in range(5):
            x[:] = i, -i
            rec.observe(i * 2_000_000)
    assert i == 2  # the interrupt came out of the first chunk's write, after it
    x[:] = 3, -3
    rec.observe(3 * 2_000_000)
    rec.teardown()
    table = pq.read_table(tmp_path / "ts.parquet").to_pandas()
    assert table["a"].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert table["b"].tolist() == [0.0, -1.0, -2.0, -3.0]


def test_result_folder_discard_leaves_nothing(tmp_path):
    folder = ResultFolder(tmp_path / "a" / "b" / "run")
    staging = folder.open()
    (staging / "x").write_text("partial")
    folder.discard()
    assert list(tmp_path.iterdir()) == []


class Closing(Component):
    name = "closing"

    def __init__(self) -> None:
        super().__init__()
        self.closed = False

    def step(self, t_ns, dt_ns):
        pass

    def teardown(self):
        self.closed = True


class BrokenFile(Observer):
    def teardown(self):
        raise OSError(28, "No space left on device")


def test_a_failing_teardown_frees_the_rest_and_is_the_runs_outcome():
    ex = Execution(0.002)
    c = ex.add(Closing(), 500.0)
    ex.observe(BrokenFile(), 500.0)
    out = ex.run(0.01)
    assert c.closed  # the component was torn down although the observer's teardown failed
    assert isinstance(out.stopped, ComponentError)
    assert out.stopped.reason == (
        "BrokenFile failed at t = 0.010 s: OSError: [Errno 28] No space left on device"
    )


def test_an_fmu_whose_archive_is_corrupt_is_a_one_line_problem(tmp_path, capsys, fmu_path):
    """A CRC mismatch inside the zip (zipfile.BadZipFile) was an internal error."""
    bad = tmp_path / "crc.fmu"
    with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(bad, "w", zipfile.ZIP_STORED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info.filename))
    data = bytearray(bad.read_bytes())
    start = data.find(b"\x7fELF")
    data[start + 5000 : start + 5016] = b"\x00" * 16  # inside the binary: its CRC fails
    bad.write_bytes(bytes(data))
    assert main(["fmu", "validate", str(bad)]) == 1
    capsys.readouterr()
    out = tmp_path / "run"
    rc = main(["run", "--plant", str(bad), "--out", str(out), *QUICK])
    err = capsys.readouterr().err
    assert rc == 2 and "corrupt" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallow
def test_an_interrupt_a_callback_swallowed_is_raised_again_at_the_next_safe_point():
    """JAX's garbage-collection hook ignores exceptions: a Ctrl-C raised inside it was
    lost, and a study ran to its end with exit 0. ``raise_if_interrupted`` raises it
    again where the job looks (the study's loop), and only while it is in force."""
    import gc

    from twin_cosim.twin.outcome import raise_if_interrupted, stop_on_first_interrupt

    swallowed = []

    def callback(phase, info):  # a library's hook: what it raises is "ignored"
        if phase == "start" and not swallowed:
            swallowed.append(True)
            os.kill(os.getpid(), signal.SIGINT)
            sum(range(1000))  # the handler runs between these bytecodes, in the callback

    gc.callbacks.append(callback)
    try:
        with stop_on_first_interrupt():
            gc.collect()  # the KeyboardInterrupt is raised in the callback, and ignored
            assert swallowed
            with pytest.raises(KeyboardInterrupt):
                raise_if_interrupted()
    finally:
        gc.callbacks.remove(callback)
    raise_if_interrupted()  # outside it: nothing pending, nothing raised


def test_every_end_a_summary_names_has_one_exit_code():
    from twin_cosim.twin.outcome import status_code

    ends = {"ok": 0, "completed": 0, "diverged": 3, "error": 4, "interrupted": 130,
            "terminated": 143, "limits": 6, "robot": 6, "plan_age": 6}  # fmt: skip
    assert {s: int(status_code(s)) for s in ends} == ends

"""deploy against the twin: the real-time loop (MPC in its own process), every watchdog's
trigger and the stop path, Ctrl-C, the gates, the files (the RTDE log read back by
validate). Short tasks in real time: each run costs its task time plus the MPC
process's start (~2 s)."""

import json
import multiprocessing as mp
import os
import re
import signal
import threading
from dataclasses import replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from twin_cosim.cli import main
from twin_cosim.controller.deploy import DeployConfig, deploy
from twin_cosim.controller.realtime import _Guard, prepare, run_realtime
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.controller.twin_io import TwinIO
from twin_cosim.controller.watchdogs import Watchdogs
from twin_cosim.tuning import StudySettings, TwinProblem, run_study
from twin_cosim.twin.outcome import InputError
from twin_cosim.validation.logs import read_log

TASK = RunConfig(stop_time=0.4)
# This machine runs the tests beside the loop: watchdogs that let the other triggers be
# seen. (The default parameters swing the wrists past their speed limit within 0.05 s:
# tests that run past that use the tuned file's, which stay under 0.6 of it in 0.4 s.)
LENIENT = Watchdogs(velocity_fraction=1.0, max_misses=10_000, max_plan_age_s=0.5)


@pytest.fixture(scope="module")
def params(tmp_path_factory):
    """A tuned file with provenance: a tiny high-fidelity study of the task."""
    folder = tmp_path_factory.mktemp("study") / "s"
    settings = StudySettings(method="vanilla", n_init=2, iterations=0, workers=2, seed=0,
                             fidelity="high")  # fmt: skip
    run_study(settings, TwinProblem(task=TASK), folder)
    return folder / "best_params.toml"


def _twin_run(config: RunConfig, watchdogs: Watchdogs, io_class=TwinIO):
    _, robot, q0 = prepare(config)
    io = io_class(config, robot, q0)
    io.connect()
    try:
        return run_realtime(config, io, watchdogs), io
    finally:
        io.close()


def test_the_dry_run_writes_what_validate_reads(params, tmp_path, capsys):
    out = tmp_path / "dep"
    lenient = tmp_path / "watchdogs.toml"  # a busy test machine may miss a deadline
    lenient.write_text("max_misses = 10000\nmax_plan_age_s = 0.5\n")
    args = ["deploy", "--params", str(params), "--stop-time", "0.4", "--out", str(out),
            "--watchdogs", str(lenient)]  # fmt: skip
    assert main(args) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["where"] == "twin" and s["periods"] == 200
    # 250 Hz over 0.4 s: 100 when every call made its tick. A machine busy with other
    # jobs misses many (60 of 100 beside two studies and this suite on two cores): the
    # count is the wall clock's, so only its bounds are the twin's.
    assert 1 <= s["mpc"]["calls"] <= 100
    assert s["gates"]["forced"] == [] and s["gates"]["provenance"]["fidelity"] == "high"
    assert 0.0 <= s["plan_age_ms"]["p50"] <= 8.0 and s["tracking_error_mm"]["max"] < 5.0
    assert {"rtde_log.csv", "loop.parquet", "config.json", "params.toml", "path.png"} <= {
        p.name for p in out.iterdir()
    }
    log = read_log(out / "rtde_log.csv")
    assert log.format == "ur_rtde" and len(log) == 200
    assert log.has("actual_q", "actual_qd", "target_moment", "actual_TCP_pose")
    # validate knows the task (config.json beside the log) and reruns it on the twin.
    val = tmp_path / "val"
    assert main(["validate", str(out / "rtde_log.csv"), "--replay", "none", "--out", str(val)]) in (
        0,
        5,
    )
    loop = json.loads((val / "validation.json").read_text())["checks"]["closed_loop"]
    assert loop["status"] == "ok"
    assert "twin: the task ran to its end after 0.40 s" in capsys.readouterr().out


def test_one_core_is_said_before_the_run_and_kept(params, tmp_path, capsys, monkeypatch):
    """On one core the MPC's process and the 500 Hz loop share it: said, and recorded."""
    import twin_cosim.controller.deploy as deploy_module

    monkeypatch.setattr(deploy_module.os, "sched_getaffinity", lambda pid: {0})
    out = tmp_path / "dep"
    lenient = tmp_path / "watchdogs.toml"
    lenient.write_text("max_misses = 10000\nmax_plan_age_s = 1.0\nvelocity_fraction = 1.0\n")
    args = ["deploy", "--params", str(params), "--stop-time", "0.1", "--out", str(out),
            "--watchdogs", str(lenient)]  # fmt: skip
    assert main(args) == 0
    said = "warning: this process may run on 1 core; the MPC's process and the 500 Hz loop"
    assert said in capsys.readouterr().err
    gates = json.loads((out / "summary.json").read_text())["gates"]
    assert len(gates["warnings"]) == 1 and gates["warnings"][0].startswith(said)


def _edited(params, path, line: str, value: str):
    """A copy of the tuned file with its one ``line`` (``key = value``) given ``value``."""
    text = params.read_text()
    assert text.count(line) == 1
    key = line.split(" = ")[0]
    quoted = f'"{value}"' if '"' in line else value
    path.write_text(text.replace(line, f"{key} = {quoted}"))
    return path


def test_the_task_is_the_one_the_parameters_were_tuned_for(params, tmp_path, capsys):
    """Without task flags deploy runs the task of the file's provenance (here edited to a
    circle); a flag that changes it is refused unless --force. --delay changes the dry
    run's realistic twin, friction kept."""
    circle = _edited(params, tmp_path / "circle.toml", 'trajectory = "hexagon"', "circle")
    lenient = tmp_path / "watchdogs.toml"
    lenient.write_text("max_misses = 10000\nmax_plan_age_s = 0.5\n")
    out = tmp_path / "dep"
    args = ["deploy", "--params", str(circle), "--stop-time", "0.2", "--delay", "0.006",
            "--out", str(out), "--watchdogs", str(lenient)]  # fmt: skip
    assert main(args) == 0
    twin = json.loads((out / "config.json").read_text())["config"]["twin"]
    assert twin["delay"] == {"seconds": 0.006} and twin["friction"]["viscous"][0] == 8.0
    task = json.loads((out / "summary.json").read_text())["gates"]["task"]
    assert task["source"] == "as tuned, changed by --stop-time"
    assert task["description"].startswith("circle (radius 0.1 m) in xy at (-0.69, -0.17, 0.45)")
    assert json.loads((out / "config.json").read_text())["config"]["trajectory"] == "circle"
    hexagon = [*args[:-4], "--trajectory", "hexagon", "--out", str(tmp_path / "hex")]
    capsys.readouterr()
    assert main(hexagon) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "(trajectory 'circle' there, 'hexagon' here)" in err
    assert not (tmp_path / "hex").exists()
    # the API's default is the same: the recorded task, its 0.4 s included
    api = deploy(DeployConfig(params=circle, out=tmp_path / "api", watchdogs=LENIENT))
    assert api["exit_code"] == 0 and api["periods"] == 200
    assert api["gates"]["task"]["source"] == "as tuned"
    assert api["gates"]["task"]["description"] == (
        "circle (radius 0.1 m) in xy at (-0.69, -0.17, 0.45), 30 s, stop at 0.4 s, MPC 250 Hz "
        "(interpolate; 20 nodes x 2.5 ms, at most 10 iterations, th_stop 0.1)"
    )


def test_a_payload_from_the_tuned_task_and_the_twin_file_names_both(params, tmp_path, capsys):
    loaded = _edited(params, tmp_path / "loaded.toml", "payload_mass = 0.0", "2.0")
    twin = tmp_path / "twin.toml"
    twin.write_text("[payload]\nmass = 2.1\n")
    out = tmp_path / "dep"
    rc = main(["deploy", "--params", str(loaded), "--twin", str(twin), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and not out.exists()
    assert "the payload is given twice: 2 kg by the task (as tuned) and by the --twin file's" in err


@pytest.mark.parametrize(
    ("changes", "message"),
    [({"duration": 0.01, "stop_time": None}, "the task's path alone needs"),
     ({"duration": 1e15, "stop_time": None}, "deploy runs at most 3600 s"),
     ({"stop_time": 1e5}, "--stop-time 100000 s: deploy runs at most 3600 s")],
)  # fmt: skip
def test_a_task_too_short_or_too_long_is_refused_in_one_line(params, tmp_path, changes, message):
    task = TASK.with_fields(**changes)
    with pytest.raises(InputError, match=re.escape(message)):
        deploy(DeployConfig(params=params, task=task, out=tmp_path / "d", force=True))
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    ("watchdogs", "code", "reason"),
    [
        (Watchdogs(velocity_fraction=0.01), "limits", "near its speed limit"),
        (Watchdogs(joint_margin_rad=3.0), "limits", "joint elbow at 2.067 rad, near its limit"),
        (Watchdogs(max_tracking_error_m=1e-4), "tracking", "tracking error"),
        (Watchdogs(max_plan_age_s=1e-3), "plan_age", "the MPC's plan is"),
        (Watchdogs(max_misses=0, miss_tolerance_s=0.0), "deadline", "periods started over"),
    ],
)
def test_each_watchdog_stops_the_twin(watchdogs, code, reason):
    result, io = _twin_run(TASK, watchdogs)
    assert result.stop.code == code and reason in result.stop.reason
    assert io.problem() == "the twin was stopped"  # io.stop() ran
    assert len(result.rows) >= 1 and np.isfinite(result.rows[:, 5:11]).all()


@pytest.mark.parametrize("compiled", ["1", "0"])
def test_saturation_and_non_finite_trip_the_guard(monkeypatch, compiled):
    from twin_cosim.twin.model import Ur10eDescription

    monkeypatch.setenv("TWIN_COSIM_COMPILED", compiled)
    z = np.zeros(6)
    q, v, tau = np.array([0.1, -1.2, 1.4, -1.5, -1.5, 0.2]), z.copy(), z.copy()
    g = _Guard(Watchdogs(max_saturated_s=0.01), Ur10eDescription().build(), q, v, tau)
    assert g.check(0.0, 0.0, 0.0, 0.0, True, True) is None
    assert g.check(0.008, 0.0, 0.0, 0.0, True, True) is None
    assert g.check(0.012, 0.0, 0.0, 0.0, True, True).code == "saturation"
    tau[2] = np.nan
    assert g.check(0.014, 0.0, 0.0, 0.0, False, False).code == "non_finite"
    tau[2] = 0.0
    for state in (q, v):
        state[3], kept = np.inf, state[3]
        assert g.check(0.016, 0.0, 0.0, 0.0, False, True).code == "non_finite"
        state[3] = kept
    assert g.check(0.018, 0.0, 0.0, 0.0, False, True) is None


def test_saturated_gains_on_the_twin_stop_it():
    stiff = replace(TASK, params=replace(TASK.params, Kp=1e6))
    # Saturated from the first period: held longer than 1 ms, the second period stops it,
    # before the speed the saturated torque builds is checked (the guard asks in order)
    result, _ = _twin_run(stiff, Watchdogs(max_saturated_s=0.001, max_tracking_error_m=1.0))
    assert result.stop.code == "saturation", result.stop
    assert result.stop.reason == "torque saturated for 0.002 s" and len(result.rows) == 2
    assert result.rows[:, 4].tolist() == [1.0, 1.0]  # both periods saturated


class _LosesConnection(TwinIO):
    def problem(self):
        return "lost connection" if self._k > 60 else super().problem()


@pytest.fixture(scope="module")
def tuned_task(params):
    """TASK with the tuned file's values: within the speed watchdog over its 0.4 s."""
    from twin_cosim.controller.params import load_params_with_provenance

    return replace(TASK, params=load_params_with_provenance(params)[0])


def test_a_lost_connection_stops_the_loop(tuned_task):
    result, _ = _twin_run(tuned_task, LENIENT, _LosesConnection)
    assert result.stop.code == "robot" and result.stop.reason == "lost connection"
    assert 60 <= len(result.rows) <= 60 + 26  # seen within PROBLEM_EVERY periods


def test_the_mpc_process_dying_stops_the_loop(tuned_task):
    def kill_mpc():
        for child in mp.active_children():
            if child.name == "twin-cosim-mpc":
                os.kill(child.pid, signal.SIGKILL)

    class _Kills(TwinIO):
        def command(self, tau):
            if self._k == 50:
                threading.Thread(target=kill_mpc).start()
            return super().command(tau)

    result, _ = _twin_run(replace(tuned_task, stop_time=1.0), LENIENT, _Kills)
    # the loop asks the MPC process every 25 periods (50 ms): long before the plan, 0.5 s
    # old at most (LENIENT), stops it
    assert result.stop.code == "mpc", result.stop
    assert result.stop.reason == "the MPC process died (exit code -9)"
    assert len(result.rows) < 500


@pytest.mark.parametrize(("signum", "code", "exit_code"), [
    (signal.SIGINT, "interrupted", 130), (signal.SIGTERM, "terminated", 143),
])  # fmt: skip
def test_ctrl_c_and_sigterm_stop_the_twin_and_keep_the_log(
    params, tmp_path, monkeypatch, signum, code, exit_code
):
    out = tmp_path / "dep"
    lenient = tmp_path / "watchdogs.toml"
    lenient.write_text("velocity_fraction = 1.0\nmax_misses = 10000\nmax_plan_age_s = 1.0\n")
    command = TwinIO.command

    # From inside the loop: a fixed period, not a time; within the 0.4 s the gains were
    # tuned on (past it, on two busy cores, a wrist reached its speed limit at 1.0 s).
    def signalled_at_period_150(io, tau):
        if io._k == 150:
            os.kill(os.getpid(), signum)
        return command(io, tau)

    monkeypatch.setattr(TwinIO, "command", signalled_at_period_150)
    # (--force: the study ran 0.4 s, this run goes on until the signal)
    args = ["deploy", "--params", str(params), "--stop-time", "5", "--out", str(out),
            "--watchdogs", str(lenient), "--force"]  # fmt: skip
    assert main(args) == exit_code
    s = json.loads((out / "summary.json").read_text())
    assert s["stop"]["code"] == code and 150 <= s["periods"] <= 152
    assert s["watchdogs"]["velocity_fraction"] == 1.0
    # The signal may land between the command (logged by the twin) and the loop's own
    # record of that period: one row more in the RTDE log then.
    assert s["periods"] <= len(read_log(out / "rtde_log.csv")) <= s["periods"] + 1


def test_gates_refuse_before_anything_runs(params, tmp_path, capsys):
    bare = tmp_path / "bare.toml"
    bare.write_text(params.read_text().split("[provenance]")[0])
    out = tmp_path / "dep"
    assert main(["deploy", "--params", str(bare), "--stop-time", "0.4", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "or --force" in err and not out.exists()
    # (lenient watchdogs: a busy machine's missed deadlines are not what this checks)
    forced = deploy(DeployConfig(params=bare, task=TASK, out=out, force=True, watchdogs=LENIENT))
    assert forced["exit_code"] == 0 and forced["gates"]["forced"]
    far = TASK.with_fields(center=(2.0, 0.0, 0.5))
    with pytest.raises(InputError, match="out of reach of the UR10e"):
        deploy(DeployConfig(params=params, task=far, out=tmp_path / "far", force=True))
    fast = TASK.with_fields(duration=0.3, stop_time=None)  # the hexagon in 0.3 s
    with pytest.raises(InputError, match=r"the task's path alone needs 156% of a joint's speed"):
        deploy(DeployConfig(params=params, task=fast, out=tmp_path / "fast", force=True))
    assert not (tmp_path / "far").exists() and not (tmp_path / "fast").exists()
    assert "of the joint speed limits" in forced["gates"]["static_checks"][2]


class _ArmOnTheTwin(TwinIO):
    """UrRtdeIO's place for the robot path of deploy: the twin, standing elsewhere than
    the task's start, with a moveJ that puts it there."""

    instances: ClassVar[list] = []

    def __init__(self, host, *args, **kwargs):
        self.host, self.moves = host, []
        _ArmOnTheTwin.instances.append(self)

    def connect(self):
        from twin_cosim.controller.run_config import realistic_twin

        config = replace(TASK, twin=realistic_twin()[1])
        _, robot, q0 = prepare(config)
        TwinIO.__init__(self, config, robot, q0 + 0.05)
        TwinIO.connect(self)

    def move_to(self, q, speed, acceleration):
        self.moves.append((np.array(q), speed, acceleration))
        self.q0 = np.array(q)
        self.close()
        TwinIO.connect(self)


def test_the_robot_path_after_the_dry_run(params, tmp_path, monkeypatch):
    """deploy --robot-ip: the dry run first (its files in out/dry_run), the approach only
    when confirmed, then the run on the 'robot' (a twin behind the same interface)."""
    import twin_cosim.controller.ur_rtde_io as ur_rtde_io

    monkeypatch.setattr(ur_rtde_io, "UrRtdeIO", _ArmOnTheTwin)
    c = DeployConfig(params=params, task=TASK, robot_ip="10.0.0.9", out=tmp_path / "no",
                     watchdogs=LENIENT)  # fmt: skip
    with pytest.raises(InputError, match="approach to the start pose was declined"):
        deploy(c, confirm=lambda prompt: "n")
    arm = _ArmOnTheTwin.instances[-1]
    assert arm.host == "10.0.0.9" and arm.moves == []
    out = tmp_path / "dep"
    s = deploy(replace(c, out=out), confirm=lambda prompt: "y")
    assert s["where"] == "robot" and s["completed"] and s["exit_code"] == 0
    ((q, speed, acceleration),) = _ArmOnTheTwin.instances[-1].moves
    assert (speed, acceleration) == (0.2, 0.5)
    np.testing.assert_allclose(q, prepare(TASK)[2])  # to the task's start pose
    assert s["dry_run"]["completed"] and (out / "dry_run" / "rtde_log.csv").is_file()
    assert len(read_log(out / "rtde_log.csv")) == 200


@pytest.mark.robot_ports
def test_deploy_to_the_rtde_twin_end_to_end(params, tmp_path):
    """deploy --robot-ip 127.0.0.1 against `serve`: the dry run, the approach (moveJ), the
    task through the real ur_rtde client, the stop; the robot's own RTDE recording reads."""
    from twin_support import skip_unless_free, start_serve

    skip_unless_free(29999, 30003, 30004)
    serve = start_serve(["-m", "twin_cosim", "serve"], "RTDE on 127.0.0.1:30004", 30.0)
    try:
        out = tmp_path / "dep"
        lenient = tmp_path / "watchdogs.toml"  # three processes on two cores
        lenient.write_text("velocity_fraction = 1.0\nmax_misses = 100000\nmax_plan_age_s = 0.5\n")
        # (0.25 s: on two busy cores the loop's late periods drove a wrist to its speed
        # limit at 0.34 s, where the speed watchdog, at most 1.0 of it, stops the run)
        args = ["deploy", "--params", str(params), "--robot-ip", "127.0.0.1", "--yes",
                "--stop-time", "0.25", "--out", str(out), "--watchdogs", str(lenient)]  # fmt: skip
        assert main(args) == 0
    finally:
        serve.send_signal(signal.SIGTERM)
        said, _ = serve.communicate(timeout=20)
    s = json.loads((out / "summary.json").read_text())
    assert s["where"] == "robot" and s["completed"] and s["periods"] == 125
    assert s["dry_run"]["completed"] and s["tracking_error_mm"]["max"] < 10.0
    log = read_log(out / "rtde_log.csv")  # ur_rtde's own startFileRecording
    assert log.has("actual_q", "actual_qd", "target_moment", "actual_TCP_pose")
    assert "control program stopped: stopScript" in said
    # that log, validated against the twin that produced it (serve's pinocchio plant).
    # ur_rtde's recorder samples on its own timer: on two busy cores it loses 20-30% of
    # the packages (the timing threshold fails: exit 5; the dynamics check, which needs
    # 21 rows in a row, is often skipped) and tears a few rows (q from one package, the
    # pose from the next: the kinematics' max); the twin's own numbers agree. The timing
    # thresholds judge the recorder here, not the twin: relaxed, every other at its default.
    val, relaxed = tmp_path / "val", tmp_path / "thresholds.toml"
    relaxed.write_text("[timing]\njitter_max_us = 1e9\nmissing_fraction = 1.0\n")
    args = ["--replay", "none", "--thresholds", str(relaxed), "--out", str(val)]
    code = main(["validate", str(out / "rtde_log.csv"), *args])
    checks = json.loads((val / "validation.json").read_text())["checks"]
    assert code == 0, checks
    assert checks["kinematics"]["figures"]["position_mm"]["rms"] < 0.05
    assert checks["current"]["status"] == "skipped"  # serve has no motor model: zeros
    loop = checks["closed_loop"]["figures"]
    assert abs(loop["mean_tracking_difference_mm"]) < 1.0


@pytest.mark.parametrize("compiled", ["1", "0"])
def test_the_guard_names_a_joint_as_serve_does(monkeypatch, compiled):
    """One joint, one name: UR's (serve's protective stop says the same), never a number
    that one reader counts from 0 and another from 1."""
    from twin_cosim.twin.model import Ur10eDescription

    monkeypatch.setenv("TWIN_COSIM_COMPILED", compiled)
    z = np.zeros(6)
    q = np.array([0.1, -1.2, 1.4, -1.5, -1.5, 0.2])
    v = z.copy()
    g = _Guard(Watchdogs(), Ur10eDescription().build(), q, v, z)
    v[4] = -2.86  # wrist_2: over 0.9 of its 3.14 rad/s
    assert g.check(0.0, 0.0, 0.0, 0.0, False, True).reason == (
        "joint wrist_2 at -2.86 rad/s, near its speed limit"
    )
    v[4] = -2.82  # within 0.9 of it
    assert g.check(0.0, 0.0, 0.0, 0.0, False, True) is None
    v[4] = 0.0
    q[2] = 3.12  # elbow: within 0.05 rad of its pi
    assert g.check(0.0, 0.0, 0.0, 0.0, False, True).reason == (
        "joint elbow at 3.120 rad, near its limit"
    )


@pytest.mark.parametrize(
    ("line", "words"),
    [
        ("velocity_fraction = 5", "velocity_fraction = 5 is outside (0, 1]"),
        ("velocity_fraction = 0", "velocity_fraction = 0 is outside (0, 1]"),
        ("miss_window_s = 0", "miss_window_s = 0 is outside (0, 3600]"),
        ("max_plan_age_s = -1", "max_plan_age_s = -1 is outside (0, 10]"),
        ("max_misses = -1", "max_misses = -1 is outside [0, inf)"),
        ("joint_margin_rad = 4", "joint_margin_rad = 4 is outside [0, 3.14159)"),
        ("max_tracking_error_m = 20", "max_tracking_error_m = 20 is outside (0, 1]"),
        ("max_saturated_s = 0", "max_saturated_s = 0 is outside (0, 3600]"),
        ("miss_tolerance_s = 5", "miss_tolerance_s = 5 is outside [0, 1]"),
    ],
)
def test_a_watchdog_bound_outside_its_range_is_refused(params, tmp_path, capsys, line, words):
    bounds = tmp_path / "watchdogs.toml"
    bounds.write_text(line + "\n")
    out = tmp_path / "dep"
    rc = main(["deploy", "--params", str(params), "--out", str(out), "--watchdogs", str(bounds)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and not out.exists()
    assert f"watchdogs file {str(bounds)!r}: {words}" in err
    key, value = line.split(" = ")
    with pytest.raises(InputError, match=re.escape(f"watchdogs: {words}")):  # the API too
        Watchdogs(**{key: int(value) if key == "max_misses" else float(value)})


def _signalled_plots(monkeypatch, signum=None, raises=None):
    """plot_run that signals this process (held: the plots go on) or raises."""
    import twin_cosim.controller.plots as controller_plots

    plot_run = controller_plots.plot_run

    def plots(*args, **kwargs):
        if raises is not None:
            raise raises
        os.kill(os.getpid(), signum)
        return plot_run(*args, **kwargs)

    monkeypatch.setattr(controller_plots, "plot_run", plots)


def _short_dry_run(params, tmp_path):
    lenient = tmp_path / "watchdogs.toml"
    lenient.write_text("max_misses = 10000\nmax_plan_age_s = 1.0\n")
    out = tmp_path / "dep"
    return out, ["deploy", "--params", str(params), "--stop-time", "0.2", "--out", str(out),
                 "--watchdogs", str(lenient)]  # fmt: skip


@pytest.mark.parametrize(("signum", "exit_code", "said"), [
    (signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "interrupted (SIGTERM)"),
])  # fmt: skip
def test_a_signal_while_the_result_is_written_is_held_and_said(
    params, tmp_path, monkeypatch, capsys, signum, exit_code, said
):
    """The run completed; the signal lands in the writing: the folder is written whole
    (plots included), committed, and its summary says what came and when."""
    _signalled_plots(monkeypatch, signum)
    out, args = _short_dry_run(params, tmp_path)
    assert main(args) == exit_code
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["periods"] == 100
    assert s["exit_code"] == exit_code and s["interrupted_while_writing"] == said
    names = {p.name for p in out.iterdir()}
    assert {"loop.parquet", "rtde_log.csv", "path.png", "solve_time.png"} <= names
    assert f"{said} while the results were written: kept whole" in capsys.readouterr().out


def test_an_interrupt_inside_the_writing_keeps_what_was_recorded(params, tmp_path, monkeypatch):
    """A KeyboardInterrupt raised in the plots (not held: as from a handler of its own)
    keeps the folder, its summary saying so; one raised before the loop's record was
    written keeps the RTDE log and a summary naming the interruption."""
    _signalled_plots(monkeypatch, raises=KeyboardInterrupt())
    out, args = _short_dry_run(params, tmp_path)
    assert main(args) == 130
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted_while_writing"] == "interrupted" and s["exit_code"] == 130
    assert s["stop"]["code"] == "completed" and (out / "loop.parquet").is_file()
    assert not (out / "path.png").exists() and (out / "rtde_log.csv").is_file()

    import pyarrow.parquet

    def no_parquet(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pyarrow.parquet, "write_table", no_parquet)
    out2 = tmp_path / "dep2"
    assert main([*args[:-4], "--out", str(out2), *args[-2:]]) == 130
    s = json.loads((out2 / "summary.json").read_text())
    said = "interrupted before the dry run's result was written"
    assert s["stop"] == {"code": "interrupted", "reason": said, "t": None}
    assert s["exit_code"] == 130 and len(read_log(out2 / "rtde_log.csv")) == 100


class _RefusesTorque(TwinIO):
    """A robot that stops taking torques at period 40, and says why when asked."""

    def command(self, tau):
        return False if self._k >= 40 else super().command(tau)

    def problem(self):
        if self._k >= 40:
            return "protective stop on the robot (safety mode PROTECTIVE_STOP (3))"
        return super().problem()


def test_a_refused_torque_is_explained_by_the_robots_state(tuned_task):
    result, _ = _twin_run(tuned_task, LENIENT, _RefusesTorque)
    assert result.stop.code == "robot" and len(result.rows) == 41
    assert result.stop.reason == "protective stop on the robot (safety mode PROTECTIVE_STOP (3))"


KILL_AT = 100  # 0.2 s: the tuned file's gains stay well within the speed limits until then


@pytest.mark.robot_ports
def test_a_robot_that_disappears_is_a_stop_within_a_few_periods(params, tmp_path):
    """`serve` killed with SIGKILL at the 100th command of deploy --robot-ip: a watchdog
    stop (exit 6, "robot connection lost"), everything kept, within STALE_STATE_S of the
    loop's periods after the kill (it had taken 300-600 s: ur_rtde waited for a robot
    that was gone). deploy runs in a subprocess: the timeout guards against a hang.
    Killed just before a command: ur_rtde 1.6.5 writing to a robot that has gone crashed
    the process (SIGSEGV) in 1 run of 8, until ``command`` asked the kernel first
    (``ur_rtde_io._HangUp``)."""
    import subprocess
    import sys

    from twin_support import skip_unless_free, start_serve

    from twin_cosim.controller.robot_io import PERIOD
    from twin_cosim.controller.ur_rtde_io import STALE_STATE_S

    skip_unless_free(29999, 30003, 30004)
    serve = start_serve(["-m", "twin_cosim", "serve"], "RTDE on 127.0.0.1:30004", 30.0)
    out = tmp_path / "dep"
    lenient = tmp_path / "watchdogs.toml"  # three processes on two cores
    lenient.write_text("max_misses = 100000\nmax_plan_age_s = 0.5\n")
    # (--force: the study ran 0.4 s, this run is to go on until the robot is gone)
    args = ["deploy", "--params", str(params), "--robot-ip", "127.0.0.1", "--yes",
            "--skip-dry-run", "--stop-time", "4", "--force", "--out", str(out),
            "--watchdogs", str(lenient)]  # fmt: skip
    script = (
        "import os, signal, sys\n"
        "import twin_cosim.controller.ur_rtde_io as m\n"
        "from twin_cosim.cli import entry\n"
        "command, n = m.UrRtdeIO.command, [0]\n"
        "def killing(io, tau):\n"
        "    n[0] += 1\n"
        f"    if n[0] == {KILL_AT}: os.kill({serve.pid}, signal.SIGKILL)\n"
        "    return command(io, tau)\n"
        "m.UrRtdeIO.command = killing\n"
        f"sys.argv = ['twin-cosim', *{args!r}]\n"
        "entry()\n"  # the program's own end (twin-cosim's console script)
    )
    try:
        ran = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                             timeout=180, cwd=Path(__file__).resolve().parents[1])  # fmt: skip
    finally:
        serve.kill()
        serve.communicate(timeout=20)
    assert ran.returncode == 6, ran.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["stop"]["code"] == "robot", s["stop"]
    assert s["stop"]["reason"].startswith("robot connection lost"), s["stop"]
    assert (out / "loop.parquet").is_file() and (out / "rtde_log.csv").is_file()
    after = s["periods"] - KILL_AT
    assert 0 <= after <= round(STALE_STATE_S / PERIOD), s["periods"]


def test_a_params_folder_is_said_once(params, tmp_path, capsys):
    """--params FOLDER: the parameter reader's one line, and nothing of deploy's own."""
    out = tmp_path / "dep"
    assert main(["deploy", "--params", str(params.parent), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and not out.exists()
    assert f"params file {str(params.parent)!r} is a folder; give the file in it" in err


def test_the_shared_block_hands_over_whole_records_only():
    """The loop's and the MPC's records through shared memory: a state and a plan read
    back exactly, none while one is being written (odd sequence), and a plan read is
    the reader's own: the next one written leaves it as it was."""
    import multiprocessing as mp

    from twin_cosim.controller.mpc import MpcSolution
    from twin_cosim.controller.mpc_process import SharedBlock

    block = SharedBlock.create(mp.get_context("spawn"), 6, 20, calls=4)
    assert block.read_plan() is None and block.read_state(np.zeros(12)) is None
    rng = np.random.default_rng(4)
    q, v = rng.standard_normal(6), rng.standard_normal(6)
    block.write_state(0.25, q, v)
    x = np.zeros(12)
    assert block.read_state(x) == (2.0, 0.25) and x.tolist() == [*q, *v]
    sol = MpcSolution(0.25, 0.0025, rng.standard_normal((21, 12)), rng.standard_normal((20, 6)),
                      3.5, 2, 4e-4, True)  # fmt: skip
    block.write_plan(sol)
    seq, got = block.read_plan()
    assert seq == block.plan_seq() == 2.0
    np.testing.assert_array_equal(got.xs, sol.xs)
    np.testing.assert_array_equal(got.us, sol.us)
    assert (got.t0, got.dt, got.cost, got.iterations, got.solve_time, got.converged) == (
        0.25, 0.0025, 3.5, 2, 4e-4, True,
    )  # fmt: skip
    block.write_plan(MpcSolution(0.3, 0.0025, np.zeros((21, 12)), np.zeros((20, 6))))
    np.testing.assert_array_equal(got.xs, sol.xs)  # the copy read before is unchanged
    block.views["plan"][0] += 1.0  # a writer midway
    assert block.read_plan() is None

"""tuning's Python API (run_study / resume_study), what tune refuses, unwritable paths,
a failing reference trial, a killed worker, and a study on a Ray cluster via Ray Client."""

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from twin_cosim import tuning
from twin_cosim.cli import build_parser, main
from twin_cosim.cli.tune import new_problem
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.controller.task import Task
from twin_cosim.tuning import StudySettings, SyntheticProblem, resume_study, run_study
from twin_cosim.twin.outcome import ExitCode, classify

SMALL = {"method": "vanilla", "n_init": 6, "iterations": 2, "workers": 2, "seed": 1,
         "fidelity": "low"}  # fmt: skip


def test_ten_line_script_runs_and_resumes(tmp_path):
    settings = StudySettings(**{**SMALL, "iterations": 3})
    result = run_study(settings, SyntheticProblem(), tmp_path / "s")
    assert result["trials"] == 1 + 6 + 3 and result["failed"] == 0
    assert result["best"]["J"] < 1.0  # better than the reference (x = 0.5: J = 1)
    # Resuming a finished study runs nothing more and reports the same best.
    again = resume_study(tmp_path / "s", workers=1)
    assert again["trials"] == 10 and again["best"]["key"] == result["best"]["key"]
    record = json.loads((tmp_path / "s" / "study.json").read_text())
    assert record["seed"] == 1 and record["problem"]["kind"] == "synthetic"


def test_a_study_stored_before_propose_ahead_resumes_as_it_ran(tmp_path, capsys):
    """study.json without ``propose_ahead`` (older studies): it resumes with it off, as it
    ran; ``--propose-ahead`` may change on resume (scheduling, not the study)."""
    folder = tmp_path / "s"
    run_study(StudySettings(**{**SMALL, "iterations": 3}), SyntheticProblem(), folder)
    path = folder / "study.json"
    record = json.loads(path.read_text())
    del record["propose_ahead"]
    path.write_text(json.dumps(record))
    lines = (folder / "trials.jsonl").read_text().splitlines(keepends=True)

    def drop_last_two_bo_trials() -> None:
        (folder / "trials.jsonl").write_text("".join(lines[:-2]))

    drop_last_two_bo_trials()
    old = resume_study(folder, workers=1)
    assert old["bo_trials"] == 3
    assert (old["timing"]["proposals_critical"], old["timing"]["proposals_ahead"]) == (2, 0)
    drop_last_two_bo_trials()
    args = ["tune", "--resume", str(folder), "--workers", "1", "--quiet", "--propose-ahead"]
    assert main([*args, "on"]) == 0
    timing = json.loads((folder / "result.json").read_text())["timing"]
    assert (timing["proposals_critical"], timing["proposals_ahead"]) == (1, 1)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:  # argparse's error: exit 2
        main([*args, "yes"])
    assert e.value.code == 2
    assert "--propose-ahead: expected on or off, got 'yes'" in capsys.readouterr().err


def _tune(tmp_path, *args):
    return main(["tune", "--problem", "synthetic", "--init", "4", "--iterations", "1",
                 "--method", "vanilla", "--fidelity", "low", "--workers", "2", "--quiet",
                 *args])  # fmt: skip


def test_resume_refuses_changed_settings_in_one_line(tmp_path, capsys):
    study = tmp_path / "s"
    assert _tune(tmp_path, "--study", str(study), "--seed", "3") == 0
    before = (study / "trials.jsonl").read_text()
    capsys.readouterr()
    assert main(["tune", "--resume", str(study), "--seed", "4", "--alpha", "0.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "alpha = 0.8, not 0.5; seed = 3, not 4;" in err
    assert main(["tune", "--resume", str(study), "--problem", "twin"]) == 2
    assert "started with --problem synthetic, not twin" in capsys.readouterr().err
    assert (study / "trials.jsonl").read_text() == before  # nothing ran
    # The same values, and another worker count, are accepted.
    assert main(["tune", "--resume", str(study), "--seed", "3", "--workers", "1", "--quiet"]) == 0


def test_resume_names_the_task_key_that_differs(tmp_path):
    from twin_cosim.controller.closed_loop import RunConfig
    from twin_cosim.tuning.objective import TwinProblem
    from twin_cosim.tuning.store import StudyStore

    problem = TwinProblem(task=RunConfig(task=Task(duration=20.0)))
    settings = StudySettings(**SMALL)
    StudyStore.create(tmp_path / "t", tuning.study_record(settings, problem))
    changed = TwinProblem(task=RunConfig(task=Task(duration=10.0)))
    with pytest.raises(tuning.StudyError) as e:
        resume_study(tmp_path / "t", changed)
    msg = str(e.value)
    assert "problem.task.duration = 20.0, not 10.0;" in msg and len(msg) < 250


def test_a_study_stored_with_a_seed_no_generator_takes_is_refused_in_one_line(tmp_path, capsys):
    """A study made before seeds were checked (1e20: torch overflowed at the first fit)
    cannot go on: --resume says so in one line instead of crashing."""
    study = tmp_path / "s"
    assert _tune(tmp_path, "--study", str(study)) == 0
    record = json.loads((study / "study.json").read_text())
    (study / "study.json").write_text(json.dumps({**record, "seed": 10**20}))
    (study / "result.json").unlink()
    capsys.readouterr()
    assert main(["tune", "--resume", str(study), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error" not in err
    assert (
        f"study {str(study)!r} cannot be resumed: its study.json's seed must be an integer" in err
    )
    assert "got 100000000000000000000; start a new --study" in err
    # a bad value given now is the user's, not the study's
    with pytest.raises(tuning.StudyError, match="was started with seed"):
        resume_study(study, seed=4)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--executor", "bogus"], "unknown executor 'bogus'; use local, ray or ray://HOST:PORT"),
        (["--executor", "ray://host"], "expected ray://HOST:PORT"),
        (["--seed", "-1"], "--seed must be an integer in [0, 2147483647] (2**31 - 1"),
        (
            ["--seed", "100000000000000000000"],
            "--seed must be an integer in [0, 2147483647]",
        ),
        (["--bounds", "b.toml"], "--bounds: no effect with --problem synthetic"),
        (["--duration", "5", "--friction"], "--duration, --twin/--friction/--delay/--noise: no "),
        (["--nuts-warmup", "8"], "--nuts-warmup acts only with --method saasbo"),
        (["--promote-top", "2"], "--promote-top acts only with --fidelity low-high"),
    ],
)
def test_refused_flags_leave_no_study_folder(tmp_path, capsys, args, message):
    (tmp_path / "b.toml").write_text("Kp = [0.5, 50.0]\n")
    study = tmp_path / "s"
    assert _tune(tmp_path, "--study", str(study), *args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.toml"]


def test_resume_with_bounds_is_checked_not_ignored(tmp_path, capsys):
    study = tmp_path / "s"
    settings = StudySettings(**SMALL)
    from twin_cosim.controller.closed_loop import RunConfig
    from twin_cosim.tuning.objective import TwinProblem
    from twin_cosim.tuning.store import StudyStore

    StudyStore.create(study, tuning.study_record(settings, TwinProblem(task=RunConfig())))
    assert main(["tune", "--resume", str(study), "--bounds", str(tmp_path / "none.toml")]) == 2
    assert "none.toml" in capsys.readouterr().err
    (tmp_path / "b.toml").write_text("Kp = [0.5, 50.0]\n")
    assert main(["tune", "--resume", str(study), "--bounds", str(tmp_path / "b.toml")]) == 2
    err = capsys.readouterr().err
    assert "problem.space.Kp[0] = 0.01, not 0.5; problem.space.Kp[1] = 1000.0, not 50.0;" in err


def _problem_of(*argv):
    a = build_parser().parse_args(["tune", *argv])
    return new_problem(a, seed=0)


def test_twin_flags_set_every_fidelity_and_study_json_records_it():
    default = {f["name"]: f for f in _problem_of().describe()["fidelities"]}
    # low and high: the same realistic twin, low over the first third of the task
    for name in ("low", "high"):
        assert default[name]["plant"].endswith("fmus/ur10e.fmu")
        assert default[name]["twin"]["delay"] == {"seconds": 0.004}
        assert "friction" in default[name]["twin"]
    assert default["low"]["task_fraction"] == pytest.approx(1 / 3)
    assert default["high"]["task_fraction"] == 1.0
    assert default["ideal"]["plant"] == "pinocchio" and default["ideal"]["twin"] == {}
    desc = _problem_of("--delay", "0.006", "--noise", "--duration", "12").describe()
    assert desc["task"]["duration"] == 12.0 and "plant" not in desc["task"]
    given = {f["name"]: f for f in desc["fidelities"]}
    for name in ("low", "high"):  # the realistic twin the flags change, at both
        f = given[name]
        assert f["plant"] == default[name]["plant"] and f["twin"]["delay"] == {"seconds": 0.006}
        assert "noise" in f["twin"] and f["twin"]["friction"] == default[name]["twin"]["friction"]
    assert given["ideal"]["twin"] == {}  # ideal stays ideal
    exudyn = _problem_of("--plant", "exudyn").describe()  # another plant, the same twin
    assert [(f["plant"], f["twin"]) for f in exudyn["fidelities"][:2]] == [
        ("exudyn", default["high"]["twin"])
    ] * 2


@pytest.mark.parametrize(
    "flags",
    [["--fidelity", "ideal", "--delay", "0.006"], ["--preset", "paper", "--plant", "exudyn"],
     ["--fidelity", "ideal", "--friction", "--start-value", "internal_step=0.0005"]],
)  # fmt: skip
def test_twin_flags_with_the_ideal_fidelity_are_refused(tmp_path, capsys, flags):
    """--fidelity ideal runs the ideal Pinocchio twin: a twin flag would be ignored."""
    study = tmp_path / "s"
    assert main(["tune", *flags, "--study", str(study)]) == 2
    err = capsys.readouterr().err
    named = [f for f in flags if f in ("--delay", "--plant", "--friction", "--start-value")]
    assert err.startswith(f"twin-cosim tune: error: {', '.join(named)}: no effect with --fidelity")
    assert err.count("\n") == 1 and not study.exists()


@pytest.mark.parametrize("kind", ["file", "readonly", "toolong", "dir-for-file"])
def test_unwritable_study_and_report_paths_are_one_line(tmp_path, capsys, kind):
    if kind == "readonly" and os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    place = tmp_path / "place"
    place.mkdir()
    target = {"file": place / "f", "readonly": place / "ro" / "s", "toolong": place / ("n" * 300),
              "dir-for-file": place / "f" / "s"}[kind]  # fmt: skip
    if kind in ("file", "dir-for-file"):
        (place / "f").write_text("x")
    if kind == "readonly":
        (place / "ro").mkdir()
        (place / "ro").chmod(0o500)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert _tune(tmp_path, "--study", str(target)) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert _tune(tmp_path, "--study", str(tmp_path / "ok")) == 0
    capsys.readouterr()
    assert main(["report", str(tmp_path / "ok"), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    shutil.rmtree(tmp_path / "ok")
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_failing_reference_trial_is_one_line_exit_3_and_keeps_the_folder(tmp_path):
    settings = StudySettings(**SMALL)
    with pytest.raises(tuning.ReferenceFailed) as e:
        run_study(settings, SyntheticProblem(fail_above=0.4), tmp_path / "s")
    code, msg = classify(e.value)
    assert code == ExitCode.DIVERGED == 3
    assert msg.startswith("the reference trial (default parameters) failed at fidelity 'low'")
    assert "x_0 beyond 0.4" in msg and str(tmp_path / "s") in msg and "\n" not in msg
    trials = tuning.StudyStore.open(tmp_path / "s").trials()
    assert [(t["key"], t["status"]) for t in trials] == [("reference:low", "failed")]
    with pytest.raises(tuning.ReferenceFailed):  # a resume says the same, runs nothing
        resume_study(tmp_path / "s")


@dataclass(frozen=True)
class WorkerProblem(SyntheticProblem):
    """Says which process ran each trial. With ``kill_once`` (a file's path), the first
    trial other than the reference to claim that file (by deleting it: one trial wins)
    writes its x to ``kill_once + ".x"`` and SIGKILLs its own worker halfway through."""

    kill_once: str = ""

    def evaluate(self, x, fidelity):
        if self.kill_once and not np.allclose(x, self.reference_x()):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.kill_once)
                Path(self.kill_once + ".x").write_text(json.dumps([float(v) for v in x]))
                time.sleep(self.delay / 2)  # the other worker is mid-trial meanwhile
                os.kill(os.getpid(), signal.SIGKILL)
        niceness = os.getpriority(os.PRIO_PROCESS, 0)
        return {**super().evaluate(x, fidelity), "pid": os.getpid(), "niceness": niceness}


def test_local_workers_run_below_the_driver(tmp_path):
    # the driver's fits and proposals set a study's pace: its workers yield the CPU to it
    from twin_cosim.tuning.executors import WORKER_NICENESS

    driver = os.getpriority(os.PRIO_PROCESS, 0)
    run_study(StudySettings(**SMALL), WorkerProblem(), tmp_path / "s")
    trials = tuning.StudyStore.open(tmp_path / "s").trials()
    assert len(trials) == 1 + 6 + 2
    niceness = {t["metrics"]["niceness"] for t in trials}
    assert niceness == {min(19, driver + WORKER_NICENESS)}  # every trial's
    assert os.getpriority(os.PRIO_PROCESS, 0) == driver  # the driver's is its own


def test_local_executor_survives_a_killed_worker(tmp_path):
    once = tmp_path / "kill-once"
    once.write_text("")
    problem = WorkerProblem(delay=0.4, fail_above=1.0, kill_once=str(once))
    result = run_study(StudySettings(**SMALL), problem, tmp_path / "s")
    trials = tuning.StudyStore.open(tmp_path / "s").trials()
    failed = [t for t in trials if t["status"] != "ok"]
    assert not once.exists()  # a worker was killed
    assert len(trials) == 1 + 6 + 2 == result["trials"]  # the study went on
    assert len(failed) == 1 and failed[0]["metrics"]["reason"] == (
        "worker process died (killed by SIGKILL)"
    )
    killed = json.loads((tmp_path / "kill-once.x").read_text())
    np.testing.assert_allclose(failed[0]["x"], killed)  # the killed trial, only it


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_cluster():
    """A one-node Ray cluster on loopback with a client server; stopped by its process
    group (``ray stop`` would stop every Ray process of this user on the machine)."""
    ray_bin = Path(sys.executable).parent / "ray"
    if not ray_bin.exists():
        pytest.skip("no ray command in this environment")
    tmp = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))  # short: Ray's socket paths
    token = tmp / "token"
    token.write_text(os.urandom(32).hex())
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token),
           "PYTHONPATH": os.pathsep.join([str(Path.cwd()), *sys.path])}  # fmt: skip
    port, client_port = _free_port(), _free_port()
    cmd = [str(ray_bin), "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
           "--port", str(port), "--ray-client-server-port", str(client_port), "--num-cpus",
           "2", "--include-dashboard", "false", "--disable-usage-stats", "--temp-dir",
           str(tmp)]  # fmt: skip
    with open(tmp / "start.log", "w") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
    try:
        deadline = time.time() + 40
        while time.time() < deadline:
            if proc.poll() is not None:
                tail = (tmp / "start.log").read_text().strip().splitlines()[-1:]
                pytest.skip(f"ray start failed here: {tail}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", client_port)) == 0:
                    break
            time.sleep(0.2)
        else:
            pytest.skip("the Ray client server did not open its port within 40 s")
        address = f"ray://127.0.0.1:{client_port}"
        _wait_until_the_client_server_answers(address, env, deadline=time.time() + 90)
        yield address, env
    finally:
        proc.terminate()  # `ray start --block` stops the processes it started
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(15)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # whatever of its group is left
        shutil.rmtree(tmp, ignore_errors=True)


_RAY_PROBE = "import sys, ray; ray.init(address=sys.argv[1], log_to_driver=False); ray.shutdown()"

# The study runs in a fresh process: this one may hold the state of a local Ray instance
# that an earlier test started and shut down (Ray Client then fails to initialise).
_RAY_STUDY = """
import json, os, sys
from pathlib import Path
from tests.test_tuning_api import SMALL, WorkerProblem
from twin_cosim.tuning import StudySettings, run_study
address, folder = sys.argv[1:3]
settings = StudySettings(**{**SMALL, "n_init": 4, "iterations": 1, "executor": address})
result = run_study(settings, WorkerProblem(), Path(folder))
print(json.dumps({"trials": result["trials"], "failed": result["failed"], "pid": os.getpid()}))
"""


def _wait_until_the_client_server_answers(address: str, env: dict, deadline: float) -> None:
    """An open port is not a ready server: under load the first Ray Client sessions fail
    with 'Initialization failure from server' until the cluster has started. Connect
    and disconnect (in a fresh process) until one session works."""
    while True:
        probe = subprocess.run(
            [sys.executable, "-c", _RAY_PROBE, address], env=env, capture_output=True, text=True
        )
        if probe.returncode == 0:
            return
        if time.time() > deadline:
            tail = probe.stderr.strip().splitlines()[-1:]
            raise RuntimeError(f"the Ray client server at {address} never answered: {tail}")
        time.sleep(1.0)


def test_a_study_joins_a_ray_cluster_through_ray_client(tmp_path, ray_cluster):
    address, env = ray_cluster
    study = subprocess.run(
        [sys.executable, "-c", _RAY_STUDY, address, str(tmp_path / "s")],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert study.returncode == 0, study.stderr.strip().splitlines()[-1:]
    result = json.loads(study.stdout.strip().splitlines()[-1])
    trials = tuning.StudyStore.open(tmp_path / "s").trials()
    assert result["trials"] == len(trials) == 6 and result["failed"] == 0
    assert all(t["status"] == "ok" for t in trials)
    pids = {t["metrics"]["pid"] for t in trials}
    assert result["pid"] not in pids  # ran in the cluster's workers, not in the driver
    record = json.loads((tmp_path / "s" / "study.json").read_text())
    assert record["executor"] == address


def test_a_study_is_run_by_one_process_at_a_time(tmp_path):
    store = tuning.StudyStore.create(tmp_path / "s", {"method": "vanilla"}).lock()
    with pytest.raises(tuning.StudyError, match=r"is being run by process \d+; wait"):
        tuning.StudyStore.open(tmp_path / "s").lock()
    # A reader (report) sees a torn last line as absent and leaves the file alone.
    store.append({"key": "design:0"})
    with open(store.trials_path, "a") as f:
        f.write('{"key": "des')
    size = store.trials_path.stat().st_size
    assert [t["key"] for t in tuning.StudyStore.open(tmp_path / "s").trials()] == ["design:0"]
    assert store.trials_path.stat().st_size == size
    assert [t["key"] for t in store.trials()] == ["design:0"]  # the runner repairs it
    assert store.trials_path.read_text() == '{"key":"design:0"}\n'


def test_a_study_reports_where_its_wall_time_went(tmp_path, capsys):
    """simulate + idle = workers x wall; the fits and proposals are counted apart."""
    settings = StudySettings(**{**SMALL, "n_init": 4, "iterations": 3})
    result = run_study(settings, SyntheticProblem(delay=0.2), tmp_path / "s")
    tm = result["timing"]
    trials = tuning.StudyStore.open(tmp_path / "s").trials()
    simulated = sum(t["metrics"]["wall"] for t in trials)
    assert tm["simulate_s"] == pytest.approx(simulated, rel=1e-9)
    assert simulated >= 0.2 * len(trials)  # every trial sleeps 0.2 s
    workers, wall = settings.workers, tm["wall_s"]
    assert tm["simulate_s"] + tm["worker_idle_s"] == pytest.approx(workers * wall, rel=1e-9)
    assert 0.0 < tm["worker_idle_fraction"] < 1.0
    fits = [f[1] for f in result["fit_seconds"]]
    assert 1 <= len(fits) <= 3  # one per proposal, fewer when no trial finished between
    assert tm["fit_s"] == pytest.approx(sum(fits), rel=1e-9)
    assert tm["propose_s"] > 0.0 and tm["fit_s"] + tm["propose_s"] < wall
    stored = json.loads((tmp_path / "s" / "result.json").read_text())
    assert stored["timing"] == tm


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("horizon", 0, "mpc horizon must be an integer in [1, 1000], got 0"),  # a segfault
        ("size", "big", "size must be a number, got 'big'"),  # a TypeError deep in a run
    ],
)
def test_resume_refuses_a_study_json_task_no_run_can_use(tmp_path, capsys, key, value, message):
    from twin_cosim.tuning.api import study_record
    from twin_cosim.tuning.objective import TwinProblem
    from twin_cosim.tuning.store import StudyStore

    settings = StudySettings(method="vanilla", n_init=2, iterations=0, workers=1,
                             fidelity="ideal")  # fmt: skip
    record = study_record(settings, TwinProblem(task=RunConfig(stop_time=0.2)))
    task = record["problem"]["task"]
    (task["mpc"] if key == "horizon" else task)[key] = value
    folder = tmp_path / "s"
    StudyStore.create(folder, record)
    assert main(["tune", "--resume", str(folder), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not (folder / "trials.jsonl").exists() or not (folder / "trials.jsonl").read_text()


def test_a_problem_given_task_and_twin_fields_keeps_the_realistic_twin_where_not_given():
    from twin_cosim.controller.run_config import REALISTIC_TWIN, realistic_twin
    from twin_cosim.tuning.objective import DEFAULT_FIDELITIES, TwinProblem
    from twin_cosim.twin.twin_config import TwinConfig

    base = TwinProblem(task=RunConfig(stop_time=1.0))
    shorter = base.given({"duration": 10.0})
    assert shorter.task.task.duration == 10.0 and shorter.task.stop_time == 1.0
    assert shorter.fidelities == base.fidelities == DEFAULT_FIDELITIES
    slow = base.given({"twin": TwinConfig(friction=REALISTIC_TWIN.friction, delay=0.006)})
    low, high, ideal = slow.fidelities
    assert low.plant == high.plant == realistic_twin()[0]
    assert low.twin.delay == high.twin.delay == 0.006 and low.task_fraction < 1.0
    assert ideal == DEFAULT_FIDELITIES[2] and slow.task == base.task

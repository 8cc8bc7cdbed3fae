"""validation.replay: the logged torque fed open loop into each plant, from the logged state.

The logs are the generator's (``validation.generator``: RK4 at 0.25 ms on its own Pinocchio
model), 6 s at 500 Hz, read back through ``read_log`` as a robot's would be.

Why the no-mismatch drift is not zero, and its bound: the plants take semi-implicit Euler
steps of h = 1 ms. Under an acceleration a that scheme's position runs ahead of the exact
one by a h t / 2 after t (q_n = q0 + n h v0 + a h^2 n (n + 1) / 2). The generator's motion
peaks at |a| ~ 3.3 rad/s^2 (wrist_2: sum of A (2 pi f)^2 over its three sines), so after
0.1 s a joint is at most ~1.7e-4 rad off (measured: 1.6e-4 max, 7.6e-5 median), and tool0,
~1.3 m out at most, well under a millimetre (measured: 0.034 mm median, 0.10 mm max).
Exudyn (RK4 at 1 ms) has no such term: 0.010 mm median, 0.027 mm max.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.model import Ur10eDescription
from twin_cosim.twin.twin_config import NoiseParams, TwinConfig
from twin_cosim.validation.generator import LogSpec, RobotTruth, generate, write_ur_rtde
from twin_cosim.validation.logs import RobotLog, read_log
from twin_cosim.validation.replay import replay, replay_plot

# One worker runs the module: its module fixtures are computed once, not on each worker.
pytestmark = pytest.mark.xdist_group("validation_replay")

DURATION = 6.0  # s
ARMATURE = (0.1,) * 6  # the twin's default (Ur10eDescription), so the truth matches it
VISCOUS = (8.0, 8.0, 4.0, 1.5, 1.5, 1.5)
COULOMB = (10.0, 10.0, 6.0, 2.0, 2.0, 2.0)

# Bounds, from the measurements in the module docstring (6 s logs, 20 windows).
TCP_DRIFT_0_1_S_MAX_MM = 0.25  # no mismatch, semi-implicit Euler plants: 0.10 mm measured
JOINT_DRIFT_0_1_S_MAX_RAD = 2.5e-4  # a_max h t / 2 = 1.7e-4 rad; 1.6e-4 measured
PIN_FMU_AGREE_RAD = 1e-9  # one scheme, one model, in C and in Python: 4e-16 measured
PIN_EXUDYN_AGREE_RAD = 2.5e-4  # semi-implicit Euler against RK4: the a h t / 2 again; 1.4e-4


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    truths = {
        "equal": RobotTruth(armature=ARMATURE),
        "payload": RobotTruth(armature=ARMATURE, payload_mass=5.0),
        "delay": RobotTruth(armature=ARMATURE, delay=0.004),
        "friction": RobotTruth(armature=ARMATURE, viscous=VISCOUS, coulomb=COULOMB),
    }
    folder = tmp_path_factory.mktemp("replay_logs")
    paths = {}
    for name, truth in truths.items():
        paths[name] = folder / f"{name}.csv"
        write_ur_rtde(generate(LogSpec(duration=DURATION, truth=truth)), paths[name])
    return paths


@pytest.fixture(scope="module")
def twin_robot():
    return Ur10eDescription().build()


@pytest.fixture(scope="module")
def equal_all(logs, twin_robot, fmu_path):
    """The no-mismatch log replayed on all three plants."""
    return replay(
        read_log(logs["equal"]), twin_robot, plants=("pinocchio", str(fmu_path), "exudyn")
    )


def tcp(result, plant: str = "pinocchio", window: str = "0.1") -> dict:
    return result.figures["plants"][plant]["windows"][window]["tcp_mm"]


def test_a_twin_equal_to_the_robot_drifts_by_its_integrator_only(equal_all):
    r = equal_all
    assert r.status == "ok" and r.name == "replay"
    f = r.figures
    assert f["starts"] == 20 and f["windows_s"] == [0.05, 0.1, 0.25, 0.5]
    assert f["window_steps"] == [25, 50, 125, 250] and f["sample_period_ms"] == pytest.approx(2.0)
    w = f["plants"]["pinocchio"]["windows"]["0.1"]
    assert w["windows"] == 20 and w["diverged"] == 0
    assert w["tcp_mm"]["max"] < TCP_DRIFT_0_1_S_MAX_MM
    assert w["joint_rad"]["max"] < JOINT_DRIFT_0_1_S_MAX_RAD
    assert max(w["joint_rad"]["per_joint_max"].values()) == w["joint_rad"]["max"]
    # Open loop, the drift grows with the window (faster than linearly).
    med = r.series["tcp_median_mm/pinocchio"]
    assert np.all(np.diff(med) > 0) and med[-1] > 4 * med[1]
    # RK4 (Exudyn) is closer to the RK4 truth than semi-implicit Euler.
    assert tcp(r, "exudyn")["max"] < 0.5 * tcp(r)["max"]
    json.dumps(r.to_dict())  # validation.json takes it as it is


def test_a_payload_the_twin_does_not_know_drifts_ten_times_more(logs, twin_robot, equal_all):
    r = replay(read_log(logs["payload"]), twin_robot)
    # 5 kg at the flange: ~50 N m more on the shoulder than the twin's model carries.
    assert tcp(r)["median"] > 10 * tcp(equal_all)["median"]
    assert tcp(r)["max"] > 10 * tcp(equal_all)["max"]
    assert r.notes[0].startswith(
        "pinocchio, open loop from the logged state over 20 windows: the TCP drifts "
    )
    assert f"{tcp(r)['median']:.3g} mm median ({tcp(r)['max']:.3g} max) after 0.1 s" in r.notes[0]


def test_the_three_plants_agree(equal_all, fmu_path):
    s = equal_all.series
    pin, fmu, exu = (s[f"joint_rad/{p}"] for p in ("pinocchio", f"fmu:{fmu_path}", "exudyn"))
    assert pin.shape == (20, 4, 6)
    assert np.abs(fmu - pin).max() < PIN_FMU_AGREE_RAD
    at_0_1_s = 1  # windows_s[1]
    assert np.abs(exu - pin)[:, at_0_1_s].max() < PIN_EXUDYN_AGREE_RAD
    assert len(equal_all.notes) == 3


def test_a_log_without_the_torque_is_skipped(logs, twin_robot):
    log = read_log(logs["equal"], columns=["actual_q", "actual_qd"])
    r = replay(log, twin_robot)
    assert r.status == "skipped" and "target_moment" in r.reason
    assert r.to_dict()["reason"] == r.reason


def test_the_twins_delay_shifts_the_torque(logs, twin_robot, equal_all):
    log = read_log(logs["delay"])
    late = replay(log, twin_robot, twin=TwinConfig(delay=0.004))
    blind = replay(log, twin_robot)
    assert late.figures["delay_samples"] == 2 and blind.figures["delay_samples"] == 0
    # Measured at 0.25 s: 0.096 mm median with the delay, 0.50 without.
    assert tcp(late, window="0.25")["median"] < tcp(blind, window="0.25")["median"] / 3
    # With the delay known the replay is as good as on the log without one.
    assert tcp(late)["median"] == pytest.approx(tcp(equal_all)["median"], rel=0.1)


def test_the_twins_friction_reaches_every_plant(logs, twin_robot, fmu_path):
    # The generator's friction exactly: its smoothing, no compensation.
    friction = FrictionParams(VISCOUS, COULOMB, smoothing=0.01, compensation=False)
    log = read_log(logs["friction"])
    plants = ("pinocchio", str(fmu_path))
    with_f = replay(log, twin_robot, plants=plants, twin=TwinConfig(friction=friction))
    without = replay(log, twin_robot, plants=plants)
    for p in ("pinocchio", f"fmu:{fmu_path}"):
        assert tcp(with_f, p)["max"] < TCP_DRIFT_0_1_S_MAX_MM  # measured 0.098 mm
        assert tcp(without, p)["median"] > 100 * tcp(with_f, p)["median"]  # 22 mm
    assert with_f.figures["twin_friction"] is True


def _cut(log: RobotLog, rows: np.ndarray) -> RobotLog:
    cols = {k: v[rows] for k, v in log.columns.items()}
    return RobotLog(log.path, log.format, log.t[rows], cols, 0)


def test_windows_never_cross_a_gap(logs, twin_robot):
    log = read_log(logs["equal"])
    # 1.2 s with 10 rows lost after 0.6 s: stretches of 300 and 290 rows.
    cut = _cut(log, np.r_[2000:2300, 2310:2600])
    r = replay(cut, twin_robot, windows=(0.5,), max_starts=1000)
    # Every start whose 250 steps fit in its stretch, and no other.
    fit = np.r_[0 : 300 - 250, 300 : 590 - 250]
    assert r.figures["starts"] == len(fit)
    np.testing.assert_allclose(r.figures["start_times_s"], cut.t[fit] - cut.t[0], atol=1e-12)
    # No stretch of 1 s: nothing to replay.
    short = replay(cut, twin_robot, windows=(1.0,))
    assert short.status == "skipped" and "gap-free stretch" in short.reason


def test_refusals(logs, twin_robot):
    log = read_log(logs["equal"])
    with pytest.raises(ValueError, match="noise"):
        replay(log, twin_robot, twin=TwinConfig(noise=NoiseParams()))
    with pytest.raises(ValueError, match="unknown plant 'mujoco'"):
        replay(log, twin_robot, plants=("mujoco",))
    with pytest.raises(ValueError, match="windows"):
        replay(log, twin_robot, windows=(0.1, -0.1))


def test_the_plot(equal_all, tmp_path):
    name = replay_plot(tmp_path, equal_all)
    assert name == "replay_drift.png"
    assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

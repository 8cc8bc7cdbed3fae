"""What a run came to of the robot's limits (summary.json's ``margins``, the timeseries'
``tool_rotation``), checked against an independent computation from the recorded rows."""

import json

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest

from twin_cosim.controller.closed_loop import simulate
from twin_cosim.controller.run_config import RunConfig
from twin_cosim.twin.ur10e_params import JOINTS


@pytest.fixture(scope="module")
def run(tmp_path_factory, robot):
    folder = tmp_path_factory.mktemp("margins") / "run"
    result = simulate(RunConfig(stop_time=0.4), out_dir=folder, progress=False)
    return result.summary, pd.read_parquet(folder / "timeseries.parquet"), folder


def test_peak_speeds_and_position_room_per_joint(run, robot):
    summary, ts, _ = run
    m = summary["margins"]
    q = ts[[f"q_{n}" for n in JOINTS]].to_numpy()
    v = ts[[f"v_{n}" for n in JOINTS]].to_numpy()
    speed = np.abs(v).max(axis=0) / np.asarray(robot.v_max)
    room = np.minimum(q - np.asarray(robot.q_min), np.asarray(robot.q_max) - q).min(axis=0)
    np.testing.assert_allclose([m["joint_speed_fraction"][n] for n in JOINTS], speed, rtol=1e-12)
    np.testing.assert_allclose(
        [m["joint_position_margin_rad"][n] for n in JOINTS], room, rtol=1e-12
    )
    # the defaults' known weakness: the wrists pass 0.9 of their speed limit in the first
    # 0.4 s (deploy's velocity watchdog would stop them)
    assert max(m["joint_speed_fraction"][n] for n in ("wrist_1", "wrist_2")) > 0.9


def test_the_longest_saturation_is_a_streak_not_the_total(run):
    from twin_cosim.controller.metrics import _longest_streak

    assert _longest_streak(np.array([0, 1, 1, 0, 1, 1, 1, 0, 1], bool)) == 3
    assert _longest_streak(np.array([1, 1], bool)) == 2
    assert _longest_streak(np.zeros(4, bool)) == 0
    summary, ts, _ = run
    flags = ts["saturated"].to_numpy() > 0.5
    longest, k = 0, 0
    for f in flags:  # the plain loop, as the watchdog counts in real time
        k = k + 1 if f else 0
        longest = max(longest, k)
    assert summary["margins"]["saturated_longest_s"] == pytest.approx(longest / 500.0)


def test_the_tools_turn_from_its_start_orientation(run, robot):
    summary, ts, folder = run
    data = robot.model.createData()
    q = ts[[f"q_{n}" for n in JOINTS]].to_numpy()

    def rotation(qk):
        pin.framesForwardKinematics(robot.model, data, qk)
        return data.oMf[robot.tool_id].rotation.copy()

    start = rotation(q[0])
    # arccos of the trace: another formula than the recorder's log3
    angle = [
        np.arccos(np.clip((np.trace(start.T @ rotation(qk)) - 1) / 2, -1, 1)) for qk in q[::20]
    ]
    np.testing.assert_allclose(ts["tool_rotation"].to_numpy()[::20], angle, atol=1e-6)
    assert abs(ts["tool_rotation"].iloc[0]) < 1e-12  # the start
    turn = summary["margins"]["tool_rotation_rad"]
    assert turn["max"] == pytest.approx(ts["tool_rotation"].max(), rel=1e-12)
    assert turn["end"] == pytest.approx(ts["tool_rotation"].iloc[-1], rel=1e-12)
    assert turn["max"] > 0.1  # the paper's w_rot lets the tool turn
    on_disk = json.loads((folder / "summary.json").read_text())["margins"]
    assert on_disk == summary["margins"]


def test_what_deploys_watchdogs_would_say_of_a_twin_run(run):
    from twin_cosim.controller.watchdogs import Watchdogs

    summary, _, _ = run
    m = summary["margins"]
    w = Watchdogs(velocity_fraction=0.95, joint_margin_rad=0.1)
    excess = w.excess(m, summary["tracking_error_mm"]["max"])
    assert excess == pytest.approx(
        {
            "velocity_fraction": max(m["joint_speed_fraction"].values()) - 0.95,
            "joint_margin_rad": 0.1 - min(m["joint_position_margin_rad"].values()),
            "max_saturated_s": m["saturated_longest_s"] - 0.1,
            "max_tracking_error_m": summary["tracking_error_mm"]["max"] / 1e3 - 0.02,
        },
        rel=1e-12,
    )
    # the defaults' wrists pass 0.9 of their speed limit: deploy's dry run stops them
    assert Watchdogs().excess(m, 1.0)["velocity_fraction"] > 0
    assert Watchdogs().excess({"joint_speed_fraction": None}, 1.0) is None
    assert Watchdogs().excess(m, None) is None

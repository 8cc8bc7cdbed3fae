"""validation.generator: the synthetic UR10e robot logs the validation code is tested on."""

from __future__ import annotations

import ast
import gzip
import inspect
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pinocchio as pin
import pytest

from twin_cosim.twin import ur10e_params as ur
from twin_cosim.twin.model import Ur10eDescription, dh_forward_kinematics
from twin_cosim.validation import generator as gen
from twin_cosim.validation.generator import LogSpec, RobotTruth, generate, simulate

PERIOD = 0.002  # s, the 500 Hz log
# A realistic truth: a 3 kg tool 5 cm off the flange, armature, friction of the twin's
# default size, a pendant TCP 12 cm out.
TRUTH = RobotTruth(
    payload_mass=3.0,
    payload_com=(0.0, 0.01, 0.05),
    armature=(0.1,) * 6,
    viscous=(8.0, 8.0, 4.0, 1.5, 1.5, 1.5),
    coulomb=(10.0, 10.0, 6.0, 2.0, 2.0, 2.0),
    tcp_offset=(0.01, -0.02, 0.12),
)
# Written independently of gen.COLUMNS: UR's RTDE recipe order, vectors as name_0..name_5.
VECTORS = (
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "joint_temperatures",
)
EXPECTED_HEADER = (
    ["timestamp"] + [f"{v}_{i}" for v in VECTORS for i in range(6)] + ["speed_scaling"]
)


def cols(df: pd.DataFrame, name: str) -> np.ndarray:
    return df[[f"{name}_{i}" for i in range(6)]].to_numpy()


def with_truth(**changes) -> RobotTruth:
    fields = {k: getattr(TRUTH, k) for k in RobotTruth.__dataclass_fields__}
    return RobotTruth(**{**fields, **changes})


def inverse_dynamics(truth: RobotTruth, q, v, a) -> np.ndarray:
    """RNEA on an independent model of the truth robot, plus its friction."""
    model = Ur10eDescription(
        payload_mass=truth.payload_mass, payload_com=truth.payload_com, armature=truth.armature
    ).build()
    data = model.create_data()
    tau = np.array([pin.rnea(model.model, data, q[i], v[i], a[i]) for i in range(len(q))])
    return tau + truth.friction(v)


@pytest.fixture(scope="module")
def imperfect_log() -> tuple[LogSpec, pd.DataFrame]:
    spec = LogSpec(
        duration=4.0,
        seed=3,
        truth=TRUTH,
        q_noise=1e-4,
        qd_noise=2e-3,
        torque_noise=0.05,
        clock_jitter=1e-4,
        drop_fraction=0.05,
        duplicate_fraction=0.02,
        clock_start=1234.5,
    )
    return spec, generate(spec)


# --- files ------------------------------------------------------------------------------


def first_line(path: Path) -> str:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:
        return f.readline().rstrip("\n")


@pytest.mark.parametrize("name", ["ur_rtde.csv", "ur_rtde.csv.gz", "record.csv"])
def test_files_have_the_recorders_header_and_read_back_exactly(tmp_path, imperfect_log, name):
    _, df = imperfect_log
    assert list(df.columns) == EXPECTED_HEADER and len(EXPECTED_HEADER) == 68
    path = tmp_path / name
    if name.startswith("ur_rtde"):
        gen.write_ur_rtde(df, path)
        sep = ","
    else:
        gen.write_record_py(df, path)
        sep = " "
    assert first_line(path).split(sep) == EXPECTED_HEADER  # exactly, in order, no index
    if name.endswith(".gz"):
        assert path.read_bytes()[:2] == b"\x1f\x8b"  # gzip by suffix
    back = pd.read_csv(path, sep=sep)
    assert list(back.columns) == EXPECTED_HEADER and len(back) == len(df)
    np.testing.assert_allclose(back.to_numpy(), df.to_numpy(), rtol=1e-12, atol=0)


def test_ur_rtde_six_decimals_as_the_library_writes(tmp_path, imperfect_log):
    _, df = imperfect_log
    path = tmp_path / "six.csv"
    gen.write_ur_rtde(df.head(5), path, decimals=6)
    row = path.read_text().splitlines()[1].split(",")
    assert all(len(x.split(".")[1]) == 6 for x in row)
    back = pd.read_csv(path)
    np.testing.assert_allclose(back.to_numpy(), df.head(5).to_numpy(), rtol=0, atol=5e-7)


# --- kinematics --------------------------------------------------------------------------


def test_tcp_pose_is_fk_of_actual_q_and_the_offset_is_r_times_offset():
    plain = generate(LogSpec(duration=2.0))
    robot = Ur10eDescription(armature=(0.0,) * 6).build()
    q = cols(plain, "actual_q")
    pose = cols(plain, "actual_TCP_pose")
    for i in range(0, len(q), 50):
        m = robot.tool_pose(q[i])
        np.testing.assert_allclose(pose[i, :3], m.translation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pose[i, 3:], pin.log3(m.rotation), rtol=0, atol=1e-12)
        # And the same as UR's DH closed form, independent of Pinocchio.
        np.testing.assert_allclose(pose[i, :3], dh_forward_kinematics(q[i])[:3, 3], atol=1e-12)

    offset = np.array([0.01, -0.02, 0.12])
    tcp = generate(LogSpec(duration=2.0, truth=RobotTruth(tcp_offset=tuple(offset))))
    np.testing.assert_array_equal(cols(tcp, "actual_q"), q)  # the TCP does not move the arm
    shifted = cols(tcp, "actual_TCP_pose")
    for i in range(0, len(q), 50):
        r = robot.tool_pose(q[i]).rotation
        np.testing.assert_allclose(shifted[i, :3] - pose[i, :3], r @ offset, atol=1e-12)
        np.testing.assert_allclose(shifted[i, 3:], pose[i, 3:], atol=1e-12)
    assert np.linalg.norm(shifted[:, :3] - pose[:, :3], axis=1) == pytest.approx(
        np.linalg.norm(offset), abs=1e-12
    )


def test_tcp_speed_is_the_derivative_of_the_tcp_pose():
    df = generate(LogSpec(duration=3.0, truth=with_truth(tcp_offset=(0.05, 0.0, 0.2))))
    pose, speed = cols(df, "actual_TCP_pose"), cols(df, "actual_TCP_speed")
    dp = (pose[2:, :3] - pose[:-2, :3]) / (2 * PERIOD)
    scale = np.abs(speed[:, :3]).max()
    assert scale > 0.2  # m/s: the TCP really moves
    # Central differences are O(T^2): 2e-4 of the peak (the friction zero crossings kink
    # the velocity); a frame or lever-arm error would be of the order of the speed itself.
    np.testing.assert_allclose(dp, speed[1:-1, :3], rtol=0, atol=2e-4 * scale)


# --- dynamics ----------------------------------------------------------------------------


def test_exact_simulation_satisfies_the_truth_inverse_dynamics():
    truth = with_truth(delay=0.004)
    sim = simulate(LogSpec(duration=2.0, truth=truth))
    tau = inverse_dynamics(truth, sim.q, sim.v, sim.a)
    scale = np.abs(sim.tau_applied).max(axis=0)
    np.testing.assert_allclose(tau, sim.tau_applied, rtol=0, atol=1e-9 * scale.max())
    # The delay: what acts at t is what was commanded 2 samples (4 ms) earlier.
    np.testing.assert_array_equal(sim.tau_applied[2:], sim.tau_cmd[:-2])


def midpoint_torque(df: pd.DataFrame, truth: RobotTruth) -> np.ndarray:
    """Inverse dynamics over each log interval [t_i, t_i+1] from the log alone: the mean
    acceleration (qd_i+1 - qd_i) / T at the mean state. Over the interval the held command
    is constant, so this is the torque that acted there, to O(T^2)."""
    q, qd = cols(df, "actual_q"), cols(df, "actual_qd")
    a = np.diff(qd, axis=0) / PERIOD
    return inverse_dynamics(truth, 0.5 * (q[1:] + q[:-1]), 0.5 * (qd[1:] + qd[:-1]), a)


def shift_residuals(tau_id: np.ndarray, moment: np.ndarray, shifts: range) -> np.ndarray:
    """RMS of tau_id over interval i minus target_moment[i - s], per shift s."""
    start = max(shifts) + 5
    n = len(tau_id)
    return np.array(
        [np.sqrt(np.mean((tau_id[start:] - moment[start - s : n - s]) ** 2)) for s in shifts]
    )


@pytest.mark.parametrize(("delay", "samples"), [(0.0, 0), (0.004, 2)])
def test_logged_torque_is_inverse_dynamics_shifted_by_the_delay(delay, samples):
    truth = with_truth(delay=delay)
    df = generate(LogSpec(duration=4.0, truth=truth))
    moment = cols(df, "target_moment")
    tau_id = midpoint_torque(df, truth)
    shifts = range(0, 8)
    rms = shift_residuals(tau_id, moment, shifts)
    assert int(np.argmin(rms)) == samples
    # Documented tolerance: at the right shift the log reproduces the dynamics to 0.02 N m
    # RMS (0.1 N m peak, at the Coulomb zero crossings) on torques up to ~110 N m; one
    # sample off is at least 5x worse.
    assert rms[samples] < 0.02
    assert np.sort(rms)[1] > 5 * rms[samples]
    start = samples + 5
    peak = np.abs(tau_id[start:] - moment[start - samples : len(tau_id) - samples]).max()
    assert peak < 0.1
    assert np.abs(moment).max() > 50.0  # the test is not on a robot at rest


def test_currents_are_torques_over_the_torque_constants():
    truth = with_truth(delay=0.004)
    df = generate(LogSpec(duration=1.0, truth=truth))
    kt = np.asarray(gen.TORQUE_CONSTANTS)
    np.testing.assert_allclose(cols(df, "target_current") * kt, cols(df, "target_moment"))
    # actual_current is the torque acting now: the command of 2 samples (the delay) before.
    np.testing.assert_allclose(
        cols(df, "actual_current")[2:] * kt, cols(df, "target_moment")[:-2], rtol=1e-12
    )
    np.testing.assert_array_equal(cols(df, "joint_temperatures"), 30.0)
    np.testing.assert_array_equal(df["speed_scaling"], 1.0)


# --- not the twin ------------------------------------------------------------------------


def test_generator_does_not_share_the_twin_plants_code_path():
    source = Path(inspect.getfile(gen)).read_text()
    imported = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
    assert not any(
        m.startswith(tuple(f"twin_cosim.twin.{m}" for m in ("plants", "friction", "integrators")))
        for m in imported
    )
    # Nor does anything it imports pull the plants in.
    probe = (
        "import sys, twin_cosim.validation.generator; "
        "print(any(m.startswith('twin_cosim.twin.plants') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

    from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant

    twin_step = inspect.signature(PinocchioPlant).parameters["internal_step"].default
    assert gen.INTEGRATION_STEP == 0.25e-3 and twin_step != gen.INTEGRATION_STEP
    assert simulate(LogSpec(duration=0.01)).integration_step == gen.INTEGRATION_STEP


def test_friction_too_stiff_for_the_integrator_is_refused():
    with pytest.raises(ValueError, match="too stiff"):
        simulate(LogSpec(duration=0.01, truth=RobotTruth(coulomb=(2.0,) * 6)))
    with pytest.raises(ValueError, match="not a multiple"):
        simulate(LogSpec(duration=0.01, truth=RobotTruth(delay=0.0031)))


# --- log imperfections -------------------------------------------------------------------


def test_drops_duplicates_jitter_and_noise_are_as_specified(imperfect_log):
    spec, df = imperfect_log
    n = round(spec.duration * spec.rate)  # 2000 samples
    dropped = round(spec.drop_fraction * n)  # 100
    duplicated = round(spec.duplicate_fraction * (n - dropped))  # 38
    assert len(df) == n - dropped + duplicated
    assert int(df.duplicated().sum()) == duplicated  # exact copies of whole rows

    ts = df["timestamp"].to_numpy()
    dt = np.diff(ts)
    assert int(np.sum(dt == 0.0)) == duplicated and np.all(dt >= 0.0)
    assert np.all(np.diff(np.unique(ts)) > 0)  # strictly increasing but for the duplicates
    unique = df.drop_duplicates()
    slot = np.round((unique["timestamp"].to_numpy() - spec.clock_start) / PERIOD)
    assert len(np.unique(slot)) == n - dropped  # every kept sample in its own 2 ms slot
    gaps = np.diff(slot)
    assert 0 < np.sum(gaps > 1) <= dropped  # gaps: runs of dropped samples
    jitter = unique["timestamp"].to_numpy() - spec.clock_start - slot * PERIOD
    assert np.abs(jitter).max() <= 0.4 * PERIOD + 1e-12
    assert np.std(jitter) == pytest.approx(spec.clock_jitter, rel=0.1)

    # Noise: the logged measurement minus the exact state, at the kept samples.
    sim = simulate(spec)
    idx = slot.astype(int)
    assert np.std(cols(unique, "actual_q") - sim.q[idx]) == pytest.approx(spec.q_noise, rel=0.05)
    assert np.std(cols(unique, "actual_qd") - sim.v[idx]) == pytest.approx(spec.qd_noise, rel=0.05)
    assert np.std(cols(unique, "target_moment") - sim.tau_cmd[idx]) == pytest.approx(
        spec.torque_noise, rel=0.05
    )
    # The reference is exact: target_* carry no noise.
    qr, _, _ = gen.reference(sim.t[idx])
    np.testing.assert_array_equal(cols(unique, "target_q"), qr)


# --- limits ------------------------------------------------------------------------------


def test_motion_stays_inside_the_ur10e_limits():
    q_lim, v_lim = np.array(ur.POSITION_LIMIT), np.array(ur.VELOCITY_LIMIT)
    # The reference, analytically, over ten minutes.
    t = np.arange(0.0, 600.0, PERIOD)
    q, qd, _ = gen.reference(t)
    assert np.all(np.abs(q) < q_lim) and np.all(np.abs(qd) < 0.5 * v_lim)
    np.testing.assert_allclose(q[0], gen.Q_SEED, atol=0)  # starts at the start pose, at rest
    np.testing.assert_array_equal(qd[0], 0.0)
    # The robot tracking it, with payload and friction.
    df = generate(LogSpec(duration=5.0, truth=TRUTH))
    aq, aqd = cols(df, "actual_q"), cols(df, "actual_qd")
    assert np.all(np.abs(aq) < q_lim) and np.all(np.abs(aqd) < 0.5 * v_lim)
    assert np.all(np.abs(cols(df, "target_moment")) < 0.75 * np.array(ur.TORQUE_LIMIT))
    assert np.abs(aq - cols(df, "target_q")).max() < 0.03  # rad: it tracks
    assert np.abs(aqd).max(axis=0).min() > 0.3  # rad/s: every joint is excited

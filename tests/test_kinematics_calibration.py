"""Calibrated kinematics: ``twin.model.DhDeltas`` and ``validation.kinematics_fit``
(``--calibrate kinematics``) on generated logs of a truth with factory-calibration deltas."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from twin_cosim.twin import ur10e_params as ur
from twin_cosim.twin.model import DhDeltas, Ur10eDescription, _joint_origin, dh_forward_kinematics
from twin_cosim.twin.outcome import InputError
from twin_cosim.validation.generator import LogSpec, RobotTruth, generate
from twin_cosim.validation.kinematics_fit import (
    N_PARAMS,
    _frames,
    _jacobian,
    _residual,
    _State,
    _tcp,
    description_with,
    fit_kinematics,
)
from twin_cosim.validation.logs import RobotLog

# One worker runs the module: its module fixtures are computed once, not on each worker.
pytestmark = pytest.mark.xdist_group("kinematics_calibration")

TCP = (0.01, -0.02, 0.12)  # m, tool0: a pendant TCP 12 cm out
# Independent noise on the logged pose, the size of ur_rtde's 6-decimal rounding: the
# controller computes the pose from the same encoders as actual_q, so there is no more.
POSE_NOISE = 1e-6
DURATION = 20.0  # s: 10 000 rows at 500 Hz; every joint sweeps +-0.35..0.58 rad


def realistic_deltas(seed: int, zero: tuple[tuple[str, int], ...] = ()) -> DhDeltas:
    """UR's factory deltas are 0.1-1 mm and 0.1-1 mrad: a random sign and size in that
    range for each of the 30 (Hayati's beta drawn after the DH four, which are as they
    were before beta); ``zero``: (kind, row) pairs set to 0."""
    rng = np.random.default_rng(seed)
    values = rng.choice([-1.0, 1.0], (4, 6)) * rng.uniform(1e-4, 1e-3, (4, 6))
    beta = rng.choice([-1.0, 1.0], 6) * rng.uniform(1e-4, 1e-3, 6)
    values = np.vstack([values, beta])
    for kind, row in zero:
        values[DhDeltas.NAMES.index(kind), row] = 0.0
    return DhDeltas(*(tuple(v) for v in values))


# The truth within the identifiable parameters: d2 = d3 = 0 (of the parallel joints' d's
# only the sum is seen, kept in d4), beta only on the parallel rows 2 and 3 (on rows 1, 4
# and 5 it is a zero offset); row 6 random (it is exactly a TCP offset).
IDENTIFIABLE = realistic_deltas(7, zero=(("d", 1), ("d", 2), ("beta", 0), ("beta", 3), ("beta", 4)))
# Every delta random, d2, d3 and every beta too.
FULL = realistic_deltas(11)
REDUNDANT = {"d2", "d3", "a6", "d6", "alpha6", "theta6", "beta1", "beta4", "beta5", "beta6"}


def robot_log(df, name: str = "generated") -> RobotLog:
    columns = {
        n: df[[f"{n}_{i}" for i in range(6)]].to_numpy() for n in ("actual_q", "actual_TCP_pose")
    }
    return RobotLog(Path(name), "ur_rtde", df["timestamp"].to_numpy(), columns, 0)


def generated(deltas: DhDeltas) -> RobotLog:
    truth = RobotTruth(dh_deltas=deltas, tcp_offset=TCP)
    return robot_log(generate(LogSpec(duration=DURATION, truth=truth, pose_noise=POSE_NOISE)))


@pytest.fixture(scope="module")
def identifiable_fit() -> tuple[RobotLog, dict]:
    log = generated(IDENTIFIABLE)
    return log, fit_kinematics(log, Ur10eDescription())


@pytest.fixture(scope="module")
def full_fit() -> tuple[RobotLog, dict]:
    log = generated(FULL)
    return log, fit_kinematics(log, Ur10eDescription())


def values(fit: dict, kind: str) -> np.ndarray:
    return np.array(fit["dh_deltas"][kind]["value"])


# --- the model ------------------------------------------------------------------------------


def test_the_fields_are_the_names():
    # Code that iterates DhDeltas.NAMES (the fit, a twin file's table) sees every field.
    assert tuple(f.name for f in dataclasses.fields(DhDeltas)) == DhDeltas.NAMES
    assert DhDeltas.NAMES == ("a", "d", "alpha", "theta", "beta")


def test_zero_deltas_are_the_published_model():
    today, zeros = Ur10eDescription(), Ur10eDescription(dh_deltas=DhDeltas())
    assert today.urdf() == zeros.urdf()  # the same text, so the same model bit for bit
    robot = zeros.build()
    for j in range(1, 7):
        # Joint j's placement is the published DH row j-1's Tz Tx Rx (to the URDF text's
        # rpy round trip: cos(pi/2) reads back as 2e-16, today as before).
        nominal = pin.SE3.Identity() if j == 1 else _joint_origin(j - 2)
        np.testing.assert_allclose(
            robot.model.jointPlacements[j].homogeneous, nominal.homogeneous, rtol=0, atol=1e-15
        )
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, (10, 6)):
        np.testing.assert_allclose(
            robot.tool_pose(q).homogeneous, dh_forward_kinematics(q), rtol=0, atol=1e-12
        )


def test_a_zero_beta_is_no_turn_at_all():
    """Beta zero (as written, or -0.0) adds no product: each joint's placement is the DH
    row's Tz Tx Rx exactly, as it was before beta, with the other deltas or without."""
    no_beta = dataclasses.replace(FULL, beta=(0.0,) * 6)
    assert (
        Ur10eDescription(dh_deltas=no_beta).urdf()
        == Ur10eDescription(dh_deltas=dataclasses.replace(FULL, beta=(-0.0,) * 6)).urdf()
    )
    assert Ur10eDescription(dh_deltas=DhDeltas(beta=(-0.0,) * 6)).urdf() == (
        Ur10eDescription().urdf()
    )
    for i in range(6):
        tz_tx_rx = pin.SE3(
            pin.utils.rotate("x", ur.DH_ALPHA[i] + FULL.alpha[i]),
            np.array([ur.DH_A[i] + FULL.a[i], 0.0, ur.DH_D[i] + FULL.d[i]]),
        )
        assert np.array_equal(_joint_origin(i, no_beta).homogeneous, tz_tx_rx.homogeneous)
    robot = Ur10eDescription(dh_deltas=no_beta).build()
    for q in np.random.default_rng(5).uniform(-3, 3, (5, 6)):
        np.testing.assert_allclose(
            robot.tool_pose(q).homogeneous, dh_forward_kinematics(q, no_beta), rtol=0, atol=1e-12
        )


def test_beta_is_a_turn_about_the_rows_y_axis_after_its_rx():
    """Hayati's placement: DH row i then Ry(beta_i), so joint i+1's axis tilts about DH
    frame i's y axis, and the frame's origin stays where it was."""
    beta = DhDeltas(beta=(0.0, 1e-3, 0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(
        _joint_origin(1, beta).homogeneous,
        (_joint_origin(1) * pin.SE3(pin.utils.rotate("y", 1e-3), np.zeros(3))).homogeneous,
        rtol=0,
        atol=1e-16,
    )
    q = np.random.default_rng(6).uniform(-3, 3, 6)
    # Joint 3's axis (DH frame 2's z) tilts by 1 mrad towards frame 2's x, about its y.
    f_nominal, f_tilted = _frames(q[None], np.zeros((5, 6))), _frames(q[None], _dh(beta))
    z, x, y = (f_nominal[2][0, :3, k] for k in (2, 0, 1))
    np.testing.assert_allclose(f_tilted[2][0, :3, 2], np.cos(1e-3) * z + np.sin(1e-3) * x)
    np.testing.assert_allclose(f_tilted[2][0, :3, 1], y, atol=1e-16)
    np.testing.assert_allclose(f_tilted[2][0, :3, 3], f_nominal[2][0, :3, 3], atol=1e-16)


def _dh(deltas: DhDeltas) -> np.ndarray:
    return np.array([getattr(deltas, k) for k in DhDeltas.NAMES])


def test_deltas_move_the_model_as_the_corrected_dh_chain():
    robot = Ur10eDescription(dh_deltas=FULL).build()
    nominal = Ur10eDescription().build()
    rng = np.random.default_rng(4)
    for q in rng.uniform(-3, 3, (10, 6)):
        np.testing.assert_allclose(
            robot.tool_pose(q).homogeneous, dh_forward_kinematics(q, FULL), rtol=0, atol=1e-12
        )
        moved = np.linalg.norm(robot.tool_pose(q).translation - nominal.tool_pose(q).translation)
        assert moved > 2e-4  # m: the deltas are not lost on the way
    # dtheta is the joint's zero offset: FK(q) with it is FK(q + dtheta) without.
    offset = DhDeltas(theta=FULL.theta)
    q = rng.uniform(-3, 3, 6)
    np.testing.assert_allclose(
        Ur10eDescription(dh_deltas=offset).build().tool_pose(q).homogeneous,
        nominal.tool_pose(q + np.array(FULL.theta)).homogeneous,
        rtol=0,
        atol=1e-12,
    )
    # The link is the body: its published CoM stays where it is in its corrected DH frame.
    for i in range(6):
        lever = robot.model.inertias[i + 1].lever
        np.testing.assert_allclose(_joint_origin(i, FULL).actInv(lever), ur.COM_DH[i], atol=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"a": (0.06, 0, 0, 0, 0, 0)}, r"dh_deltas\.a must be small .*0\.05 m"),
        ({"d": (0, 0, 0, 0, 0, -0.051)}, r"dh_deltas\.d must be small"),
        ({"alpha": (0, 0.2, 0, 0, 0, 0)}, r"dh_deltas\.alpha must be small .*0\.1 rad"),
        ({"theta": (0, 0, 0, float("nan"), 0, 0)}, r"dh_deltas\.theta must be 6 finite"),
        ({"beta": (0, 0.11, 0, 0, 0, 0)}, r"dh_deltas\.beta must be small .*0\.1 rad"),
        ({"beta": (0, 0, -0.2, 0, 0, 0)}, r"dh_deltas\.beta must be small .*got 0\.2 rad"),
        ({"beta": (0.0,) * 7}, r"dh_deltas\.beta must be 6 finite"),
        ({"theta": (0.0,) * 5}, r"dh_deltas\.theta must be 6 finite"),
        ({"a": "abcdef"}, r"dh_deltas\.a must be 6 numbers"),
    ],
)
def test_out_of_range_deltas_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message) as info:
        DhDeltas(**kwargs)
    assert "\n" not in str(info.value)


def test_generated_pose_is_the_truths_kinematics():
    truth = RobotTruth(dh_deltas=FULL, tcp_offset=TCP)
    df = generate(LogSpec(duration=1.0, truth=truth))
    log = robot_log(df)
    q, pose = log.get("actual_q"), log.get("actual_TCP_pose")
    for i in range(0, len(q), 50):
        t = dh_forward_kinematics(q[i], FULL)  # UR's closed form with the deltas
        np.testing.assert_allclose(pose[i, :3], t[:3, 3] + t[:3, :3] @ TCP, atol=1e-12)
        np.testing.assert_allclose(pin.exp3(pose[i, 3:]), t[:3, :3], atol=1e-12)


def test_pose_noise_is_as_specified_and_changes_nothing_else():
    spec = LogSpec(duration=1.0, q_noise=1e-4, drop_fraction=0.05, seed=5)
    clean, noisy = generate(spec), generate(LogSpec(**{**spec.__dict__, "pose_noise": 1e-5}))
    pose = [f"actual_TCP_pose_{i}" for i in range(6)]
    others = [c for c in clean.columns if c not in pose]
    np.testing.assert_array_equal(clean[others].to_numpy(), noisy[others].to_numpy())
    dp = noisy[pose[:3]].to_numpy() - clean[pose[:3]].to_numpy()
    rotvec = lambda df: np.array(df[pose[3:]].to_numpy())  # noqa: E731 (a writable copy)
    turn = Rotation.from_rotvec(rotvec(noisy)) * Rotation.from_rotvec(rotvec(clean)).inv()
    assert np.std(dp) == pytest.approx(1e-5, rel=0.05)
    assert np.sqrt(np.mean(turn.magnitude() ** 2) / 3) == pytest.approx(1e-5, rel=0.05)


# --- the fit ---------------------------------------------------------------------------------


def z_scores(fit: dict, truth: DhDeltas) -> np.ndarray:
    """(estimate - truth) / standard error of every identified delta of rows 1-5 and of
    the TCP (against the truth's TCP seen from the published tool0, ``tcp_equivalent``)."""
    z = []
    for kind in DhDeltas.NAMES:
        entry = fit["dh_deltas"][kind]
        for row in range(5):  # row 6 is in the TCP
            if entry["identified"][row]:
                z.append((entry["value"][row] - getattr(truth, kind)[row]) / entry["se"][row])
    expected = tcp_equivalent(truth)
    tcp = fit["tcp_offset"]
    pos_err = np.array(tcp["position_m"]["value"]) - expected.translation
    r_fit = Rotation.from_rotvec(tcp["rotation_rad"]["value"]).as_matrix()
    rot_err = pin.log3(expected.rotation.T @ r_fit)  # a small turn about the TCP's axes
    z += list(pos_err / tcp["position_m"]["se"]) + list(rot_err / tcp["rotation_rad"]["se"])
    return np.array(z)


def tcp_equivalent(truth: DhDeltas) -> pin.SE3:
    """Row 6 is a constant transform after the last joint: what the fit sees as the TCP is
    the truth's TCP seen from the published tool0, Tz(d6)^-1 Rz Tz Tx Rx (corrected) TCP."""
    row6 = pin.SE3(pin.utils.rotate("z", truth.theta[5]), np.zeros(3)) * _joint_origin(5, truth)
    return _joint_origin(5).inverse() * row6 * pin.SE3(np.eye(3), np.array(TCP))


def test_fit_recovers_the_truth_within_its_standard_errors(identifiable_fit):
    _, fit = identifiable_fit
    held = fit["held_back"]
    assert held["before"]["position_mm"]["rms"] > 0.5  # the deltas matter ...
    assert held["after"]["position_mm"]["rms"] < 0.05  # ... and the fit removes them
    assert held["after"]["orientation_mrad"]["rms"] < 0.05
    assert set(fit["unidentifiable"]) == REDUNDANT and fit["rank"] == 26
    for kind in DhDeltas.NAMES:
        assert not fit["dh_deltas"][kind]["identified"][5]
        assert fit["dh_deltas"][kind]["se"][5] is None
    # 4 standard errors, not 3: of 26 correlated estimates one falls beyond 3 by chance in
    # about 1 log in 15 (this one's worst is 2.82); beyond 4 in about 1 in 700. That the
    # standard errors are the estimates' real scatter is the next test's.
    z = z_scores(fit, IDENTIFIABLE)
    assert len(z) == 26 and np.abs(z).max() < 4.0, np.round(z, 2)


def test_hayati_beta_of_the_parallel_rows_is_recovered(identifiable_fit):
    """The truth tilts joints 3 and 4 about their rows' y axes (beta2, beta3, which
    standard DH cannot express): the fit finds both within 4 standard errors, resolved to
    a small fraction of their size."""
    _, fit = identifiable_fit
    beta = fit["dh_deltas"]["beta"]
    assert beta["unit"] == "rad"
    assert beta["identified"] == [False, True, True, False, False, False]
    for row in (1, 2):
        truth = IDENTIFIABLE.beta[row]
        assert abs(truth) > 1e-4 and beta["se"][row] < 0.01 * abs(truth)
        assert abs(beta["value"][row] - truth) < 4 * beta["se"][row], (beta, truth)
    assert beta["value"][0] == beta["value"][3] == beta["value"][4] == 0.0  # fixed


def test_the_jacobian_is_the_poses_derivative():
    """The analytic Jacobian against central differences, at deltas of every kind (a beta
    turns the row's x axis, about which a and alpha act, away from the frame's)."""
    rng = np.random.default_rng(8)
    q = rng.uniform(-3, 3, (8, 6))
    s = _State(10 * _dh(FULL), np.array(TCP), Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix())
    frames = _frames(q, s.dh)
    p, R = _tcp(frames, s)
    J = _jacobian(frames, p, R, s.dh)
    h = 1e-6
    for k in range(N_PARAMS):
        step = np.zeros(N_PARAMS)
        step[k] = h
        # The residual is log - model: its derivative is minus the model's.
        plus, minus = (
            _residual(*_tcp(_frames(q, t.dh), t), p, R) for t in (s.stepped(step), s.stepped(-step))
        )
        np.testing.assert_allclose(-(plus - minus) / (2 * h), J[:, :, k], rtol=0, atol=1e-8)


def test_standard_errors_are_the_scatter_of_the_estimates(identifiable_fit):
    """12 draws of the pose noise on one motion (every 5th row of the log, for speed):
    the errors over their standard errors scatter as N(0, 1)."""
    log, _ = identifiable_fit
    q = log.get("actual_q")[::5]
    robot = Ur10eDescription(dh_deltas=IDENTIFIABLE).build()
    tcp = pin.SE3(np.eye(3), np.array(TCP))
    exact = [robot.tool_pose(qi) * tcp for qi in q]  # the pose without noise
    rng = np.random.default_rng(0)
    z = []
    for _ in range(12):
        pose = np.array(
            [
                np.r_[m.translation + rng.normal(0, POSE_NOISE, 3),
                      pin.log3(m.rotation @ pin.exp3(rng.normal(0, POSE_NOISE, 3)))]
                for m in exact
            ]
        )  # fmt: skip
        draw = RobotLog(
            log.path, log.format, log.t[::5], {"actual_q": q, "actual_TCP_pose": pose}, 0
        )
        z.append(z_scores(fit_kinematics(draw, Ur10eDescription()), IDENTIFIABLE))
    z = np.concatenate(z)
    # Measured: std 1.03, mean 0.10 over these 312 (0.99 for the 24 of beta2, beta3). A standard
    # error off by a factor (the rotation weight, a missing square root) would be far out.
    assert 0.7 < z.std() < 1.4 and abs(z.mean()) < 0.3


def test_parallel_joints_share_one_d_and_row_six_is_the_tcp(full_fit):
    _, fit = full_fit
    assert set(fit["unidentifiable"]) == REDUNDANT
    reasons = fit["unidentifiable_reasons"]
    assert "parallel" in reasons["d2"] and "1 x d4" in reasons["d2"]
    assert all("TCP" in reasons[n] for n in ("a6", "d6", "alpha6", "theta6", "beta6"))
    # Beta where the row's axes are perpendicular and meet is a turn about the joint's own
    # axis: its row's zero offset (beta5 with a minus: alpha5 = -pi/2 turns y onto -z).
    assert "zero offset" in reasons["beta1"] and "1 x theta1" in reasons["beta1"]
    assert "zero offset" in reasons["beta4"] and "1 x theta4" in reasons["beta4"]
    assert "zero offset" in reasons["beta5"] and "-1 x theta5" in reasons["beta5"]
    assert values(fit, "beta")[[0, 3, 4, 5]].tolist() == [0.0] * 4  # fixed
    # ... so theta carries it: exactly at the published geometry, to the product of two
    # deltas (<= 1 mrad x 1 mrad, measured 1.2 urad) at the truth's.
    theta, sign = values(fit, "theta"), {0: 1.0, 3: 1.0, 4: -1.0}
    for row, s in sign.items():
        assert theta[row] == pytest.approx(FULL.theta[row] + s * FULL.beta[row], abs=3e-6)
    d = values(fit, "d")
    assert d[1] == d[2] == 0.0  # fixed at the description's value
    # d4 carries the sum. Not exactly: the truth's alpha2, alpha3 (about x) and beta2,
    # beta3 (about y) tilt the "parallel" axes by <= 1.4 mrad per row, so a shift along
    # axis 2 differs from one along axis 4 by <= 1 mm x 2.8 mrad: 5 um bounds it (measured
    # 0.4 um).
    assert d[3] == pytest.approx(FULL.d[1] + FULL.d[2] + FULL.d[3], abs=5e-6)
    held = fit["held_back"]
    assert held["before"]["position_mm"]["rms"] > 0.5
    assert held["after"]["position_mm"]["rms"] < 0.05
    assert held["after"]["orientation_mrad"]["rms"] < 0.05


def test_description_with_the_fit_reproduces_the_robots_pose(identifiable_fit):
    log, fit = identifiable_fit
    desc = description_with(Ur10eDescription(payload_mass=2.0), fit)
    assert desc.payload_mass == 2.0  # the rest of the description is kept
    robot = desc.build()
    tcp = pin.SE3(
        Rotation.from_rotvec(fit["tcp_offset"]["rotation_rad"]["value"]).as_matrix(),
        np.array(fit["tcp_offset"]["position_m"]["value"]),
    )
    q, pose = log.get("actual_q"), log.get("actual_TCP_pose")
    for i in range(len(q) - 1, int(0.7 * len(q)), -300):  # held-back rows
        m = robot.tool_pose(q[i]) * tcp
        assert np.linalg.norm(m.translation - pose[i, :3]) < 2e-5  # m: 20 noise sigmas


def test_a_real_ur10e_calibration_is_small_deltas_with_hayati_beta(identifiable_fit):
    """A real UR10e's factory DH (Universal Robots' ur_calibration documentation): its
    parallel axes 2-4 are tilted about their y axes, which standard DH writes as
    d2 = 439 m, d3 = -446 m; small deltas alone left 0.15 mm / 0.31 mrad of it. With
    Hayati's beta on rows 2 and 3 the arm is small deltas exactly."""
    theta = (-2.4147806894359e-07, 1.60233952386695, -1.68607190752171, 0.0837331147700119,
             -1.01260355871158e-07, 3.91986209186124e-08)  # fmt: skip
    a = (2.12234865571206e-05, 0.0193171326277006, -0.569251663611088,
         -4.61409023720934e-05, -6.39280053471802e-05, 0.0)  # fmt: skip
    d = (0.180539811714259, 439.140974079901, -446.027059806332, 7.0603368964236,
         0.119811341150314, 0.115670917257426)  # fmt: skip
    alpha = (1.57014608044242, 0.0013941666682559, 0.00693818880325995, 1.56998468543761,
             -1.57038520649543, 0.0)  # fmt: skip
    log, _ = identifiable_fit
    q = log.get("actual_q")
    t = np.broadcast_to(np.eye(4), (len(q), 4, 4))
    for i in range(6):  # the plain DH chain of the real arm's table
        th, ct, st = q[:, i] + theta[i], np.cos(alpha[i]), np.sin(alpha[i])
        m = np.zeros((len(q), 4, 4))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = np.cos(th), -np.sin(th) * ct, np.sin(th) * st
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = np.sin(th), np.cos(th) * ct, -np.cos(th) * st
        m[:, 0, 3], m[:, 1, 3] = a[i] * np.cos(th), a[i] * np.sin(th)
        m[:, 2, 1], m[:, 2, 2], m[:, 2, 3], m[:, 3, 3] = st, ct, d[i], 1.0
        t = t @ m
    pose = np.concatenate([t[:, :3, 3], Rotation.from_matrix(t[:, :3, :3]).as_rotvec()], axis=1)
    real = RobotLog(Path("real"), "ur_rtde", log.t, {"actual_q": q, "actual_TCP_pose": pose}, 0)
    fit = fit_kinematics(real, Ur10eDescription())
    held = fit["held_back"]
    # Measured: 0.66 mm / 2.9 mrad before; after, 3e-11 mm / 6e-13 mrad (rounding).
    assert held["before"]["position_mm"]["rms"] > 0.5
    assert held["before"]["orientation_mrad"]["rms"] > 2.0
    assert held["after"]["position_mm"]["rms"] < 0.01
    assert held["after"]["orientation_mrad"]["rms"] < 0.01
    assert fit["converged"] and fit["rank"] == 26
    # The tilts: joint 3's axis by 1.393 mrad about row 2's y, joint 4's by -0.580 mrad.
    beta = values(fit, "beta")
    np.testing.assert_allclose(beta[1:3], [1.3935e-3, -0.5802e-3], atol=1e-7)
    # Every delta is a correction of the published arm (a plain-DH file is not).
    desc = description_with(Ur10eDescription(), fit)
    tcp = fit["tcp_offset"]
    m = desc.build().tool_pose(q[-1]) * pin.SE3(
        Rotation.from_rotvec(tcp["rotation_rad"]["value"]).as_matrix(),
        np.array(tcp["position_m"]["value"]),
    )
    np.testing.assert_allclose(m.translation, pose[-1, :3], rtol=0, atol=1e-9)


def test_the_report_is_json(identifiable_fit):
    import json

    _, fit = identifiable_fit
    back = json.loads(json.dumps(fit, allow_nan=False))
    assert back["rows_used"] == 7000 and back["rotation_weight_m"] == 1.0
    assert back["parameters"] == 36
    assert list(back["dh_deltas"]) == list(DhDeltas.NAMES)  # a, d, alpha, theta, beta
    assert len(back["dh_deltas"]["beta"]["value"]) == 6


# --- bad input -------------------------------------------------------------------------------


def test_a_log_without_the_tcp_pose_names_the_column(identifiable_fit):
    log, _ = identifiable_fit
    no_pose = RobotLog(log.path, log.format, log.t, {"actual_q": log.get("actual_q")}, 0)
    with pytest.raises(InputError, match="has no actual_TCP_pose") as info:
        fit_kinematics(no_pose, Ur10eDescription())
    assert "\n" not in str(info.value)


def test_too_few_rows_or_no_motion_is_bad_input(identifiable_fit):
    log, _ = identifiable_fit
    short = RobotLog(
        log.path, log.format, log.t[:150], {k: v[:150] for k, v in log.columns.items()}, 0
    )
    with pytest.raises(InputError, match="150 rows"):
        fit_kinematics(short, Ur10eDescription())
    # A parked robot: every row the same posture.
    still = {k: np.repeat(v[:1], 500, axis=0) for k, v in log.columns.items()}
    parked = RobotLog(log.path, log.format, log.t[:500], still, 0)
    with pytest.raises(InputError, match="no joint moves"):
        fit_kinematics(parked, Ur10eDescription())
    with pytest.raises(InputError, match="train-fraction"):
        fit_kinematics(log, Ur10eDescription(), train_fraction=0.95)

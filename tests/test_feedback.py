import numpy as np
import pinocchio as pin
import pytest
from twin_support import Q_START

from twin_cosim.controller.feedback import FeedbackLaw
from twin_cosim.controller.mpc import MpcSolution
from twin_cosim.controller.params import MpcParams
from twin_cosim.twin.model import dh_forward_kinematics


def fd_jacobian(q, h=1e-6):
    """Translational Jacobian of UR's DH closed form by central differences."""
    J = np.zeros((3, 6))
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        J[:, i] = (dh_forward_kinematics(q + dq)[:3, 3] - dh_forward_kinematics(q - dq)[:3, 3]) / (
            2 * h
        )
    return J


def fd_gravity(robot, q, h=1e-6):
    """g(q) as the gradient of the potential energy."""
    m, d = robot.model, robot.create_data()
    g = np.zeros(6)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        g[i] = (
            pin.computePotentialEnergy(m, d, q + dq) - pin.computePotentialEnergy(m, d, q - dq)
        ) / (2 * h)
    return g


def plan(q_star, v_star, u=None, n=20):
    xs = np.zeros((n + 1, 12))
    xs[:, :6] = q_star
    xs[:, 6:] = v_star
    us = np.zeros((n, 6)) if u is None else np.repeat(np.atleast_2d(u), n, axis=0)
    return MpcSolution(t0=0.0, dt=0.0025, xs=xs, us=us)


def test_joint_terms_by_hand(robot):
    law = FeedbackLaw(robot, MpcParams(Kp=3.0, Kd=2.0, Kp_c=(0, 0, 0), Kd_c=(0, 0, 0)), "hold")
    q_star = Q_START + np.array([0.01, 0, 0, 0, 0, -0.02])
    v_star = np.array([1.0, 0, 0, 0, 0.5, 0])
    u = np.array([10.0, 20.0, 5.0, 1.0, 0.5, 0.1])
    terms = law.evaluate(plan(q_star, v_star, u), 0.001, Q_START, np.zeros(6))
    np.testing.assert_allclose(terms.joint_p, [0.03, 0, 0, 0, 0, -0.06], atol=1e-15)
    np.testing.assert_allclose(terms.joint_d, [2.0, 0, 0, 0, 1.0, 0], atol=1e-15)
    np.testing.assert_array_equal(terms.u_ff, u)
    np.testing.assert_allclose(terms.task_p, 0, atol=1e-15)
    np.testing.assert_allclose(terms.u_tilde, u + np.array([2.03, 0, 0, 0, 1.0, -0.06]), atol=1e-14)


def test_task_terms_against_finite_differences(robot):
    Kp_c, Kd_c = np.array([7.0, 6.0, 90.0]), np.array([2.0, 1.5, 10.0])
    law = FeedbackLaw(robot, MpcParams(Kp=0.0, Kd=0.0, Kp_c=tuple(Kp_c), Kd_c=tuple(Kd_c)), "hold")
    q = Q_START + 0.05
    v = np.array([0.1, -0.2, 0.3, 0.0, 0.1, -0.1])
    q_star = Q_START
    v_star = np.array([0.2, 0.1, -0.1, 0.05, 0.0, 0.3])
    terms = law.evaluate(plan(q_star, v_star), 0.0, q, v)
    J, J_star = fd_jacobian(q), fd_jacobian(q_star)
    p = dh_forward_kinematics(q)[:3, 3]
    p_star = dh_forward_kinematics(q_star)[:3, 3]
    np.testing.assert_allclose(terms.p, p, atol=1e-12)
    np.testing.assert_allclose(terms.task_p, J.T @ (Kp_c * (p_star - p)), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(
        terms.task_d, J.T @ (Kd_c * (J_star @ v_star - J @ v)), rtol=1e-7, atol=1e-9
    )
    np.testing.assert_allclose(terms.joint_p, 0)


def test_gravity_is_subtracted_and_saturation_applies(robot):
    law = FeedbackLaw(robot, MpcParams(), "hold")
    u = np.array([400.0, -400.0, 100.0, 60.0, -60.0, 0.0])  # beyond 330/330/-/54/54
    terms = law.evaluate(plan(Q_START, np.zeros(6), u), 0.0, Q_START, np.zeros(6))
    np.testing.assert_allclose(terms.u_sat, [330, -330, 100, 54, -54, 0], atol=1e-12)
    assert terms.saturated
    np.testing.assert_allclose(terms.gravity, fd_gravity(robot, Q_START), atol=1e-6)
    np.testing.assert_allclose(terms.tau, terms.u_sat - terms.gravity, atol=0)
    # Shoulder lift and elbow carry the arm: tens of N m at this pose.
    assert 20 < abs(terms.gravity[1]) < 120


def test_plan_reading_hold_and_interpolate(robot):
    xs = np.arange(21 * 12, dtype=float).reshape(21, 12)
    us = np.arange(20 * 6, dtype=float).reshape(20, 6)
    sol = MpcSolution(t0=1.0, dt=0.0025, xs=xs, us=us)
    hold = FeedbackLaw(robot, MpcParams(), "hold")
    interp = FeedbackLaw(robot, MpcParams(), "interpolate")
    # 2 ms after the call: s = 0.8 nodes.
    u, x = hold.plan_point(sol, 1.002)
    np.testing.assert_array_equal(u, us[0])
    np.testing.assert_array_equal(x, xs[1])
    u, x = interp.plan_point(sol, 1.002)
    np.testing.assert_allclose(u, us[0] + 0.8 * (us[1] - us[0]), rtol=1e-12)
    np.testing.assert_allclose(x, xs[1] + 0.8 * (xs[2] - xs[1]), rtol=1e-12)
    u, x = hold.plan_point(sol, 1.0025)  # exactly on node 1
    np.testing.assert_array_equal(u, us[1])


def test_unknown_plan_mode(robot):
    with pytest.raises(ValueError, match="unknown plan mode"):
        FeedbackLaw(robot, MpcParams(), "spline")

"""The one implicit friction solver (twin.friction.implicit_velocity), its C copy in the
FMU, and the three plants on stiff friction."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from twin_cosim.twin.friction import FrictionParams, implicit_velocity
from twin_cosim.twin.plants.exudyn_plant import ExudynPlant
from twin_cosim.twin.plants.factory import friction_start_values
from twin_cosim.twin.plants.fmu_plant import FmuPlant
from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant

Q0 = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])
DT_NS = 2_000_000
# Stiff: a smoothed Coulomb slope b_c / eps = 5e4 N m s/rad, far beyond the explicit
# limit ~2 M_ii / h (~1e3 N m s/rad on the wrists at h = 1 ms).
STIFF = FrictionParams(viscous=(20.0,) * 6, coulomb=(50.0,) * 6, smoothing=1e-3, compensation=False)
# Large enough to break the joints loose half of the time, so they stick and slip.
AMP = np.array([80.0, 80.0, 70.0, 60.0, 60.0, 60.0])
FREQ = np.array([1.0, 1.3, 1.7, 2.1, 2.3, 2.9])


def command(k: int) -> np.ndarray:
    return AMP * np.sin(2 * np.pi * FREQ * k * DT_NS * 1e-9 + np.arange(6))


def mass_matrix(robot, q):
    m = pin.crba(robot.model, robot.create_data(), q)
    return np.triu(m) + np.triu(m, 1).T


def rest_torque(robot, q, v, tau):
    """r = tau - C(q, v) v: the command minus Coriolis, gravity compensated."""
    d = robot.create_data()
    return (
        tau
        + pin.computeGeneralizedGravity(robot.model, d, q)
        - pin.nonLinearEffects(robot.model, d, q, v)
    )


def residual(M, r, v, h, f, x):
    return M @ (x - v) - h * (r + f.torque(x))


# ---- the Python solver -----------------------------------------------------------------


@pytest.mark.parametrize("v0", [[0.0] * 6, [3.0, -3.0, 3.0, -6.0, 6.0, -6.0], [1e-4] * 6])
def test_implicit_velocity_solves_the_implicit_update_on_stiff_friction(robot, v0):
    v = np.array(v0)
    M = mass_matrix(robot, Q0)
    r = rest_torque(robot, Q0, v, command(3))
    x = implicit_velocity(M, r, v, 1e-3, STIFF)
    # Scale: h * (b_c + b_v |v|) ~ 0.2 N m s; the solution to rounding of that.
    assert np.max(np.abs(residual(M, r, v, 1e-3, STIFF, x))) < 1e-13
    # The solution is unique: from the friction's side too, v+ = v + h M^-1 (r + tau_f(v+)).
    np.testing.assert_allclose(
        x, v + 1e-3 * np.linalg.solve(M, r + STIFF.torque(x)), rtol=0, atol=1e-12
    )


def test_implicit_velocity_converges_where_plain_newton_does_not(robot):
    """wrist_3 spinning at 0.3 rad/s stops within one step (h b_c / M_66 ~ 0.5 rad/s):
    from the saturated tanh a full Newton step overshoots far past zero and plain Newton
    never recovers; the line search makes it converge (global convergence)."""
    v = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    M = mass_matrix(robot, Q0)
    r = np.zeros(6)
    x = implicit_velocity(M, r, v, 1e-3, STIFF)
    assert np.max(np.abs(residual(M, r, v, 1e-3, STIFF, x))) < 1e-13
    plain = v.copy()  # Newton without the line search, 50 steps
    for _ in range(50):
        G = residual(M, r, v, 1e-3, STIFF, plain)
        plain = plain + np.linalg.solve(M + 1e-3 * np.diag(STIFF.damping(plain)), -G)
    assert np.max(np.abs(residual(M, r, v, 1e-3, STIFF, plain))) > 1e-2  # plain Newton failed
    assert abs(x[5]) < STIFF.smoothing  # stuck: within the smoothing band


def test_one_iteration_is_the_linearised_update(robot):
    v = np.array([0.3, -0.2, 0.1, 0.5, -0.5, 0.4])
    M = mass_matrix(robot, Q0)
    r = rest_torque(robot, Q0, v, command(5))
    h = 1e-3
    lin = v + np.linalg.solve(M + h * np.diag(STIFF.damping(v)), h * (r + STIFF.torque(v)))
    np.testing.assert_allclose(implicit_velocity(M, r, v, h, STIFF, 1), lin, rtol=0, atol=1e-14)


def test_non_finite_input_gives_a_non_finite_velocity(robot):
    M = mass_matrix(robot, Q0)
    r = np.array([0.0, np.nan, 0.0, 0.0, 0.0, 0.0])
    assert not np.isfinite(implicit_velocity(M, r, np.zeros(6), 1e-3, STIFF)).all()


def test_over_compensation_is_clamped_to_no_friction():
    f = FrictionParams(viscous_scale=(1.5,) * 6, coulomb_scale=(2.0,) * 6)
    bv, bc = f.effective()
    assert np.all(bv == 0.0) and np.all(bc == 0.0)  # as the C FMU clamps


# ---- the C copy in the FMU against the Python function ----------------------------------


@pytest.mark.parametrize(
    "v0",
    [[0.0] * 6, [3.0, -3.0, 3.0, -6.0, 6.0, -6.0], [2e-4, -1e-4, 3e-4, 0.5, -2.0, 1e-3]],
)
def test_fmu_implicit_friction_equals_the_python_solver_after_one_step(robot, fmu_path, v0):
    """One 1 ms doStep with a 1 ms internal step is one implicit update: the C's v+ is
    implicit_velocity's on Pinocchio's M and r (the C dynamics equal Pinocchio's)."""
    h = 1e-3
    v = np.array(v0)
    tau = command(7)
    sv = {**friction_start_values(STIFF), "internal_step": h}
    fmu = FmuPlant(fmu_path, Q0, v0=v, optional_start_values=sv)
    fmu.setup(0)
    fmu.inputs["tau"][:] = tau
    fmu.step(0, 1_000_000)
    v_c, q_c = fmu.outputs["v"].copy(), fmu.outputs["q"].copy()
    fmu.teardown()
    v_py = implicit_velocity(mass_matrix(robot, Q0), rest_torque(robot, Q0, v, tau), v, h, STIFF)
    assert np.max(np.abs(v_c - v_py)) < 1e-12
    np.testing.assert_allclose(q_c, Q0 + h * v_py, rtol=0, atol=1e-14)
    assert np.max(np.abs(v_py - v)) > 1e-2  # friction and torque changed the velocity


# ---- the three plants on stiff friction ---------------------------------------------------


def run(plant, steps: int):
    plant.setup(0)
    qs, vs = [], []
    try:
        for k in range(steps):
            plant.inputs["tau"][:] = command(k)
            plant.step(k * DT_NS, DT_NS)
            qs.append(plant.outputs["q"].copy())
            vs.append(plant.outputs["v"].copy())
    finally:
        plant.teardown()
    return np.array(qs), np.array(vs)


@pytest.fixture(scope="module")
def pinocchio_stiff(robot):
    return run(PinocchioPlant(robot, Q0, friction=STIFF), 500)  # 1 s


def test_pinocchio_and_fmu_agree_on_stiff_friction_over_a_second(pinocchio_stiff, fmu_path):
    q_p, v_p = pinocchio_stiff
    q_f, v_f = run(FmuPlant(fmu_path, Q0, optional_start_values=friction_start_values(STIFF)), 500)
    assert np.isfinite(q_p).all() and np.isfinite(v_p).all()
    assert np.max(np.abs(q_p - q_f)) < 1e-12  # same solver, same dynamics: to rounding
    assert np.max(np.abs(v_p - v_f)) < 1e-12
    assert np.max(np.abs(q_p - Q0)) > 0.05  # the joints slipped
    stuck = np.abs(v_p) < 2 * STIFF.smoothing
    assert 0.05 < stuck.mean() < 0.95  # ...and stuck, part of the time


def test_exudyn_agrees_with_pinocchio_on_stiff_friction_over_a_second(robot, pinocchio_stiff):
    """Exudyn's explicit Euler with the implicit friction torque held over each internal step
    has the same velocity update as Pinocchio's semi-implicit Euler, its position update
    one step behind: q differs by about h (v(t) - v(0)), no more, over the whole second."""
    q_p, v_p = pinocchio_stiff
    q_e, v_e = run(ExudynPlant(robot, Q0, integrator="explicit-euler", friction=STIFF), 500)
    assert np.isfinite(q_e).all() and np.isfinite(v_e).all()
    h = 1e-3
    assert np.max(np.abs(q_e + h * v_e - q_p)) < 2e-4  # measured 9e-5
    assert np.max(np.abs(q_e - q_p)) > 1e-5  # the schemes do differ (the test can tell)
    assert np.max(np.abs(v_e - v_p)) < 2e-3  # measured 5e-4, |v| up to 0.9 rad/s
    q_r, _ = run(ExudynPlant(robot, Q0, integrator="rk4", friction=STIFF), 500)
    assert np.isfinite(q_r).all()
    assert np.max(np.abs(q_r - q_p)) < 2e-3  # measured 4.5e-4: O(h) friction split

"""ExudynPlant: the UR10e as an Exudyn kinematic tree, against Pinocchio."""

import math

import numpy as np
import pinocchio as pin
import pytest

from twin_cosim.twin.component import ComponentError
from twin_cosim.twin.friction import FrictionParams
from twin_cosim.twin.model import Ur10eDescription
from twin_cosim.twin.plants.exudyn_plant import ExudynPlant
from twin_cosim.twin.plants.pinocchio_plant import PinocchioPlant

Q0 = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])
DT_NS = 2_000_000  # 2 ms communication step
AMP = np.array([4.0, 4.0, 2.5, 0.8, 0.8, 0.3])  # N m: small next to g(q) (~100 N m)
FREQ = np.array([0.5, 0.7, 0.9, 1.1, 1.3, 1.7])  # Hz


@pytest.fixture(scope="module")
def robot():
    return Ur10eDescription().build()


def torque(k: int) -> np.ndarray:
    return AMP * np.sin(2 * np.pi * FREQ * k * DT_NS * 1e-9 + np.arange(6))


def full_crba(robot, q):
    m = pin.crba(robot.model, robot.create_data(), q)
    return np.triu(m) + np.triu(m, 1).T


@pytest.mark.parametrize("scheme", ["rk4", "explicit-euler"])
def test_trajectory_equals_pinocchio_with_the_same_scheme(robot, scheme):
    ex = ExudynPlant(robot, Q0, integrator=scheme)
    pp = PinocchioPlant(robot, Q0, integrator=scheme)
    ex.setup(0)
    pp.setup(0)
    dq = dtau = 0.0
    for k in range(1000):  # 2 s
        ex.inputs["tau"][:] = pp.inputs["tau"][:] = torque(k)
        ex.step(k * DT_NS, DT_NS)
        pp.step(k * DT_NS, DT_NS)
        dq = max(dq, np.max(np.abs(ex.outputs["q"] - pp.outputs["q"])))
        dtau = max(dtau, np.max(np.abs(ex.outputs["tau_applied"] - pp.outputs["tau_applied"])))
    moved = np.max(np.abs(pp.outputs["q"] - Q0))
    assert 0.05 < moved < 2.0  # the arm moved, and stayed in a sensible range
    assert dq < 1e-9
    assert dtau < 1e-9
    assert np.max(np.abs(ex.outputs["v"] - pp.outputs["v"])) < 1e-9


def test_internal_step_divides_the_communication_step(robot):
    ex = ExudynPlant(robot, Q0, internal_step=0.0005, integrator="explicit-euler")
    pp = PinocchioPlant(robot, Q0, internal_step=0.0005, integrator="explicit-euler")
    ex.setup(0)
    pp.setup(0)
    for k in range(100):
        ex.inputs["tau"][:] = pp.inputs["tau"][:] = 10 * torque(k)
        ex.step(k * DT_NS, DT_NS)
        pp.step(k * DT_NS, DT_NS)
    assert np.max(np.abs(pp.outputs["q"] - Q0)) > 1e-3
    np.testing.assert_allclose(ex.outputs["q"], pp.outputs["q"], rtol=0, atol=1e-12)
    # One Exudyn step of 1 ms instead of two of 0.5 ms would differ visibly.
    coarse = PinocchioPlant(robot, Q0, internal_step=0.001, integrator="explicit-euler")
    coarse.setup(0)
    for k in range(100):
        coarse.inputs["tau"][:] = 10 * torque(k)
        coarse.step(k * DT_NS, DT_NS)
    assert np.max(np.abs(coarse.outputs["q"] - ex.outputs["q"])) > 1e-6


def test_tool_pose_from_exudyn_sensor_equals_pinocchio(robot):
    ex = ExudynPlant(robot, Q0)
    rng = np.random.default_rng(3)
    for q in rng.uniform(robot.q_min, robot.q_max, size=(20, 6)):
        pose = ex.tool_pose(q)
        ref = robot.tool_pose(q)
        np.testing.assert_allclose(pose[:3, 3], ref.translation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(pose[:3, :3], ref.rotation, rtol=0, atol=1e-12)


def test_mass_matrix_equals_crba(robot):
    ex = ExudynPlant(robot, Q0)
    rng = np.random.default_rng(5)
    for q in rng.uniform(robot.q_min, robot.q_max, size=(20, 6)):
        np.testing.assert_allclose(ex.mass_matrix(q), full_crba(robot, q), rtol=0, atol=1e-9)


def test_armature_is_in_the_exudyn_mass_matrix():
    r0 = Ur10eDescription(armature=(0.0,) * 6).build()
    r1 = Ur10eDescription(armature=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6)).build()
    m0 = ExudynPlant(r0, Q0).mass_matrix(Q0)
    m1 = ExudynPlant(r1, Q0).mass_matrix(Q0)
    np.testing.assert_allclose(m1 - m0, np.diag([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), atol=1e-12)
    np.testing.assert_allclose(m0, full_crba(r0, Q0), rtol=0, atol=1e-9)


def test_gravity_from_exudyn_equals_pinocchio(robot):
    ex = ExudynPlant(robot, Q0)
    data = robot.create_data()
    rng = np.random.default_rng(11)
    for q in rng.uniform(robot.q_min, robot.q_max, size=(20, 6)):
        ref = pin.computeGeneralizedGravity(robot.model, data, q)
        np.testing.assert_allclose(ex.gravity(q), ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("scheme", ["rk4", "explicit-euler"])
def test_gravity_compensation_holds_the_arm_still(robot, scheme):
    ex = ExudynPlant(robot, Q0, integrator=scheme)
    ex.setup(0)
    g = pin.computeGeneralizedGravity(robot.model, robot.create_data(), Q0)
    assert np.max(np.abs(g)) > 10.0  # a pose that gravity loads
    for k in range(500):  # 1 s, zero command
        ex.step(k * DT_NS, DT_NS)
    assert np.max(np.abs(ex.outputs["q"] - Q0)) < 1e-9
    assert np.max(np.abs(ex.outputs["v"])) < 1e-9
    np.testing.assert_allclose(ex.outputs["tau_applied"], g, rtol=0, atol=1e-9)


@pytest.mark.parametrize("friction", [None, FrictionParams()])
def test_nan_torque_is_reported_as_a_non_finite_state_not_raised(robot, friction):
    """The plant reports what it computed; the run's DivergenceMonitor judges it."""
    ex = ExudynPlant(robot, Q0, friction=friction)
    ex.setup(0)
    ex.step(0, DT_NS)
    assert np.isfinite(ex.outputs["q"]).all()
    ex.inputs["tau"][:] = [0.0, math.nan, 0.0, 0.0, 0.0, 0.0]
    ex.step(DT_NS, DT_NS)  # no exception
    assert not np.isfinite(ex.outputs["q"] @ ex.outputs["q"] + ex.outputs["v"] @ ex.outputs["v"])


def test_exudyn_failure_still_raises_a_component_error_naming_plant_and_time(robot):
    ex = ExudynPlant(robot, Q0)
    ex.setup(0)

    def fail(*_):
        raise RuntimeError("Exudyn SolveSteps reported failure")

    ex._advance = fail  # what a failing Exudyn solve does
    with pytest.raises(ComponentError) as err:
        ex.step(DT_NS, DT_NS)
    assert err.value.t_ns == 2 * DT_NS
    assert "exudyn" in str(err.value) and "t = 0.002000 s" in str(err.value)


def test_semi_implicit_euler_is_refused(robot):
    with pytest.raises(ValueError, match="semi-implicit"):
        ExudynPlant(robot, Q0, integrator="semi-implicit-euler")


def test_setup_restarts_from_q0_v0(robot):
    v0 = np.array([0.1, -0.1, 0.2, 0.0, 0.3, -0.2])
    ex = ExudynPlant(robot, Q0, v0=v0)
    ex.setup(0)
    first = []
    for k in range(5):
        ex.step(k * DT_NS, DT_NS)
        first.append(ex.outputs["q"].copy())
    ex.setup(0)
    np.testing.assert_array_equal(ex.outputs["q"], Q0)
    np.testing.assert_array_equal(ex.outputs["v"], v0)
    for k in range(5):
        ex.step(k * DT_NS, DT_NS)
        np.testing.assert_array_equal(ex.outputs["q"], first[k])


def test_outputs_are_updated_in_place(robot):
    ex = ExudynPlant(robot, Q0)
    q, v, ta = ex.outputs["q"], ex.outputs["v"], ex.outputs["tau_applied"]
    tau = np.zeros(6)
    ex.inputs["tau"] = tau  # what Execution.connect does
    ex.setup(0)
    tau[:] = [5.0, 0, 0, 0, 0, 0]
    ex.step(0, DT_NS)
    assert ex.outputs["q"] is q and ex.outputs["v"] is v and ex.outputs["tau_applied"] is ta
    assert v[0] > 0.0
    assert ta[0] == pytest.approx(5.0 + ex.gravity(Q0)[0], abs=1e-12)


def _pinocchio_with_implicit_viscous_friction(robot, bv, scheme, n_steps, v0):
    """Reference: per internal step h, the implicit-Euler friction torque
    tau_f = -B v*, (M + h B) v* = M v + h (tau - c(q, v)), then PinocchioPlant's step of h
    with tau + tau_f."""
    pp = PinocchioPlant(robot, Q0, v0=v0, internal_step=0.001, integrator=scheme)
    pp.setup(0)
    data = robot.create_data()
    h_ns, h = 1_000_000, 1e-3
    q, v = pp.outputs["q"], pp.outputs["v"]
    for k in range(n_steps):
        tau = torque(k)
        for j in range(2):
            c = pin.rnea(robot.model, data, q, v, np.zeros(6))
            c -= pin.computeGeneralizedGravity(robot.model, data, q)
            m = full_crba(robot, q)
            v_star = np.linalg.solve(m + h * np.diag(bv), m @ v + h * (tau - c))
            pp.inputs["tau"][:] = tau - bv * v_star
            pp.step(k * DT_NS + j * h_ns, h_ns)
    return q.copy(), v.copy()


@pytest.mark.parametrize("scheme", ["rk4", "explicit-euler"])
def test_viscous_friction_is_the_implicit_split_step(robot, scheme):
    bv = np.array([20.0, 15.0, 10.0, 5.0, 5.0, 5.0])
    fp = FrictionParams(viscous=tuple(bv), coulomb=(0.0,) * 6, compensation=False)
    v0 = np.array([0.5, -0.5, 0.5, 1.0, -1.0, 1.0])
    ex = ExudynPlant(robot, Q0, v0=v0, integrator=scheme, friction=fp)
    ex.setup(0)
    for k in range(250):  # 0.5 s
        ex.inputs["tau"][:] = torque(k)
        ex.step(k * DT_NS, DT_NS)
    q_ref, v_ref = _pinocchio_with_implicit_viscous_friction(robot, bv, scheme, 250, v0)
    np.testing.assert_allclose(ex.outputs["q"], q_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ex.outputs["v"], v_ref, rtol=0, atol=1e-9)
    # Friction did something: without it the arm ends elsewhere.
    free = PinocchioPlant(robot, Q0, v0=v0, integrator=scheme)
    free.setup(0)
    for k in range(250):
        free.inputs["tau"][:] = torque(k)
        free.step(k * DT_NS, DT_NS)
    assert np.max(np.abs(free.outputs["q"] - q_ref)) > 1e-2


def test_stiff_coulomb_friction_stays_finite_and_stops_the_arm(robot):
    # Uncompensated, with a Coulomb slope b_c / v_eps of 1e4 N m s/rad: far beyond the
    # explicit limit ~2 M_ii / h (~200 N m s/rad here); the implicit split is stable.
    fp = FrictionParams(viscous=(20.0,) * 6, compensation=False)
    v0 = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
    ex = ExudynPlant(robot, Q0, v0=v0, integrator="rk4", friction=fp)
    ex.setup(0)

    def kinetic(q, v):
        return 0.5 * v @ full_crba(robot, q) @ v

    e_prev = kinetic(Q0, v0)
    for k in range(500):  # 1 s, zero command
        ex.step(k * DT_NS, DT_NS)
        e = kinetic(ex.outputs["q"], ex.outputs["v"])
        assert math.isfinite(e)
        assert e <= e_prev * (1 + 1e-9) + 1e-15  # friction only removes energy
        e_prev = e
    assert np.max(np.abs(ex.outputs["v"])) < 1e-6  # stuck
    assert np.max(np.abs(ex.outputs["q"] - Q0)) > 1e-2  # after sliding


def test_coulomb_holds_against_a_torque_below_breakaway(robot):
    fp = FrictionParams(compensation=False)  # b_c = 10, 10, 6, 2, 2, 2 N m
    ex = ExudynPlant(robot, Q0, friction=fp)
    ex.setup(0)
    ex.inputs["tau"][:] = 0.5 * np.array(fp.coulomb)
    for k in range(250):
        ex.step(k * DT_NS, DT_NS)
    # Sticks within the smoothing: |v| ~ v_eps * atanh(0.5), no drift beyond that.
    assert np.max(np.abs(ex.outputs["v"])) < 2 * fp.smoothing
    assert np.max(np.abs(ex.outputs["q"] - Q0)) < 0.5 * 2 * fp.smoothing

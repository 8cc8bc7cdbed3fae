import numpy as np
import pinocchio as pin
import pytest

from twin_cosim.twin import ur10e_params as ur
from twin_cosim.twin.model import Ur10eDescription, dh_forward_kinematics


def test_forward_kinematics_equals_ur_dh_closed_form(robot):
    rng = np.random.default_rng(7)
    for q in rng.uniform(robot.q_min, robot.q_max, size=(25, 6)):
        np.testing.assert_allclose(
            robot.tool_pose(q).homogeneous, dh_forward_kinematics(q), rtol=0, atol=1e-12
        )


def test_dh_closed_form_at_zero_is_ur_published_geometry():
    # All joints at zero: tool0 at x = a2 + a3, y = -(d4 + d6), z = d1 - d5 (UR's DH).
    t = dh_forward_kinematics(np.zeros(6))
    np.testing.assert_allclose(
        t[:3, 3], [-0.6127 - 0.57155, -(0.17415 + 0.11655), 0.1807 - 0.11985]
    )


def test_link_masses_and_centres_are_the_published_ones(robot):
    m = robot.model
    for i in range(6):
        y = m.inertias[i + 1]
        assert y.mass == pytest.approx(ur.MASSES[i], abs=1e-15)
        # Centre in DH frame i = (joint placement of DH row i)^-1 * lever in link frame.
        dh = pin.SE3(pin.utils.rotate("x", ur.DH_ALPHA[i]), np.array([ur.DH_A[i], 0, ur.DH_D[i]]))
        np.testing.assert_allclose(dh.actInv(y.lever), ur.COM_DH[i], atol=1e-15)
    assert sum(y.mass for y in m.inertias) == pytest.approx(29.104, abs=1e-12)
    assert ur.MASSES == (7.369, 13.051, 3.989, 2.1, 1.98, 0.615)


def test_limits_are_published_ones(robot):
    np.testing.assert_allclose(robot.tau_max, [330, 330, 150, 54, 54, 54])
    np.testing.assert_allclose(np.degrees(robot.v_max), [120, 120, 180, 180, 180, 180])
    np.testing.assert_allclose(robot.q_max, [2 * np.pi] * 2 + [np.pi] + [2 * np.pi] * 3)


def _mass_matrix(model, q):
    M = pin.crba(model, model.createData(), q)
    return np.triu(M) + np.triu(M, 1).T


def test_mass_matrix_is_symmetric_positive_definite(robot):
    bare = Ur10eDescription(armature=(0.0,) * 6).build()
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, size=(20, 6)):
        M = _mass_matrix(robot.model, q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.1 - 1e-12  # armature bounds it from below
        assert np.linalg.eigvalsh(_mass_matrix(bare.model, q)).min() > 0.0
        # Armature adds 0.1 kg m^2 to the diagonal and nothing elsewhere.
        np.testing.assert_allclose(M - _mass_matrix(bare.model, q), 0.1 * np.eye(6), atol=1e-14)


def test_aba_inverts_the_dynamics(robot):
    d = robot.create_data()
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, v, tau = rng.uniform(-3, 3, 6), rng.uniform(-2, 2, 6), rng.uniform(-50, 50, 6)
        a = pin.aba(robot.model, d, q, v, tau)
        M = pin.crba(robot.model, d, q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.nonLinearEffects(robot.model, d, q, v)
        np.testing.assert_allclose(M @ a + nle, tau, rtol=0, atol=1e-9)


def test_payload_adds_mass_at_tool0():
    base = Ur10eDescription().build()
    loaded = Ur10eDescription(payload_mass=5.0, payload_com=(0.0, 0.0, 0.1)).build()
    q = np.array([0.0, -np.pi / 2, 0.0, 0.0, 0.0, 0.0])
    g0 = pin.computeGeneralizedGravity(base.model, base.create_data(), q)
    g1 = pin.computeGeneralizedGravity(loaded.model, loaded.create_data(), q)
    # The extra shoulder-lift torque is the payload's weight times its horizontal arm.
    pose = base.tool_pose(q)
    com = pose.act(np.array([0.0, 0.0, 0.1]))
    arm = abs(com[0])  # shoulder_lift's axis is the base y axis at q1 = 0
    assert abs(g1[1] - g0[1]) == pytest.approx(5.0 * 9.81 * arm, rel=1e-12)
    assert sum(y.mass for y in loaded.model.inertias) == pytest.approx(29.104 + 5.0)


def test_urdf_is_self_contained_text():
    text = Ur10eDescription().urdf()
    assert text.count("<joint ") == 7 and 'name="tool0"' in text
    model = pin.buildModelFromXML(text)
    assert [n for n in model.names[1:]] == list(ur.JOINT_NAMES)


def test_bad_description_is_refused():
    with pytest.raises(ValueError, match="payload mass"):
        Ur10eDescription(payload_mass=-1.0)
    with pytest.raises(ValueError, match="armature"):
        Ur10eDescription(armature=(0.1,) * 5)

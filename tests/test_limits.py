"""The one judgement of the joint limits (divergence monitor, deploy's watchdogs, serve's
protective stops), and the one way joints are named in what they say."""

import numpy as np

from twin_cosim.twin.limits import JointLimits, joint_label


def test_each_bound_is_judged_once_with_its_margins(robot):
    limits = JointLimits.of(robot)
    q = np.zeros(6)
    assert limits.position_violation(q) is None
    q[2] = np.pi  # the elbow exactly at its bound: inside, unless the bound itself counts
    assert limits.position_violation(q) is None
    assert limits.position_violation(q, at_limit=True) == 2
    assert limits.scaled(position_margin=0.1).position_violation(q) == 2
    assert limits.scaled(position_margin=-0.1).position_violation(q, at_limit=True) is None
    v = np.array([0.0, 2.0, 0.0, 0.0, -2.9, 0.0])  # 95% of shoulder_lift's, 92% of wrist_2's
    assert limits.velocity_violation(v) is None
    assert limits.scaled(velocity_fraction=0.9).velocity_violation(v) == 1  # the larger share
    tau = np.array([0.0, 0.0, 0.0, 0.0, 54.5, 0.0])
    assert limits.torque_violation(tau) == 4


def test_a_non_finite_value_is_never_within_its_limits(robot):
    limits = JointLimits.of(robot)
    bad = np.array([0.0, 0.0, np.nan, 0.0, 0.0, 0.0])
    assert limits.position_violation(bad) == 2
    assert limits.velocity_violation(bad) == 2
    assert limits.torque_violation(np.array([0.0, np.inf, 0, 0, 0, 0])) == 1


def test_joints_are_named_as_universal_robots_names_them():
    assert [joint_label(j) for j in (0, 4)] == ["joint shoulder_pan", "joint wrist_2"]

import math

import numpy as np
import pytest

from twin_cosim.controller.trajectories import DEFAULT_CENTER, log_so3, make_trajectory


def test_hexagon_vertices_side_and_perimeter():
    t = make_trajectory("hexagon", size=0.1, duration=30.0)
    v = t.vertices
    assert len(v) == 7
    np.testing.assert_allclose(v[0], v[-1])
    sides = np.linalg.norm(np.diff(v, axis=0), axis=1)
    np.testing.assert_allclose(sides, 0.1, atol=1e-15)
    assert t.closed_length == pytest.approx(0.6, abs=1e-15)
    # Every vertex is a circumradius (= side for a hexagon) from the centre, in the plane.
    np.testing.assert_allclose(np.linalg.norm(v - np.array(DEFAULT_CENTER), axis=1), 0.1)
    np.testing.assert_allclose(v[:, 2], DEFAULT_CENTER[2])


def test_square_and_circle_geometry():
    sq = make_trajectory("square", size=0.2, center=(0.5, 0.0, 0.3), plane="yz")
    assert sq.closed_length == pytest.approx(0.8)
    np.testing.assert_allclose(sq.vertices[:, 0], 0.5)  # yz plane: x constant
    c = make_trajectory("circle", size=0.05, center=(0.5, 0.0, 0.3))
    p, _ = c.sample(np.linspace(0, c.duration, 101))
    np.testing.assert_allclose(np.linalg.norm(p - [0.5, 0.0, 0.3], axis=1), 0.05, atol=1e-15)
    assert c.closed_length == pytest.approx(2 * math.pi * 0.05)


def test_phi_maps_time_to_vertices_and_holds_after_the_end():
    t = make_trajectory("hexagon", duration=30.0)
    times = np.arange(7) * 5.0  # each side takes duration / 6
    p, _ = t.sample(times)
    np.testing.assert_allclose(p, t.vertices, atol=1e-15)
    p_end, _ = t.sample(np.array([30.0, 31.0, 100.0]))
    np.testing.assert_allclose(p_end, np.repeat(t.vertices[:1], 3, axis=0), atol=1e-15)
    p0, _ = t.sample(np.array([-1.0, 0.0]))
    np.testing.assert_allclose(p0[0], p0[1])  # no step at t = 0


def test_path_is_continuous_with_constant_speed():
    t = make_trajectory("hexagon", size=0.1, duration=30.0)
    ts = np.linspace(0, 30, 30001)
    p, _ = t.sample(ts)
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    # speed = perimeter / duration = 2 cm/s, so 1 ms moves 20 um everywhere (corners less).
    assert steps.max() == pytest.approx(0.6 / 30 * 1e-3, rel=1e-9)
    assert steps.sum() == pytest.approx(0.6, rel=1e-6)


def test_orientation_is_slerped_between_vertex_orientations():
    t = make_trajectory("hexagon", duration=6.0, tilt_deg=10.0)
    r0, r1 = t.rotations[0], t.rotations[1]
    angle = np.linalg.norm(log_so3(r0.T @ r1))
    assert math.degrees(angle) == pytest.approx(10.0, abs=1e-12)
    _, r = t.sample(np.array([0.0, 0.25, 0.5, 1.0]))  # first side spans [0, 1] s
    np.testing.assert_allclose(r[0], r0, atol=1e-15)
    np.testing.assert_allclose(r[3], r1, atol=1e-14)
    for k, frac in ((1, 0.25), (2, 0.5)):
        # The interpolated orientation is frac of the way, about the same axis.
        w = log_so3(r0.T @ r[k])
        assert np.linalg.norm(w) == pytest.approx(frac * angle, abs=1e-12)
        np.testing.assert_allclose(np.linalg.det(r[k]), 1.0, atol=1e-14)
        np.testing.assert_allclose(r[k].T @ r[k], np.eye(3), atol=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kind": "star"}, "unknown trajectory 'star'"),
        ({"size": 0.0}, "size must be > 0"),
        ({"duration": -1.0}, "duration must be > 0"),
        ({"plane": "ab"}, "unknown plane"),
        ({"center": (0.0, 0.0)}, "centre must be 3"),
    ],
)
def test_bad_trajectory_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_trajectory(**kwargs)

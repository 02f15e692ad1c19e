"""Rotations, quaternions (x, y, z, w) and poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.geometry import (
    axis_angle_to_matrix,
    cross,
    frame_from_points,
    make_pose,
    matrix_to_pose,
    matrix_to_quat,
    points_frame_angle,
    pose_to_matrix,
    quat_normalize,
    quat_to_matrix,
    rotation_angle,
)
from shared.grasp import virtual_link_points


def random_rotations(rng, n=20):
    for _ in range(n):
        yield axis_angle_to_matrix(rng.normal(size=3), rng.uniform(-math.pi, math.pi))


def test_quaternion_and_matrix_round_trip(rng):
    for r in random_rotations(rng):
        q = matrix_to_quat(r)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        assert np.allclose(quat_to_matrix(q), r, atol=1e-12)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_our_x_y_z_w_quaternions_are_pinocchios_hamilton_quaternions(rng):
    import pinocchio as pin

    a, b = list(random_rotations(rng, 2))
    qa, qb = pin.Quaternion(matrix_to_quat(a)), pin.Quaternion(matrix_to_quat(b))
    assert np.allclose(qa.matrix(), a, atol=1e-12)
    assert np.allclose(quat_to_matrix((qa * qb).coeffs()), a @ b, atol=1e-12)


def test_rotation_angle_is_the_axis_angle_magnitude():
    for angle in (0.0, 0.3, 1.5, math.pi - 1e-9):
        assert rotation_angle(axis_angle_to_matrix([1, 2, 3], angle)) == \
            pytest.approx(angle, abs=1e-6)
    assert rotation_angle(axis_angle_to_matrix([0, 0, 1], -0.4)) == pytest.approx(0.4)


def test_pose_round_trip_and_quaternion_convention():
    # A quarter turn about z: (x, y, z, w) = (0, 0, sin 45, cos 45).
    pose = np.array([0.1, -0.2, 0.3, 0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    t = pose_to_matrix(pose)
    assert np.allclose(t[:3, :3] @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(matrix_to_pose(t), pose)


def test_a_zero_quaternion_is_refused():
    with pytest.raises(ValueError, match="no direction"):
        quat_normalize([0.0, 0.0, 0.0, 0.0])


def test_fast_cross_products_match_numpy(rng):
    a, b = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    assert np.allclose(cross(a, b), np.cross(a, b))
    assert np.allclose(cross(a[0], b[0]), np.cross(a[0], b[0]))


def test_the_frame_of_three_vmc_points_is_the_tcp_frame_they_ride_on(rng):
    for r in random_rotations(rng, 5):
        tcp = make_pose(rng.normal(size=3), r)
        origin, rot = frame_from_points(*virtual_link_points(tcp, 0.45, 0.45))
        assert np.allclose(origin, tcp[:3, 3]) and np.allclose(rot, r)


def test_the_angle_between_two_point_triples_is_the_turn_between_their_tcps(rng):
    tcp = make_pose(rng.normal(size=3), axis_angle_to_matrix(rng.normal(size=3), 1.0))
    turned = tcp @ make_pose(rng.normal(size=3) * 0.1, axis_angle_to_matrix([1, 2, 0], 0.3))
    a, b = (virtual_link_points(t, 0.45, 0.45) for t in (tcp, turned))
    assert points_frame_angle(a, b) == pytest.approx(0.3)


def test_the_compiled_twins_give_the_python_conversions_numbers_to_the_last_bit(rng):
    # The bridge's low-pass runs on the twins; the bench's trials stay the same only if
    # they agree with the Python conversions bit for bit, in every branch.
    from shared.geometry import quat_to_matrix
    from shared.kernels import quat_into_rotation, rotation_into_quat

    branches = set()
    for i in range(4000):
        q = rng.normal(size=4)
        q[i % 4] *= 20.0  # each component dominant in turn: each of the four branches
        r = quat_to_matrix(q)
        twin = np.empty((3, 3))
        quat_into_rotation(*q.tolist(), twin)
        assert np.array_equal(twin, r)
        quat = np.empty(4)
        rotation_into_quat(r, quat)
        assert np.array_equal(quat, matrix_to_quat(r))
        tr = np.trace(r)
        branches.add(0 if tr > 0 else 1 + int(np.argmax(np.diag(r))))
    assert branches == {0, 1, 2, 3}

"""Headset frames and wire protocol: conversions round-trip, calibration places a known
palm at the right robot pose, and bad datagrams are refused with a reason."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from shared import headset as hs
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_quat, quat_to_matrix

# Unity (x right, y up, z forward) -> robot (x forward, y left, z up).
C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def random_quat(rng):
    return matrix_to_quat(axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, math.pi)))


def test_vector_conversions_round_trip_and_map_the_axes(rng):
    assert np.allclose(hs.unity_to_robot_vector([0, 0, 1]), [1, 0, 0])  # forward
    assert np.allclose(hs.unity_to_robot_vector([1, 0, 0]), [0, -1, 0])  # right
    assert np.allclose(hs.unity_to_robot_vector([0, 1, 0]), [0, 0, 1])  # up
    for v in rng.normal(size=(10, 3)):
        assert np.allclose(hs.robot_to_unity_vector(hs.unity_to_robot_vector(v)), v)
        assert np.allclose(hs.unity_to_robot_vector(v), C @ v)


def test_quaternion_conversion_is_the_same_rotation_seen_in_robot_axes(rng):
    for _ in range(10):
        q_u = random_quat(rng)
        r_unity = quat_to_matrix(q_u)  # acts on Unity coordinates
        r_robot = quat_to_matrix(hs.unity_to_robot_quat(q_u))
        assert np.allclose(r_robot, C @ r_unity @ C.T, atol=1e-12)
        assert np.allclose(hs.robot_to_unity_quat(hs.unity_to_robot_quat(q_u)), q_u)


def test_calibration_with_a_known_anchor_puts_a_known_palm_at_its_robot_pose(rng):
    # The anchor sits on the robot origin: 1.2 m in front of the headset's origin, 0.8 m
    # below it, turned 90 degrees about the vertical.
    anchor_robot_axes = make_pose(np.array([1.2, 0.3, -0.8]),
                                  axis_angle_to_matrix([0, 0, 1], math.pi / 2))
    anchor_unity = hs.matrix_to_unity_pose(anchor_robot_axes)
    palm_robot = make_pose(np.array([0.55, -0.1, 0.35]),
                           axis_angle_to_matrix([1, 1, 0], 0.7))
    palm_unity = hs.robot_to_headset(anchor_unity, palm_robot)
    assert np.allclose(hs.relative_to_anchor(anchor_unity, palm_unity), palm_robot)


def hand_frame(**changes) -> hs.HandFrame:
    joints = np.zeros((hs.N_JOINTS, 7))
    joints[:, 6] = 1.0
    fields = dict(seq=3, t=12.5, hand="right", tracked=True,
                  anchor=np.array([0, 0, 1, 0, 0, 0, 1.0]), joints=joints,
                  radii=np.full(hs.N_JOINTS, 0.01), valid=np.ones(hs.N_JOINTS, bool))
    fields.update(changes)
    return hs.HandFrame(**fields)


def test_hand_frames_round_trip():
    back = hs.decode_hand(hs.encode_hand(hand_frame()))
    assert back.seq == 3 and back.hand == "right" and back.tracked
    assert back.joints.shape == (26, 7) and np.allclose(back.joints[:, 6], 1.0)


def body() -> dict:
    return msgpack.unpackb(hs.encode_hand(hand_frame()))


@pytest.mark.parametrize("mutate, reason", [
    (lambda b: b.update(v=2), "protocol version 2"),
    (lambda b: b.update(type="pose"), "message type 'pose'"),
    (lambda b: b.update(joints=b["joints"][:-4]), "joints: expected 728 bytes"),
    (lambda b: b.update(joints=np.full(182, np.nan, "<f4").tobytes()), "non-finite"),
    (lambda b: b.update(radii=b"\x00" * 8), "radii: expected 104 bytes"),
    (lambda b: b.update(anchor=[0, 0, 0, 0, 0, 0, 0]), "anchor: quaternion norm"),
    (lambda b: b.update(anchor=[0, 0, float("nan"), 0, 0, 0, 1]), "anchor: expected 7 finite"),
    (lambda b: b.update(hand="both"), "hand: 'both'"),
    (lambda b: b.update(seq=-4), "seq"),
    (lambda b: b.update(t=float("inf")), "t: expected a finite number"),
    (lambda b: b.pop("valid"), "missing field valid"),
    (lambda b: b.update(colour="blue"), "unknown field colour"),
])
def test_bad_hand_frames_are_refused_with_a_reason(mutate, reason):
    b = body()
    mutate(b)
    with pytest.raises(hs.HeadsetError, match=reason):
        hs.decode_hand(msgpack.packb(b, use_bin_type=True))


def test_a_tracked_joint_that_is_no_pose_or_out_of_range_is_refused_by_its_index():
    """Each tracked joint's quaternion has unit norm and each lies within the headset's
    range; the first joint that does not is named. An untracked joint is not judged."""
    joints = hand_frame().joints.copy()
    joints[4, 3:] = [0.0, 0.0, 0.0, 1.2]
    joints[9, :3] = [0.0, 0.0, hs.MAX_RANGE_M + 1.0]
    with pytest.raises(hs.HeadsetError, match="joint 4 has quaternion norm 1.2"):
        hs.decode_hand(hs.encode_hand(hand_frame(joints=joints)))
    joints[4, 3:] = [0.0, 0.0, 0.0, 1.0]
    with pytest.raises(hs.HeadsetError, match="joint 9 is .* m from the headset's origin"):
        hs.decode_hand(hs.encode_hand(hand_frame(joints=joints)))
    valid = np.ones(hs.N_JOINTS, bool)
    valid[9] = False
    joints[2, 3:] = 0.0  # untracked joints may carry anything finite
    valid[2] = False
    back = hs.decode_hand(hs.encode_hand(hand_frame(joints=joints, valid=valid)))
    assert not back.valid[9] and not back.valid[2]


@pytest.mark.parametrize("data, reason", [
    (b"", "not msgpack"),
    (hs.encode_hand(hand_frame())[:100], "not msgpack"),
    (b"\x00" * (hs.MAX_DATAGRAM + 1), "exceeds"),
])
def test_truncated_and_oversized_datagrams_are_refused(data, reason):
    with pytest.raises(hs.HeadsetError, match=reason):
        hs.decode_hand(data)


def test_previews_round_trip():
    frame = hs.PreviewFrame(seq=1, t=2.0, grasp_pose=np.array([1, 2, 3, 0, 0, 0, 1.0]),
                            heading_pose=np.array([1, 2, 3.1, 0, 0, 0, 1.0]), alpha=0.05,
                            tracking=True)
    back = hs.decode_preview(hs.encode_preview(frame))
    assert back.alpha == 0.05 and np.allclose(back.heading_pose, frame.heading_pose)


def test_a_whole_skeleton_relative_to_the_anchor_at_once_matches_joint_by_joint():
    from shared.geometry import matrix_to_pose, quat_normalize

    rng = np.random.default_rng(3)
    anchor = np.concatenate([rng.normal(size=3), quat_normalize(rng.normal(size=4))])
    joints = np.array([np.concatenate([rng.normal(size=3), quat_normalize(rng.normal(size=4))])
                       for _ in range(hs.N_JOINTS)])
    batched = hs.relative_poses_to_anchor(anchor, joints)
    one_by_one = np.array([matrix_to_pose(hs.relative_to_anchor(anchor, j)) for j in joints])
    assert np.allclose(batched, one_by_one, atol=1e-9)
    assert (batched[:, 6] >= 0).all()


def _skeleton_by_arrays(anchor, joints):
    """relative_poses_to_anchor as numpy array expressions (before it was compiled)."""
    from shared.geometry import quat_to_matrix

    def unit(q):
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    origin = hs.unity_to_robot_vector(anchor[:3])
    rotation = quat_to_matrix(hs.unity_to_robot_quat(anchor[3:]))
    ax, ay, az, aw = (unit(hs.unity_to_robot_quat(anchor[None, 3:]))
                      * np.array([-1.0, -1.0, -1.0, 1.0])).T
    bx, by, bz, bw = unit(hs.unity_to_robot_quat(joints[:, 3:])).T
    q = np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                  aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz],
                 axis=1)
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return np.concatenate([(hs.unity_to_robot_vector(joints[:, :3]) - origin) @ rotation, q],
                          axis=1)


def test_the_compiled_skeleton_gives_the_array_expressions_numbers_to_the_last_bit():
    # The bench's trials stay the same to the tick only if the bridge's numbers do.
    rng = np.random.default_rng(4)
    for _ in range(200):
        anchor = np.concatenate([rng.normal(size=3), (lambda q: q / np.linalg.norm(q))(
            rng.normal(size=4))])
        joints = np.concatenate([rng.normal(size=(hs.N_JOINTS, 3)),
                                 rng.normal(size=(hs.N_JOINTS, 4))], axis=1)
        joints = joints.astype(np.float32).astype(float)  # as decoded from the wire
        assert np.array_equal(hs.relative_poses_to_anchor(anchor, joints),
                              _skeleton_by_arrays(anchor, joints))


def test_an_untracked_joint_of_zeros_gives_nan_not_an_error():
    joints = np.zeros((hs.N_JOINTS, 7))
    joints[1:, 6] = 1.0  # the palm's quaternion is zero: no direction
    out = hs.relative_poses_to_anchor(np.array([0, 0, 0, 0, 0, 0, 1.0]), joints)
    assert np.isnan(out[0, 3:]).all() and np.isfinite(out[1:]).all()

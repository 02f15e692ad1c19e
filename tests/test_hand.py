"""One hand representation: every client's frame in the robot base frame, converted once
where it enters the bridge, the same hand whichever way it came."""

from __future__ import annotations

import numpy as np

from services.headset_bridge import hts
from services.headset_bridge.hand import hand_from_unity
from services.headset_bridge.webxr import (
    PageHand,
    page_hand_to_frame,
    robot_axes_to_webxr,
    to_headset_hand,
)
from shared import headset as hs
from shared.geometry import (
    axis_angle_to_matrix,
    make_pose,
    matrices_to_quats,
    matrix_to_quat,
    quat_to_matrix,
)
from shared.hand_model import open_hand_offsets

ANCHOR = make_pose(np.array([0.9, 0.4, -1.1]), axis_angle_to_matrix([0.1, 0.0, 1.0], 2.0))
PALM = make_pose(np.array([0.5, 0.05, 0.3]), axis_angle_to_matrix([0.2, 1.0, 0.1], 2.9))
RNG = np.random.default_rng(5)


def rotations(n: int) -> np.ndarray:
    return np.array([quat_to_matrix(q) for q in RNG.normal(size=(n, 4))])


def page_hand() -> PageHand:
    joints = [ANCHOR @ PALM @ make_pose(p, r)
              for p, r in zip(open_hand_offsets()[1:], rotations(25))]
    poses = np.array([robot_axes_to_webxr(j).T.reshape(16) for j in joints])
    return PageHand("right", True, poses.astype(np.float32).astype(float),
                    np.full(25, 0.01), np.ones(25, bool))


def test_the_axis_map_of_a_stack_is_the_map_of_each_element():
    v, q = RNG.normal(size=(26, 3)), RNG.normal(size=(26, 4))
    for stacked, one in ((hs.unity_to_robot_vector, lambda x: [x[2], -x[0], x[1]]),
                         (hs.robot_to_unity_vector, lambda x: [-x[1], x[2], x[0]])):
        assert stacked(v).tobytes() == np.array([one(x) for x in v]).tobytes()
    for stacked, one in ((hs.unity_to_robot_quat, lambda x: [-x[2], x[0], -x[1], x[3]]),
                         (hs.robot_to_unity_quat, lambda x: [x[1], -x[2], -x[0], x[3]])):
        assert stacked(q).tobytes() == np.array([one(x) for x in q]).tobytes()
    assert np.array_equal(hs.robot_to_unity_quat(hs.unity_to_robot_quat(q)), q)


def test_quaternions_of_a_stack_of_rotations_are_those_one_at_a_time():
    # Rotations near a half turn take matrix_to_quat's other branches.
    r = np.concatenate([rotations(300), rotations(300) * [1, -1, -1],
                        [axis_angle_to_matrix(a, np.pi) for a in np.eye(3)]])
    one_by_one = np.array([matrix_to_quat(x) for x in r])
    assert matrices_to_quats(r).tobytes() == one_by_one.tobytes()
    assert matrices_to_quats(r[0]).tobytes() == one_by_one[0].tobytes()


def test_a_frame_of_our_protocol_becomes_its_joints_relative_to_the_anchor():
    frame = page_hand_to_frame(page_hand(), 4, 0.5, ANCHOR)
    hand = hand_from_unity(frame)
    assert np.array_equal(hand.joints, hs.relative_poses_to_anchor(frame.anchor, frame.joints))
    assert np.array_equal(hand.palm, hs.relative_to_anchor(frame.anchor, frame.joints[hs.PALM]))
    assert hand.refused is None and (hand.seq, hand.t, hand.hand) == (4, 0.5, "right")


def test_a_page_hand_reaches_the_robot_frame_without_unity_axes_as_through_our_protocol():
    page = page_hand()
    direct = to_headset_hand(page, 4, 0.5).relative_to(ANCHOR)
    through_unity = hand_from_unity(page_hand_to_frame(page, 4, 0.5, ANCHOR))
    assert np.allclose(direct.joints, through_unity.joints, rtol=0, atol=1e-12)
    assert np.allclose(direct.palm, through_unity.palm, rtol=0, atol=1e-12)
    assert np.array_equal(direct.valid, through_unity.valid)


def test_an_hts_hand_reaches_the_robot_frame_as_through_our_protocol():
    world = ANCHOR @ PALM
    points = world[:3, 3] + open_hand_offsets() @ world[:3, :3].T
    wrist = make_pose(points[hs.WRIST], world[:3, :3])
    packet = hts.encode_hts("right", hs.matrix_to_unity_pose(wrist),
                            hs.robot_to_unity_vector(points))
    hand = hts.parse_datagram(packet)[0]
    direct = hts.to_headset_hand(hand, 0, 0.0).relative_to(ANCHOR)
    frame = hts.hts_to_hand_frame(hand, 0, 0.0, hs.matrix_to_unity_pose(ANCHOR))
    through_unity = hand_from_unity(frame)
    assert np.allclose(direct.joints, through_unity.joints, rtol=0, atol=1e-12)
    assert np.allclose(direct.palm, through_unity.palm, rtol=0, atol=1e-12)
    tips = hts.to_headset_hand(hand, 0, 0.0).fingertips()
    assert np.array_equal(tips[1], hs.unity_to_robot_vector(frame.joints[hs.INDEX_TIP, :3]))

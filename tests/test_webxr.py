"""The page's protocol and frames (pure): WebXR joints to the bridge's hand convention,
and every malformed page message refused with its reason."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.headset_bridge.webxr import (
    MIDDLE_METACARPAL,
    MIDDLE_PROXIMAL,
    CalibrateMessage,
    HandsMessage,
    HoldingHandMessage,
    MenuRequest,
    ObjectMessage,
    PageError,
    PageHand,
    decode_page_message,
    encode_page_hands,
    openxr_skeleton,
    page_hand_to_frame,
    robot_axes_to_webxr,
    webxr_to_robot_axes,
)
from shared import headset as hs
from shared.geometry import axis_angle_to_matrix, make_pose


def flat_hand(palm_down_webxr: bool = True) -> np.ndarray:
    """(25, 16) WebXR joints of a flat hand held out ahead (-z), palm down: each joint's
    +y (back of the hand) up, +z (toward the wrist) toward the person (+z)."""
    poses = np.zeros((25, 4, 4))
    for i in range(25):
        poses[i] = make_pose(np.array([0.0, 1.2, -0.3 - 0.004 * i]), np.eye(3))
    return poses.transpose(0, 2, 1).reshape(25, 16)


def test_the_palm_axes_point_to_the_fingertips_and_out_of_the_palm():
    joints = openxr_skeleton(flat_hand())  # robot axes: x forward (-z WebXR), z up
    palm = joints[0]
    assert np.allclose(palm[:3, 0], [1, 0, 0])  # toward the fingertips: ahead
    assert np.allclose(palm[:3, 2], [0, 0, -1])  # out of a palm held facing down
    mid = 0.5 * (joints[MIDDLE_METACARPAL + 1, :3, 3] + joints[MIDDLE_PROXIMAL + 1, :3, 3])
    assert np.allclose(palm[:3, 3], mid)


def test_robot_axes_and_webxr_poses_convert_both_ways():
    t = make_pose(np.array([0.3, -0.2, 1.1]), axis_angle_to_matrix([1, 2, 3], 0.8))
    assert np.allclose(webxr_to_robot_axes(robot_axes_to_webxr(t)), t)


def test_a_page_hand_becomes_a_hand_frame_relative_to_the_anchor():
    anchor = make_pose(np.array([1.0, 0.1, 0.75]), axis_angle_to_matrix([0, 0, 1], np.pi))
    hand = PageHand("right", True, flat_hand(), np.full(25, 0.01), np.ones(25, bool))
    frame = page_hand_to_frame(hand, 3, 0.5, anchor)
    decoded = hs.decode_hand(hs.encode_hand(frame))  # what our UDP protocol accepts
    palm = hs.relative_to_anchor(decoded.anchor, decoded.joints[0])
    expected = np.linalg.inv(anchor) @ openxr_skeleton(hand.poses)[0]
    assert np.allclose(palm, expected, atol=1e-5)


def _hands(**changes) -> dict:
    body = msgpack.unpackb(encode_page_hands(1, 0.0, [PageHand(
        "right", True, flat_hand(), np.full(25, 0.01), np.ones(25, bool))]))
    body["hands"][0].update(changes.pop("hand", {}))
    body.update(changes)
    return body


def test_good_messages_decode():
    assert isinstance(decode_page_message(msgpack.packb(_hands())), HandsMessage)
    msg = decode_page_message(msgpack.packb({"v": 1, "type": "calibrate", "action": "start",
                                             "method": "touch"}))
    assert msg == CalibrateMessage("start", "touch")
    # The XR panel's: what the menu offers, which object, which hand holds it.
    assert decode_page_message(msgpack.packb({"v": 1, "type": "menu"})) == MenuRequest()
    assert decode_page_message(msgpack.packb({"v": 1, "type": "object", "name": "mug"})) \
        == ObjectMessage("mug")
    assert decode_page_message(msgpack.packb({"v": 1, "type": "hand", "hand": "left"})) \
        == HoldingHandMessage("left")


@pytest.mark.parametrize("body, reason", [
    ({"v": 2, "type": "hands"}, "protocol version"),
    ({"v": 1, "type": "nope"}, "message type"),
    (_hands(extra=1), "unknown field extra"),
    (_hands(hand={"poses": b"\x00" * 64}), "expected 1600 bytes"),
    (_hands(hand={"valid": b"\x01" * 3}), "25 bytes of flags"),
    (_hands(hand={"hand": "third"}), "is not one of"),
    (_hands(t=float("nan")), "finite"),
    (_hands(seq=-1), "non-negative"),
    (_hands(hand={"poses": np.full(400, np.nan, "<f4").tobytes()}), "non-finite"),
    (_hands(hand={"poses": np.full(400, 2.0, "<f4").tobytes()}), "not a rigid transform"),
    ({"v": 1, "type": "calibrate", "action": "start", "method": "guess"}, "is not one of"),
    ({"v": 1, "type": "hand", "hand": "third"}, "is not one of"),
    ({"v": 1, "type": "object", "name": 3}, "expected a string"),
    ({"v": 1, "type": "object", "name": "x" * 65}, "at most 64"),
    ({"v": 1, "type": "object"}, "name"),
])
def test_bad_messages_are_refused_with_the_reason(body, reason):
    with pytest.raises(PageError, match=reason):
        decode_page_message(msgpack.packb(body))


def test_oversized_and_non_msgpack_messages_are_refused():
    with pytest.raises(PageError, match="exceeds"):
        decode_page_message(b"\x00" * 9000)
    with pytest.raises(PageError, match="not msgpack"):
        decode_page_message(b"\xc1")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000))
def test_arbitrary_bytes_raise_nothing_but_page_errors(data):
    try:
        decode_page_message(data)
    except PageError:
        pass

"""The bridge core: headset frames in, the robot-frame target of the held object out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.headset_bridge.core import BridgeCore
from shared import headset as hs
from shared.catalog import load_catalog
from shared.geometry import axis_angle_to_matrix, make_pose
from shared.hand_model import open_hand_offsets

ANCHOR = hs.matrix_to_unity_pose(make_pose(np.array([1.5, 0.2, -0.9]),
                                           axis_angle_to_matrix([0, 0, 1], 2.0)))
PALM = make_pose(np.array([0.55, 0.1, 0.3]), axis_angle_to_matrix([0, 1, 0], math.pi))


def frame(t: float, palm: np.ndarray = PALM, tracked: bool = True, seq: int = 0):
    joints = np.zeros((hs.N_JOINTS, 7))
    joints[:, 6] = 1.0
    joints[hs.PALM] = hs.robot_to_headset(ANCHOR, palm)
    return hs.HandFrame(seq=seq, t=t, hand="right", tracked=tracked, anchor=ANCHOR,
                        joints=joints, radii=np.full(hs.N_JOINTS, 0.01),
                        valid=np.ones(hs.N_JOINTS, bool))


@pytest.fixture(scope="module")
def catalog():
    return load_catalog()


def test_the_target_is_the_catalog_grasp_on_the_calibrated_palm(catalog):
    box = catalog["cardboard_box"]
    out = BridgeCore(box).on_frame(frame(0.0))
    assert np.allclose(out.palm, PALM, atol=1e-6)
    assert np.allclose(out.grasp, PALM @ box.grasp_in_palm(), atol=1e-6)
    assert out.tracking and np.allclose(out.grasp_twist, 0.0)
    assert out.grasp_tilt == pytest.approx(math.radians(box.grasp_tilt))  # sent as rad


def test_naming_another_object_moves_the_target(catalog):
    core = BridgeCore(catalog["cardboard_box"])
    box_grasp = core.on_frame(frame(0.0)).grasp
    core.set_object(catalog["banana"])
    banana_grasp = core.on_frame(frame(0.012)).grasp
    assert not np.allclose(box_grasp, banana_grasp)
    assert np.allclose(banana_grasp, PALM @ catalog["banana"].grasp_in_palm(), atol=1e-4)


def test_an_untracked_hand_holds_the_last_target_and_says_so(catalog):
    core = BridgeCore(catalog["cardboard_box"])
    seen = core.on_frame(frame(0.0))
    moved = make_pose(PALM[:3, 3] + [0.0, 0.2, 0.0], PALM[:3, :3])
    out = core.on_frame(frame(0.02, moved, tracked=False))
    assert not out.tracking and np.allclose(out.grasp, seen.grasp)
    assert out.grasp_tilt == seen.grasp_tilt > 0.0
    assert np.allclose(out.grasp_twist, 0.0)


def test_frames_that_stop_mean_tracking_lost_and_a_fresh_start_on_return(catalog):
    core = BridgeCore(catalog["cardboard_box"])
    for i in range(30):
        core.on_frame(frame(i / 80))
    assert core.check(29 / 80 + 0.1) is None  # a short gap: still tracked
    lost = core.check(29 / 80 + 0.25)
    assert lost is not None and not lost.tracking
    # Back 1 s later, 20 cm away: no velocity spike from the gap (filters restarted).
    moved = make_pose(PALM[:3, 3] + [0.0, 0.2, 0.0], PALM[:3, :3])
    back = core.on_frame(frame(1.5, moved))
    assert back.tracking and np.allclose(back.palm, moved, atol=1e-6)
    assert np.linalg.norm(back.hand_velocity) < 1e-9


def test_one_headset_is_paired_until_it_leaves_and_silence_never_frees_its_place():
    from services.headset_bridge.admission import HeadsetPairing

    pairing = HeadsetPairing()
    assert pairing.admit("web:1")
    assert not pairing.admit("udp:lab-quest")  # a second headset, paired or not
    # However long web:1 is silent, nobody else takes its place.
    assert not pairing.admit("udp:lab-quest") and pairing.peer == "web:1"
    assert not pairing.release("udp:lab-quest") and pairing.release("web:1")
    assert pairing.admit("hts-tcp:127.0.0.1:40000")  # web:1 left: the place is free


def test_the_flood_guard_passes_a_headset_rate_and_refuses_a_flood():
    from services.headset_bridge.admission import FloodGuard, PairingParams

    guard = FloodGuard(PairingParams(rate_hz=250.0, burst=60.0))
    passed = sum(guard.allow("a", k / 180.0) for k in range(900))  # 180 Hz for 5 s
    assert passed == 900
    flood = sum(guard.allow("b", 10.0 + k * 1e-5) for k in range(1000))  # 100 kHz
    assert 55 <= flood <= 65  # the burst, then nothing
    for k in range(500):  # a spray of source addresses does not grow the table
        guard.allow(f"peer{k}", 20.0)
    assert len(guard._buckets) <= guard.max_peers


def test_the_handover_state_the_person_is_shown():
    from services.headset_bridge.status import handover_state

    assert handover_state(False, False, None, False, None) == "not calibrated"
    assert handover_state(False, True, None, False, None) == "calibrating"
    assert handover_state(True, False, None, False, None) == "waiting"
    assert handover_state(True, False, True, True, "approach") == "approaching"
    assert handover_state(True, False, True, True, "closing") == "grasping"
    assert handover_state(True, False, False, True, "grasped") == "done"
    assert handover_state(True, False, False, True, "active") == "tracking lost"
    # A stalled approach asks the person to bring the object closer, until it closes.
    assert handover_state(True, False, True, True, "approach", "bring_closer") == \
        "bring closer"
    assert handover_state(True, False, True, True, "closing", "bring_closer") == "grasping"


def test_a_lost_hand_holds_its_last_target_at_rest_stamped_when_it_was_found_lost(catalog):
    """What the controller gets for a hand that went silent: the last palm, grasp and
    joints (the hand repulsors stay where the hand was), zero velocity and twist, not
    tracked, at the time the silence was noticed."""
    core = BridgeCore(catalog["banana"])
    for i in range(30):
        last = core.on_frame(skeleton_frame(i / 80))
    t_check = 29 / 80 + 0.25
    lost = core.check(t_check)
    assert lost.tracking is False and lost.t == t_check
    assert np.array_equal(lost.palm, last.palm) and np.array_equal(lost.grasp, last.grasp)
    assert lost.hand_velocity.shape == (3,) and not lost.hand_velocity.any()
    assert lost.grasp_twist.shape == (6,) and not lost.grasp_twist.any()
    assert np.array_equal(lost.joints, last.joints)
    assert np.array_equal(lost.joint_valid, last.joint_valid) and lost.joint_valid.all()
    assert core.check(t_check + 1.0) is None  # said once, not every check


def test_silence_is_timed_on_the_bridges_clock_and_refusals_are_counted(catalog):
    """The filters run on the headset's capture times, the lost timeout on the bridge's
    own clock (the headset's may be anywhere); every refused frame is counted."""
    core = BridgeCore(catalog["banana"])
    out = core.on_frame(frame(5.0), 7.25)  # the headset's clock says 5 s; ours 7.25 s
    assert out.t == 5.0
    assert core.check(7.25 + 0.1) is None  # 0.1 s of silence on our clock: tracked
    assert core.check(7.25 + 0.25) is not None
    far = make_pose(PALM[:3, 3] + [50.0, 0.0, 0.0], PALM[:3, :3])  # 50 m away: no hand
    for k in range(3):
        assert core.on_frame(frame(5.5 + 0.01 * k, far), 7.8 + 0.01 * k) is None
    assert core.refusals == 3 and core.refused is not None


def skeleton_frame(t: float, palm: np.ndarray = PALM, offsets: np.ndarray | None = None):
    """A frame whose 26 joints sit at the simulated open hand's offsets from `palm`."""
    f = frame(t, palm)
    offsets = open_hand_offsets() if offsets is None else offsets
    for j, offset in enumerate(offsets):
        f.joints[j] = hs.robot_to_headset(ANCHOR, make_pose(palm[:3, :3] @ offset
                                                            + palm[:3, 3], palm[:3, :3]))
    return f


def test_the_target_carries_the_hands_joints_where_the_palm_puts_them(catalog):
    """The hand repulsors' centres: each joint in the robot base frame, moved with the
    filtered palm (rigidly with the grasp), and kept while the hand is untracked."""
    core = BridgeCore(catalog["banana"])
    out = core.on_frame(skeleton_frame(0.0))
    expected = open_hand_offsets() @ PALM[:3, :3].T + PALM[:3, 3]
    assert out.joints.shape == (hs.N_JOINTS, 3)
    assert np.allclose(out.joints, expected, atol=1e-5)
    # The palm jumps 2 cm; the low-pass moves it part way, and the joints with it.
    moved = make_pose(PALM[:3, 3] + [0.0, 0.02, 0.0], PALM[:3, :3])
    out = core.on_frame(skeleton_frame(0.012, moved))
    in_palm = (out.joints - out.palm[:3, 3]) @ out.palm[:3, :3]
    assert np.allclose(in_palm, open_hand_offsets(), atol=1e-5)
    assert 0.0 < out.palm[1, 3] - PALM[1, 3] < 0.02
    lost = core.on_frame(frame(0.024, moved, tracked=False))
    assert not lost.tracking and np.array_equal(lost.joints, out.joints)


def test_an_untracked_joint_is_flagged_and_an_impossible_one_gives_no_joints(catalog):
    """A joint the headset did not track (HTS's metacarpals, a finger out of view) comes
    flagged, the rest as they are; a tracked joint no hand can have leaves the target
    without joints (the controller's hand repulsors push nothing rather than at a wrong
    place), said and counted. The palm is followed either way."""
    core = BridgeCore(catalog["banana"])
    f = skeleton_frame(0.0)
    f.valid[10] = False  # the index tip not tracked
    f.joints[10, :3] = 99.0  # where an untracked joint is does not matter
    out = core.on_frame(f)
    assert out.tracking and out.joints.shape == (hs.N_JOINTS, 3)
    assert not out.joint_valid[10] and out.joint_valid.sum() == hs.N_JOINTS - 1
    assert core.skeleton_refused is None
    far = open_hand_offsets()
    far[25] = [0.0, 0.0, 0.5]  # the little finger's tip half a metre out of the palm
    out = core.on_frame(skeleton_frame(0.012, offsets=far))
    assert out.tracking and out.joints.shape == (0, 3)
    assert "0.5 m from the palm" in core.skeleton_refused and core.skeleton_refusals == 1
    out = core.on_frame(skeleton_frame(0.024))
    assert out.joints.shape == (hs.N_JOINTS, 3) and core.skeleton_refused is None
    assert out.joint_valid.all()

"""The bridge core: headset frames in, the robot-frame target of the held object out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.headset_bridge.core import BridgeCore
from shared import headset as hs
from shared.catalog import load_catalog
from shared.geometry import axis_angle_to_matrix, make_pose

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

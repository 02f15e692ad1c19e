"""The simulated headset: Quest-like rate, delay, loss and noise, over the real protocol."""

from __future__ import annotations

import numpy as np
import pytest

from services.simbot.headset import HeadsetModel, SimulatedHeadset
from shared import headset as hs
from shared.geometry import axis_angle_to_matrix, make_pose
from shared.hand_model import open_hand_offsets

ANCHOR = make_pose(np.array([1.4, -0.3, -0.8]), axis_angle_to_matrix([0, 0, 1], 2.5))
PALM = make_pose(np.array([0.6, 0.05, 0.32]), axis_angle_to_matrix([1, 0, 0], 0.4))


def run(seconds: float, seed: int = 0):
    headset = SimulatedHeadset(ANCHOR, HeadsetModel(), seed)
    received = []
    for k in range(int(seconds * 1000)):
        t = k / 1000
        received += [(t, hs.decode_hand(d)) for d in headset.frames_due(t, PALM)]
    return headset, received


def test_frames_come_at_72_to_90_hz_about_40ms_late_with_a_few_lost():
    headset, received = run(10.0)
    rate = 1.0 / headset.period
    assert 72.0 <= rate <= 90.0
    delays = np.array([t - f.t for t, f in received])
    assert 0.036 <= delays.min() and delays.max() <= 0.045
    assert 0.005 < 1 - len(received) / (rate * 10.0) < 0.05  # ~2% lost
    seqs = [f.seq for _, f in received]
    assert seqs == sorted(seqs) and headset.seq >= len(received)


def test_the_palm_arrives_in_the_robot_frame_within_tracking_noise():
    _, received = run(2.0)
    errors = [np.linalg.norm(hs.relative_to_anchor(f.anchor, f.joints[hs.PALM])[:3, 3]
                             - PALM[:3, 3]) for _, f in received]
    assert np.mean(errors) < 0.02  # about 1 cm, as a Quest
    palm_axes = hs.relative_to_anchor(received[0][1].anchor, received[0][1].joints[0])[:3, :3]
    assert np.allclose(palm_axes, PALM[:3, :3], atol=1e-5)


def test_the_skeleton_has_26_joints_with_the_fingers_ahead_of_the_palm():
    offsets = open_hand_offsets()
    assert offsets.shape == (hs.N_JOINTS, 3)
    tips = offsets[[5, 10, 15, 20, 25]]
    assert np.all(tips[1:, 0] > 0.05) and offsets[hs.WRIST, 0] < 0
    # A right hand: thumb and index on the palm frame's -y side, the little finger on +y.
    assert offsets[5, 1] < 0 and offsets[10, 1] < 0 < offsets[25, 1]


def test_hts_rebuilds_the_simulated_hands_palm_axes_from_its_landmarks():
    """The simulated right hand through HTS's lines: the palm the adapter rebuilds from
    the knuckles has the palm's axes (a mirrored hand would turn z over)."""
    from services.headset_bridge import hts

    headset = SimulatedHeadset(np.eye(4), HeadsetModel(jitter_std=0.0, offset_std=0.0))
    joints = headset.skeleton(PALM)
    unity = np.array([hs.matrix_to_unity_pose(j) for j in joints])
    packet = hts.encode_hts("right", unity[hs.WRIST], unity[:, :3])
    frame = hts.hts_to_hand_frame(hts.parse_datagram(packet)[0], 0, 0.0,
                                  hs.matrix_to_unity_pose(np.eye(4)))
    palm = hs.unity_pose_to_matrix(frame.joints[hs.PALM])
    for axis in range(3):
        assert np.dot(palm[:3, axis], PALM[:3, axis]) > np.cos(np.radians(20))


@pytest.mark.parametrize("seed", [0, 5])
def test_the_same_seed_gives_the_same_frames(seed):
    _, a = run(1.0, seed)
    _, b = run(1.0, seed)
    assert [f.seq for _, f in a] == [f.seq for _, f in b]
    assert all(np.array_equal(x.joints, y.joints) for (_, x), (_, y) in zip(a, b))

"""The simulated headset: Quest-like rate, delay, loss and noise, over the real protocol."""

from __future__ import annotations

import numpy as np
import pytest

from services.simbot.headset import HeadsetModel, SimulatedHeadset, open_hand_offsets
from shared import headset as hs
from shared.geometry import axis_angle_to_matrix, make_pose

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


@pytest.mark.parametrize("seed", [0, 5])
def test_the_same_seed_gives_the_same_frames(seed):
    _, a = run(1.0, seed)
    _, b = run(1.0, seed)
    assert [f.seq for _, f in a] == [f.seq for _, f in b]
    assert all(np.array_equal(x.joints, y.joints) for (_, x), (_, y) in zip(a, b))

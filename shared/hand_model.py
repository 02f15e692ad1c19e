"""The person's hand: one geometry for the physics, the headset and the grasp generator.

The open right hand in the palm frame (z out of the palm, x toward the fingertips, so
that y = z x x puts a right hand's thumb on -y): the 26 OpenXR joints the simulated
headset reports, and the capsules MuJoCo collides, built from the same joints, so that
what the robot sees of the hand (the skeleton, its finger repulsors) is where the hand
is. Each digit is straight in an open hand: one capsule from its first joint outside
the palm to its tip, through its joints' centres.
"""

from __future__ import annotations

import numpy as np

from shared import headset as hs
from shared.geometry import make_pose

# The person stands in front of the robot and offers the object on an open palm, palm up,
# fingers toward the robot (a pose in the robot's base frame): where simbot's person
# starts, and where the grasp generator judges the robot's wrist turn from.
OFFERED_PALM = make_pose(np.array([0.55, 0.0, 0.30]),
                         np.column_stack([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]))
PALM_HALF = (0.045, 0.042, 0.012)  # m, a box whose top face is the palm's surface (z = 0)
FINGER_RADIUS = 0.009  # m, every digit's capsule, and the radius the headset reports
# The digits' bones lie one radius below the palm's surface, so that a digit's top is
# flush with it.
_BONE_Z = -FINGER_RADIUS
_FINGER_ROOTS_Y = {"index": -0.025, "middle": 0.0, "ring": 0.022, "little": 0.042}
# Metacarpal, proximal, intermediate, distal, tip: each joint's step from the last (m).
_FINGER_LENGTHS = {"index": (0.0, 0.045, 0.025, 0.02, 0.018),
                   "middle": (0.0, 0.05, 0.03, 0.022, 0.018),
                   "ring": (0.0, 0.047, 0.028, 0.02, 0.017),
                   "little": (0.0, 0.04, 0.022, 0.017, 0.015)}
_THUMB_STEPS = (0.035, 0.03, 0.025)  # m, metacarpal to proximal, distal, tip
_THUMB_DIRECTION = np.array([0.6, -0.8, 0.0])
DIGITS = ("thumb", "index", "middle", "ring", "little")
# Each digit's capsule: from this OpenXR joint to its tip (the thumb from its metacarpal,
# which lies under the palm's edge; a finger from its proximal joint, at the palm's edge).
CAPSULE_JOINTS = {"thumb": (2, 5), "index": (7, 10), "middle": (12, 15), "ring": (17, 20),
                  "little": (22, 25)}


def open_hand_offsets() -> np.ndarray:
    """(26, 3) joint positions of an open right hand in the palm frame, OpenXR order."""
    out = np.zeros((hs.N_JOINTS, 3))
    out[hs.WRIST] = [-0.07, 0.0, -0.01]
    thumb = [np.array([-0.04, -0.03, _BONE_Z])]
    for step in _THUMB_STEPS:
        thumb.append(thumb[-1] + step * _THUMB_DIRECTION)
    out[2:6] = thumb
    for i, finger in enumerate(DIGITS[1:]):
        x = -0.035
        for j, length in enumerate(_FINGER_LENGTHS[finger]):
            x += length
            out[6 + 5 * i + j] = [x + (0.035 if j else 0.0), _FINGER_ROOTS_Y[finger], _BONE_Z]
    return out


def digit_capsules() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each digit's capsule axis in the palm frame: (from, to) points (m)."""
    offsets = open_hand_offsets()
    return {name: (offsets[a], offsets[b]) for name, (a, b) in CAPSULE_JOINTS.items()}

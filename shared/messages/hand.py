"""Hand and targets: the headset bridge's (or a scripted target's) view of the person's hand."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from shared.messages.fields import (
    POSE,
    STAMP,
    Array,
    Count,
    Flag,
    MessageError,
    Scalar,
    Text,
    _vec,
)
from shared.messages.schema import Message
from shared.robot import FRANKA_HAND

N_HAND_JOINTS = 26  # OpenXR hand joints (shared.headset)


@dataclass(frozen=True)
class HandJoints(Array):
    """A hand's joints as rows (x, y, z, tracked): none, or all 26 (OpenXR order), each
    tracked flag 0.0 or 1.0."""

    shape: tuple[int, ...] = (-1, 4)
    max_rows: int = N_HAND_JOINTS

    def finish(self, name: str, a: np.ndarray) -> None:
        if len(a) not in (0, N_HAND_JOINTS):
            raise MessageError(f"{name}: {len(a)} joints, expected 0 or {N_HAND_JOINTS}")
        flags = a[:, 3]
        if not np.all((flags == 0.0) | (flags == 1.0)):
            raise MessageError(f"{name}: a tracked flag that is neither 0 nor 1")


# HandTarget.object of the bridge's robot-assisted calibration: a TCP pose to hold with the
# fingers open (the gripper module never grasps it), not an object in a hand.
CALIBRATION_TARGET = "calibration"


MAX_GRASP_TILT_DEG = 45.0  # beyond it a tilt is another grasp, not the same one


class HandTarget(Message):
    """Where the robot should grasp, and the hand that holds the object.

    grasp_pose: the gripper TCP pose that grasps the held object (from the palm pose and
    the object's catalog entry), before the offset alpha; the controller attaches its
    three target points to it through its virtual rigid links. twist: the grasp pose's
    velocity (vx, vy, vz, wx, wy, wz; m/s, rad/s). palm_pose: the filtered palm pose.
    tracking: false when the hand is not tracked; the controller then holds the last
    tracked target and damps. object: catalog name of the held object. hand_joints:
    the hand's 26 OpenXR joints (the hand repulsors' centres) as rows (x, y, z, tracked):
    the position (m) moved with the filtered palm, and 1.0 for a joint the headset
    tracked, 0.0 for one it did not (its position then means nothing); or no rows when
    the frame gave no skeleton. grasp_tilt: how far (rad) the grasp may tilt about its
    y axis (the finger travel) and hold the object the same way (the catalog's).
    grasp_width, grasp_depth: the grasp's width (m) and how far short of it along its
    approach the closing pads still meet the object (m); 0: the catalog's (a target that
    is no object's grasp, or a depth not known). grasp_choice: which of a generated
    grasp's kept candidates the bridge chose for the object's pose (0: the catalog's).
    """

    VERSION: ClassVar[int] = 4  # 2: hand_joints; 3: grasp_tilt; 4: grasp width, depth, choice

    stamp: float
    grasp_pose: np.ndarray
    twist: np.ndarray
    palm_pose: np.ndarray
    tracking: bool
    object: str = ""
    hand_joints: np.ndarray = np.zeros((0, 4))
    grasp_tilt: float = 0.0
    grasp_width: float = 0.0
    grasp_depth: float = 0.0
    grasp_choice: int = 0
    SCHEMA: ClassVar = {
        "stamp": STAMP, "grasp_pose": POSE, "twist": _vec(6), "palm_pose": POSE,
        "tracking": Flag(), "object": Text(64),
        "hand_joints": HandJoints(),
        "grasp_tilt": Scalar(0.0, math.radians(MAX_GRASP_TILT_DEG)),
        "grasp_width": Scalar(0.0, FRANKA_HAND.max_width), "grasp_depth": Scalar(0.0, 0.2),
        "grasp_choice": Count(),
    }


class HandSkeleton(Message):
    """The tracked hand's 26 OpenXR joints in the robot base frame, as the headset saw
    them (calibrated, not filtered): joints (26, 7) poses, valid (26,) 1.0 or 0.0,
    radii (26,) m; tracking: the headset tracks the hand; hand: "left" or "right"."""

    stamp: float
    joints: np.ndarray
    valid: np.ndarray
    radii: np.ndarray
    tracking: bool
    hand: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "joints": Array((26, 7)), "valid": _vec(26), "radii": _vec(26),
        "tracking": Flag(), "hand": Text(8, ("left", "right")),
    }


class ObjectSelection(Message):
    """The operator names the object the person holds (a catalog name)."""

    stamp: float
    object: str
    SCHEMA: ClassVar = {"stamp": STAMP, "object": Text(64)}

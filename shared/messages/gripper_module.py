"""The Gripper Control Module's outputs (Section III-C): the offset alpha and the searches it
commands, and its view of each tick."""

from __future__ import annotations

import math
from typing import ClassVar

from shared.messages.fields import STAMP, Flag, Scalar, Text
from shared.messages.schema import Message


class Alpha(Message):
    """Offset alpha (m) of the target points toward the gripper base (Section III-A), the
    gripper module's sideways shift (m) along the finger travel (its search after a
    blocked approach; 0 otherwise), and its shift_x (m) across the finger pads (its
    search after a grasp that closed on nothing), deeper (m): how much deeper along the
    approach the target goes (its first step after such a grasp), and whether the
    controller pushes the arm's posture in the null space of its TCP (the module's
    escalation of a stalled approach), and whether it may tilt the grasp within the
    object's grasp_tilt (false after an approach held back at a joint limit, until the
    hand moves)."""

    VERSION: ClassVar[int] = 3  # 2: tilt; 3: deeper

    stamp: float
    alpha: float
    shift: float = 0.0
    shift_x: float = 0.0
    posture: bool = False
    tilt: bool = True
    deeper: float = 0.0
    SCHEMA: ClassVar = {"stamp": STAMP, "alpha": Scalar(0.0, 0.5), "shift": Scalar(-0.1, 0.1),
                        "shift_x": Scalar(-0.1, 0.1), "posture": Flag(), "tilt": Flag(),
                        "deeper": Scalar(0.0, 0.03)}


GRIPPER_PHASES = ("approach", "active", "closing", "grasped")
BRING_CLOSER = "bring_closer"  # the module asks the person to bring the object closer
GRIPPER_REQUESTS = ("", BRING_CLOSER)


class GripperModuleState(Message):
    """The Gripper Control Module's view each tick (Section III-C).

    phase: approach, active, closing or grasped. alpha (m): the offset it commands.
    hand_speed (m/s): the |v_h| it judged by (meaningless when not hand_tracked).
    max_pair_distance (m): the largest gripper-target pair distance, and rotation_error
    (rad): the angle between the frames the gripper points and the target points span
    (shared.geometry.points_frame_angle), both of the controller status the module judged
    by (meaningless without has_target): Table I's e_d and e_theta at the tick it starts
    closing. rotation_error is computed on the tick of a transition only (it costs
    0.1 ms) and kept on the ticks until the next (0 before the first), so a reader that
    missed the transition's state still reads the close's. reason: why the last
    transition happened. request: what the person is asked to do, "" or "bring_closer"
    (a stalled approach: the object may be out of the arm's reach).
    """

    stamp: float
    phase: str
    alpha: float
    hand_speed: float
    hand_tracked: bool
    max_pair_distance: float
    has_target: bool
    reason: str
    rotation_error: float = 0.0
    request: str = ""
    SCHEMA: ClassVar = {
        "stamp": STAMP, "phase": Text(16, GRIPPER_PHASES), "alpha": Scalar(0.0, 0.5),
        "hand_speed": Scalar(0.0), "hand_tracked": Flag(), "max_pair_distance": Scalar(0.0),
        "has_target": Flag(), "reason": Text(256), "rotation_error": Scalar(0.0, math.pi),
        "request": Text(16, GRIPPER_REQUESTS),
    }

"""What the Gripper Control Module decides each tick: its phase, the command for the hand,
the transition with its reason, and the offsets of the target (services.gripper.core)."""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple


class Phase(str, enum.Enum):
    APPROACH = "approach"
    ACTIVE = "active"
    CLOSING = "closing"
    GRASPED = "grasped"


@dataclass(frozen=True)
class GripperAction:
    """A command for the hand: action "grasp" or "move" (to open), as GripperCommand."""

    action: str
    width: float
    speed: float
    force: float
    epsilon_inner: float
    epsilon_outer: float


@dataclass(frozen=True)
class Transition:
    t: float
    source: Phase
    target: Phase
    reason: str
    event: str = ""  # the event a service reports it as, if not the phase's or a stall's

    @property
    def escalation(self) -> bool:
        """A step of the stall escalation: the phase stays (see the module docstring)."""
        return self.source is self.target


class Decision(NamedTuple):  # made every tick: a tuple is the cheapest to make
    """alpha (m) toward the gripper base, shift (m) along the finger travel (the grasp
    frame's y), shift_x (m) across the finger pads (its x) and deeper (m) along the
    approach, toward the fingertips (its z): the offsets of the target the controller
    pulls toward."""

    alpha: float
    phase: Phase
    command: GripperAction | None
    transition: Transition | None
    shift: float = 0.0
    shift_x: float = 0.0
    posture: bool = False  # the controller pushes the arm's posture (null space)
    request: str = ""  # what the person is asked to do (shared.messages.GRIPPER_REQUESTS)
    tilt: bool = True  # the controller may tilt the grasp (false after a limited back-off)
    deeper: float = 0.0


ASKED = "asked_closer"  # the event of a cooperative robot's request (not a stall)

STALL_STEPS = ("re-seed the pre-grasp", "push the arm's posture away from its joint limits",
               "ask the person to bring the object closer")

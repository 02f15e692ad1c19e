"""The narrow interface a robot-side process drives (simbot's SimRobot; on a real arm the
Franka driver's FrankyArm and FrankyHand), and the hand's reading it gives."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class GripperReading:
    """The hand's report: opening width (m), its rate (m/s), whether the last grasp holds
    an object, the action it is doing ("idle", "move", "grasp", "stop") and the seq of
    the last command it accepted."""

    width: float
    speed: float
    grasped: bool
    action: str
    command_seq: int


class RobotInterface(Protocol):
    """The narrow interface a robot-side process drives, in the spirit of lerobot's Robot:
    state in, torque out, gripper commands and the hand's reading. simbot's SimRobot
    implements it, and simbot's loop (services/simbot/node.py) reads the state, asks
    its controller (hosted stack, or the newest TorqueCommand) for a torque and applies
    it, once per 1 ms tick. On a real arm franky runs the 1 kHz loop itself: the Franka
    driver (services/franka) follows the robot's clock with franky's own torque motion
    (services.franka.robot.FrankyArm, FrankyHand) behind the same topics.

    q (rad), dq (rad/s): the arm's 7 joints now; applied: the torque (Nm) applied in the
    last tick, gravity excluded iff robot_adds_gravity; external: the torque (Nm)
    something outside the arm exerts on its joints (a contact); width: the hand's
    opening (m); holding: the arm is on its brakes (no torque is applied)."""

    robot_adds_gravity: bool

    @property
    def q(self) -> np.ndarray: ...

    @property
    def dq(self) -> np.ndarray: ...

    @property
    def applied(self) -> np.ndarray: ...

    @property
    def external(self) -> np.ndarray: ...

    @property
    def width(self) -> float: ...

    @property
    def holding(self) -> bool: ...

    def step(self, tau: np.ndarray | None) -> bool:
        """Apply tau (Nm) for one tick, or hold still on the brakes (None); True if the
        robot had to clip tau to its limits."""
        ...

    def gripper(self, action: str, width: float, speed: float, force: float,
                epsilon_inner: float, epsilon_outer: float, seq: int) -> None:
        """A Franka Hand command (move, grasp, stop), as libfranka and franky take it."""
        ...

    def gripper_reading(self) -> GripperReading:
        """The hand's state now."""
        ...

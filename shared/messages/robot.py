"""The robot side: the contract that simbot and a real Franka driver both implement."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from shared.messages.fields import STAMP, Count, Flag, Scalar, Text, _vec
from shared.messages.schema import Message


class JointState(Message):
    """State of the 7 arm joints, once per control tick (1 kHz).

    stamp: time of the state (s; simulation time in simulation, wall time on a robot).
    seq: tick counter; the torque command for this state echoes it.
    q (rad), dq (rad/s), tau (Nm, torque applied in the last tick, gravity excluded when
    robot_adds_gravity). tau_ext (Nm): the torque something outside the arm exerts on
    its joints (a Franka's tau_ext_hat_filtered; in simulation, the contacts' and
    constraints' torque on the arm joints). gripper_width: the Franka Hand opening (m),
    as last read.
    robot_adds_gravity: true on a real Franka (it compensates gravity
    itself), false in simulation. holding: the robot is holding still because commands
    went stale (watchdog) or it is stopped; torque commands are ignored while it lasts.
    """

    stamp: float
    seq: int
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    tau_ext: np.ndarray
    gripper_width: float
    robot_adds_gravity: bool
    holding: bool
    VERSION: ClassVar[int] = 2  # 2: tau_ext
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "q": _vec(7), "dq": _vec(7), "tau": _vec(7),
        "tau_ext": _vec(7), "gripper_width": Scalar(-0.001, 0.081),
        "robot_adds_gravity": Flag(), "holding": Flag(),
    }


class TorqueCommand(Message):
    """Joint torques (Nm) for the 7 arm joints, answering JointState `seq`.

    Gravity is included only when the robot does not add it (JointState says which).
    The robot applies it until the next command; a command older than its watchdog
    (20 ms) makes the robot hold still.
    """

    stamp: float
    seq: int
    tau: np.ndarray
    SCHEMA: ClassVar = {"stamp": STAMP, "seq": Count(), "tau": _vec(7)}


GRIPPER_ACTIONS = ("move", "grasp", "stop")


class GripperCommand(Message):
    """A Franka Hand command (as franky/libfranka offer them).

    action "move": go to `width` (m) at `speed` (m/s). "grasp": close toward `width` at
    `speed` and squeeze with `force` (N); the grasp counts as successful when the final
    width is within [width - epsilon_inner, width + epsilon_outer]. "stop": halt.
    seq: the sender's command counter, echoed in GripperState.
    """

    stamp: float
    seq: int
    action: str
    width: float
    speed: float
    force: float
    epsilon_inner: float = 0.005
    epsilon_outer: float = 0.005
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "action": Text(16, GRIPPER_ACTIONS),
        "width": Scalar(0.0, 0.08), "speed": Scalar(0.0, 0.1), "force": Scalar(0.0, 140.0),
        "epsilon_inner": Scalar(0.0, 0.08), "epsilon_outer": Scalar(0.0, 0.08),
    }


class GripperState(Message):
    """Franka Hand state: opening width (m), finger speed (m/s, width rate), grasped flag.

    action: what the hand is doing ("idle", "move", "grasp", "stop"); command_seq: the last
    command accepted.
    """

    stamp: float
    width: float
    speed: float
    grasped: bool
    action: str
    command_seq: int
    SCHEMA: ClassVar = {
        "stamp": STAMP, "width": Scalar(-0.001, 0.081), "speed": Scalar(), "grasped": Flag(),
        "action": Text(16, ("idle",) + GRIPPER_ACTIONS), "command_seq": Count(),
    }


ROBOT_MODEL_NAMES = ("panda", "fr3")


class RobotInfo(Message):
    """What the robot side is, about once a second: the arm's `model` (its limits,
    kinematics and URDF: shared.robot.ROBOT_MODELS), who drives it (`driver`: "simbot",
    "franka") and the torque-control `mode` ("waiting", "running", "fault", "stopped";
    simbot: "running"). A controller built for another model must not drive it."""

    stamp: float
    model: str
    driver: str
    mode: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "model": Text(16, ROBOT_MODEL_NAMES), "driver": Text(32),
        "mode": Text(16, ("waiting", "running", "fault", "stopped")),
    }


ROBOT_REQUESTS = ("recover", "stop")


class RobotRequest(Message):
    """A person's request to the robot driver: "recover" clears a reflex or error and
    starts torque control again (with the safe-start checks and the ramp); "stop" ends
    torque control and leaves the arm on its brakes. `requested_by` names who asked (a
    user, a tool), for the event log."""

    stamp: float
    action: str
    requested_by: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "action": Text(16, ROBOT_REQUESTS), "requested_by": Text(64),
    }

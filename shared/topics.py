"""Every Zenoh key expression of the system, under one configurable prefix.

The prefix (default "handover/default") names a cell: two robots, or two test runs, with
different prefixes share a network without hearing each other. Each key is listed with
its message type; `robot/*` keys are the robot-side contract that simbot and a real
Franka driver both implement.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from shared import messages as m

DEFAULT_PREFIX = "handover/default"
_PREFIX_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


@dataclass(frozen=True)
class Topics:
    """Key expressions for one cell."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _PREFIX_RE.fullmatch(self.prefix):
            raise ValueError(
                f"topic prefix {self.prefix!r}: use letters, digits, '_', '-' and '/' "
                "(no wildcards, no leading or trailing '/')"
            )

    def _k(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}"

    # robot side (simbot or a real driver)
    @property
    def joint_state(self) -> str:  # JointState, 1 kHz
        return self._k("robot/joint_state")

    @property
    def torque_command(self) -> str:  # TorqueCommand, 1 kHz
        return self._k("robot/torque_command")

    @property
    def gripper_command(self) -> str:  # GripperCommand
        return self._k("robot/gripper/command")

    @property
    def gripper_state(self) -> str:  # GripperState, 100 Hz
        return self._k("robot/gripper/state")


    @property
    def robot_info(self) -> str:  # RobotInfo, ~1 Hz
        return self._k("robot/info")

    @property
    def robot_request(self) -> str:  # RobotRequest (handover robot recover|stop)
        return self._k("robot/request")

    # hand and targets (headset bridge, or a scripted target)
    @property
    def hand_target(self) -> str:  # HandTarget
        return self._k("hand/target")

    @property
    def hand_skeleton(self) -> str:  # HandSkeleton
        return self._k("hand/skeleton")

    @property
    def object_selection(self) -> str:  # ObjectSelection
        return self._k("hand/object")

    # gripper module
    @property
    def alpha(self) -> str:  # Alpha
        return self._k("gripper_module/alpha")

    @property
    def gripper_module_state(self) -> str:  # GripperModuleState
        return self._k("gripper_module/state")

    # controller
    @property
    def grasp_preview(self) -> str:  # GraspPreview
        return self._k("controller/grasp_preview")

    @property
    def control_status(self) -> str:  # ControlStatus, 1 kHz (what the gripper module reads)
        return self._k("controller/status")

    @property
    def diagnostics(self) -> str:  # ControllerDiagnostics, every 10th tick by default
        return self._k("controller/diagnostics")

    # the simulated person (simbot only)
    @property
    def handover_outcome(self) -> str:  # HandoverOutcome
        return self._k("sim/outcome")

    @property
    def headset_sent(self) -> str:  # HeadsetSent, 1 kHz in lockstep
        return self._k("sim/headset_sent")

    # every service
    def events(self, service: str) -> str:  # Event
        return self._k(f"events/{service}")

    def health(self, service: str) -> str:  # ServiceHealth, ~1 Hz
        return self._k(f"health/{service}")

    def alive(self, service: str) -> str:  # liveliness token
        return self._k(f"alive/{service}")

    @property
    def everything(self) -> str:
        return self._k("**")


# Which message type travels on which key (by property name), for generic tools.
MESSAGE_TYPES: dict[str, type[m.Message]] = {
    "joint_state": m.JointState,
    "torque_command": m.TorqueCommand,
    "gripper_command": m.GripperCommand,
    "gripper_state": m.GripperState,
    "robot_request": m.RobotRequest,
    "robot_info": m.RobotInfo,
    "hand_target": m.HandTarget,
    "object_selection": m.ObjectSelection,
    "hand_skeleton": m.HandSkeleton,
    "alpha": m.Alpha,
    "gripper_module_state": m.GripperModuleState,
    "grasp_preview": m.GraspPreview,
    "control_status": m.ControlStatus,
    "diagnostics": m.ControllerDiagnostics,
    "handover_outcome": m.HandoverOutcome,
    "headset_sent": m.HeadsetSent,
}

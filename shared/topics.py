"""Every topic of the system, declared once with its message type, under one prefix.

The prefix (default "handover/default") names a cell: two robots, or two test runs, with
different prefixes share a network without hearing each other. `TOPICS` is the one table:
publishers, subscribers (shared.node), the recorder's routing and the counters' names
(`received.<topic>`, `rejected.<topic>`) all come from it. `robot/*` keys are the
robot-side contract that simbot and a real Franka driver both implement.

Adding a topic is one row here (and its message in shared.messages).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

from shared import messages as m

DEFAULT_PREFIX = "handover/default"
_PREFIX_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


@dataclass(frozen=True)
class Topic:
    """One stream: its name (the Topics attribute), key under the prefix, message type.

    control: a stream of the 1 kHz loop (no batching, real-time priority).
    per_service: the key ends with the sending service's name (events, health).
    """

    name: str
    suffix: str
    message: type[m.Message]
    rate: str = ""
    control: bool = False
    per_service: bool = False


TOPICS: tuple[Topic, ...] = (
    # robot side (simbot or a real driver)
    Topic("joint_state", "robot/joint_state", m.JointState, "1 kHz", control=True),
    Topic("torque_command", "robot/torque_command", m.TorqueCommand, "1 kHz", control=True),
    Topic("gripper_command", "robot/gripper/command", m.GripperCommand, "on a decision"),
    Topic("gripper_state", "robot/gripper/state", m.GripperState, "100 Hz"),
    Topic("robot_info", "robot/info", m.RobotInfo, "1 Hz"),
    Topic("robot_request", "robot/request", m.RobotRequest, "on request"),
    # hand and targets (the headset bridge, or a scripted target)
    Topic("hand_target", "hand/target", m.HandTarget, "headset rate, 72-90 Hz"),
    Topic("hand_skeleton", "hand/skeleton", m.HandSkeleton, "headset rate"),
    Topic("object_selection", "hand/object", m.ObjectSelection, "on a choice"),
    # gripper module
    Topic("alpha", "gripper_module/alpha", m.Alpha, "1 kHz"),
    Topic("gripper_module_state", "gripper_module/state", m.GripperModuleState, "1 kHz"),
    # controller
    Topic("grasp_preview", "controller/grasp_preview", m.GraspPreview, "every 10th tick"),
    Topic("control_status", "controller/status", m.ControlStatus, "1 kHz"),
    Topic("diagnostics", "controller/diagnostics", m.ControllerDiagnostics,
          "every 10th tick"),
    # the simulated person (simbot only)
    Topic("handover_outcome", "sim/outcome", m.HandoverOutcome, "per handover"),
    Topic("headset_sent", "sim/headset_sent", m.HeadsetSent, "1 kHz in lockstep"),
    Topic("person_hand", "sim/person_hand", m.PersonHand, "1 kHz while following"),
    # every service
    Topic("event", "events", m.Event, "on an event", per_service=True),
    Topic("health", "health", m.ServiceHealth, "1 Hz", per_service=True),
)
BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
# Which message type travels on which topic, for generic tools.
MESSAGE_TYPES: dict[str, type[m.Message]] = {
    t.name: t.message for t in TOPICS if not t.per_service}


def topic(name: str) -> Topic:
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown topic {name!r} (shared.topics.TOPICS lists them)") from None


@dataclass(frozen=True)
class Topics:
    """Key expressions for one cell: `topics.joint_state`, `topics.events("gripper")`."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        if not _PREFIX_RE.fullmatch(self.prefix):
            raise ValueError(
                f"topic prefix {self.prefix!r}: use letters, digits, '_', '-' and '/' "
                "(no wildcards, no leading or trailing '/')"
            )

    def key(self, name: str, service: str = "") -> str:
        """The key of topic `name` (the sending service's, for a per-service topic)."""
        t = topic(name)
        return f"{self.prefix}/{t.suffix}/{service}" if t.per_service \
            else f"{self.prefix}/{t.suffix}"

    def route(self, key: str) -> tuple[Topic, str] | None:
        """The topic a key belongs to, and the sending service for a per-service topic."""
        found = self._route_table.get(key)
        if found is not None:
            return found, ""
        for t in TOPICS:
            if t.per_service:
                head = f"{self.prefix}/{t.suffix}/"
                if key.startswith(head):
                    return t, key[len(head):]
        return None

    @cached_property
    def _route_table(self) -> dict[str, Topic]:
        return {self.key(t.name): t for t in TOPICS if not t.per_service}

    def events(self, service: str) -> str:
        return self.key("event", service)

    def health(self, service: str) -> str:
        return self.key("health", service)

    def alive(self, service: str) -> str:  # a liveliness token, not a topic
        return f"{self.prefix}/alive/{service}"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"


def _key_property(name: str) -> property:
    return property(lambda self: self.key(name), doc=f"the key of {name}")


for _t in TOPICS:  # topics.joint_state, topics.hand_target, ...: one per row of the table
    if not _t.per_service:
        setattr(Topics, _t.name, _key_property(_t.name))

"""The arm during a robot-assisted calibration (headsets.py walks the steps).

While a robot-assisted calibration runs, the arm's TCP is sent to each step's pose as a
HandTarget for the calibration target (which the gripper module never grasps), and the
arm's joint states measure where the TCP is at each pinch. When it ends the arm holds its
last pose, untracked, and the hand's targets go out again.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from services.headset_bridge.hand import IDENTITY_POSE
from services.headset_bridge.headsets import HeadsetCalibration
from shared import clock
from shared import messages as m
from shared.bus import Counters, Inbox
from shared.geometry import matrix_to_pose
from shared.topics import Topics

CALIBRATION_TARGET_PERIOD_S = 0.01


class CalibrationDrive:
    """Sends the arm to the calibration's poses and tells the calibration where it is."""

    def __init__(self, session, topics: Topics, counters: Counters, log: logging.Logger,
                 calibration: HeadsetCalibration, pub_target) -> None:
        self.session, self.topics, self.counters, self.log = session, topics, counters, log
        self.calibration = calibration
        self.pub_target = pub_target
        self.inbox_arm: Inbox | None = None  # joint states, while a calibration runs
        self._target_t = 0.0
        self._pose = IDENTITY_POSE

    def step(self) -> bool:
        """One turn of the bridge's loop: True while a robot-assisted calibration runs
        (the arm holds calibration poses: the hand's targets wait)."""
        pose = self.calibration.robot_pose()
        if pose is None:
            if self.inbox_arm is not None:  # just ended: the arm holds, the hand is next
                self.inbox_arm.close()
                self.inbox_arm = None
                self._publish(tracking=False)
            return False
        self._pose = matrix_to_pose(pose)
        if self.inbox_arm is None:
            self.inbox_arm = Inbox(self.session, self.topics, "joint_state",
                                   self.counters, self.log)
        states = self.inbox_arm.drain()
        if states:
            self.calibration.on_joint_state(states[-1].q, states[-1].gripper_width)
        now = time.monotonic()
        if now - self._target_t >= CALIBRATION_TARGET_PERIOD_S:
            self._target_t = now
            self._publish(tracking=True)
        return True

    def _publish(self, tracking: bool) -> None:
        self.pub_target.put(m.HandTarget(
            stamp=clock.now(), grasp_pose=self._pose, twist=np.zeros(6),
            palm_pose=self._pose, tracking=tracking, object=m.CALIBRATION_TARGET))

    def close(self) -> None:
        if self.inbox_arm is not None:
            self.inbox_arm.close()

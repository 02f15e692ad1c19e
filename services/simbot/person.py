"""The simulated person in simbot: a hand that holds a catalog object and moves, a
headset that watches it, and the HandoverSim judge that watches them both.

`SimulatedPerson.build` makes the robot with the person in its scene. Every tick the
simulator calls `before_step(t)` (the hand moves; the headset datagrams due now come
back, to be sent to the bridge) and `after_step(t)` (contacts judged; the hand lets go
once both finger pads hold the object), with t the time since the robot started (s).
"""

from __future__ import annotations

import numpy as np

from services.simbot.core import SimRobot
from services.simbot.handoversim import Contacts, HandoverJudge, Outcome
from services.simbot.headset import SimulatedHeadset
from services.simbot.human import HandMotion, sample_motion
from services.simbot.model import build_spec
from services.simbot.replay import CapturedHand, CapturedHeadset
from services.simbot.scene import HumanScene, add_human
from shared.capture import Capture
from shared.catalog import CatalogObject, lookup
from shared.geometry import axis_angle_to_matrix, make_pose
from shared.params import SimbotParams

# The person stands in front of the robot and offers the object on an open palm, palm
# up, fingers toward the robot. The headset's calibration anchor sits on the robot base.
PALM_START = make_pose(np.array([0.55, 0.0, 0.30]),
                       np.column_stack([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]))
ANCHOR_IN_HEADSET = make_pose(np.array([1.6, 0.1, -1.3]),
                              axis_angle_to_matrix([0, 0, 1], np.pi))


class SimulatedPerson:
    def __init__(self, robot: SimRobot, obj: CatalogObject, motion: HandMotion,
                 headset: SimulatedHeadset, seed: int = 0,
                 judge: HandoverJudge | None = None) -> None:
        self.robot, self.object, self.motion, self.headset = robot, obj, motion, headset
        self.seed = seed
        self.scene = HumanScene(robot.model, robot.data, robot.ids.robot_bodies)
        self.judge = judge or HandoverJudge()
        self.outcome: Outcome | None = None

    @staticmethod
    def build(params: SimbotParams, object_name: str, motion: str, seed: int,
              palm: np.ndarray = PALM_START) -> SimulatedPerson:
        """The robot and, in its scene, a person holding `object_name`, moving as `motion`
        (services.simbot.human.MOTION_KINDS) drawn from `seed`."""
        obj = lookup(object_name)
        spec = build_spec(params)
        add_human(spec, obj, palm)
        robot = SimRobot(params, spec)
        return SimulatedPerson(robot, obj, sample_motion(motion, palm, seed),
                               SimulatedHeadset(ANCHOR_IN_HEADSET, seed=seed), seed)

    @staticmethod
    def from_capture(params: SimbotParams, capture: Capture) -> SimulatedPerson:
        """The robot and a person whose hand does what a captured headset session saw,
        holding the object the capture names; the headset replays the capture."""
        obj = lookup(capture.object)
        hand = CapturedHand(capture)
        spec = build_spec(params)
        add_human(spec, obj, hand.start_pose)
        robot = SimRobot(params, spec)
        return SimulatedPerson(robot, obj, hand, CapturedHeadset(capture, params.timestep))

    def notify(self, event: str, t: float) -> None:
        """Something the person reacts to (e.g. "gripper_active" for a move after the
        gripper module activates)."""
        self.motion.trigger(event, t)

    def before_step(self, t: float) -> list[bytes]:
        palm, _ = self.motion.pose(t)
        if self.scene.held:
            self.scene.move_hand(palm)
        return self.headset.frames_due(t, palm)

    def after_step(self, t: float) -> Outcome:
        c = self.scene.contacts()
        self.outcome = self.judge.step(Contacts(t, c.left_on_object, c.right_on_object,
                                                c.robot_touches_hand, c.object_height))
        if self.judge.released and self.scene.held:
            self.scene.release()
        return self.outcome

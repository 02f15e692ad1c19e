"""The simulated person in simbot: a hand that holds a catalog object and moves, a
headset that watches it, and the HandoverSim judge that watches them both.

`SimulatedPerson.build` makes the robot with the person in its scene. Every tick the
simulator calls `before_step(t)` (the hand moves; the headset datagrams due now come
back, to be sent to the bridge) and `after_step(t)` (contacts judged; the hand lets go
once both finger pads hold the object), with t the time since the robot started (s).

A cooperative person (`BringParams`, the cooperative profile's user-study conditions C
and D) also watches the gripper: once it has come within `trigger_distance` of the
object's grasp point, the hand brings the object part of the remaining way toward it,
with one minimum-jerk move.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from services.simbot.core import SimRobot
from services.simbot.handoversim import Contacts, HandoverJudge, Outcome
from services.simbot.headset import SimulatedHeadset
from services.simbot.human import HandMotion, Move, sample_motion
from services.simbot.model import TCP_SITE, build_spec
from services.simbot.replay import CapturedHand, CapturedHeadset
from services.simbot.scene import HumanScene, add_human
from shared.capture import Capture
from shared.catalog import CatalogObject, lookup
from shared.geometry import axis_angle_to_matrix, make_pose
from shared.hand_model import OFFERED_PALM
from shared.kinematics import FrankaKinematics, within_reach
from shared.messages import BRING_CLOSER
from shared.params import SimbotParams
from shared.robot import robot_model

# The person stands in front of the robot and offers the object on an open palm, palm
# up, fingers toward the robot. The headset's calibration anchor sits on the robot base.
REAPPEAR_S = 0.5  # after `restart`, the hand comes into the headset's view
CARRY_SLIP_FRACTION = 0.5  # following: fingers closed below this share of the held opening
# hold nothing (the object slipped out of the other simulator's grasp)
PALM_START = OFFERED_PALM
ANCHOR_IN_HEADSET = make_pose(np.array([1.6, 0.1, -1.3]),
                              axis_angle_to_matrix([0, 0, 1], np.pi))


class GraspWithinReach:
    """Whether a palm pose leaves the object where the Panda can grasp it: the grasp pose
    within reach (shared.kinematics.ReachParams), solved from the robot's start joints first.
    The simulated person's moves end only in such poses, as the paper's did (SR 100% in
    every rotation cell): a move that tilts the grasp past what the Panda's joint limits
    allow leaves nothing any controller could grasp (docs/tuning.md, change 8)."""

    def __init__(self, grasp_in_palm: np.ndarray, start_q: np.ndarray,
                 robot: str = "panda") -> None:
        self.grasp_in_palm, self.start_q, self.robot = grasp_in_palm, start_q, robot

    def __call__(self, palm: np.ndarray) -> bool:
        return within_reach(_kinematics(self.robot), palm @ self.grasp_in_palm,
                            [self.start_q])


@functools.cache
def _kinematics(robot: str) -> FrankaKinematics:
    return FrankaKinematics(robot_model(robot))


@dataclass(frozen=True)
class BringParams:
    """A cooperative person: when the gripper's TCP is within trigger_distance (m) of the
    object's grasp point, the hand moves the object `fraction` of the way toward it, in
    `duration` s (minimum jerk). Only after the hand's own scripted moves have ended: a
    person finishes one movement before starting the next. Asked by the gripper module
    to bring the object closer (its approach stalled), the person moves it
    `answer_fraction` of the way toward the TCP, once per request."""

    # The cooperative profile's bring: a part of the gap, once the gripper is near
    # (docs/tuning.md, change 4, compares it with other bring settings).
    trigger_distance: float = 0.30
    fraction: float = 0.3
    duration: float = 0.6
    answer_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not (self.trigger_distance > 0 and 0 < self.fraction <= 1 and self.duration > 0
                and 0 < self.answer_fraction <= 1):
            raise ValueError(f"{self}: trigger_distance > 0, fraction and answer_fraction "
                             "in (0, 1], duration > 0")


class SimulatedPerson:
    def __init__(self, robot: SimRobot, obj: CatalogObject, motion: HandMotion,
                 headset: SimulatedHeadset, seed: int = 0,
                 judge: HandoverJudge | None = None,
                 bring: BringParams | None = None) -> None:
        self.robot, self.object, self.motion, self.headset = robot, obj, motion, headset
        self.seed = seed
        self.scene = HumanScene(robot.model, robot.data, robot.ids.robot_bodies,
                                robot.ids.robot.finger_links)
        self.judge = judge or HandoverJudge()
        self.outcome: Outcome | None = None
        self.bring = bring
        self.brought_at: float | None = None
        self.answered: list[float] = []  # when it brought the object closer, asked to
        self._asked = False
        # Following another simulator's arm (simbot --follow), that simulator's fingers
        # hold the object once the person lets go: here it then goes with the fingers
        # (`_carry`), as long as they stay closed on something.
        self.follows_fingers = False
        self._object_in_tcp: np.ndarray | None = None  # while carried: its pose in the TCP's
        self._carried_width = 0.0  # the fingers' opening when the person let go
        self._grasp_in_palm = obj.grasp_in_palm()
        self._tcp_site = mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
        # Handovers after the first start from t0 (the motion and the judge count from it).
        self.t0 = 0.0
        self.hidden_until = 0.0  # the hand out of the headset's view until then
        self.start_palm: np.ndarray | None = None  # set by build: where a handover starts
        self.palm: np.ndarray | None = None  # the palm's pose at the last step
        self.reachable = None
        self._object_in_palm = np.eye(4)

    @staticmethod
    def build(params: SimbotParams, object_name: str, motion: str, seed: int,
              palm: np.ndarray = PALM_START,
              bring: BringParams | None = None) -> SimulatedPerson:
        """The robot and, in its scene, a person holding `object_name`, moving as `motion`
        (services.simbot.human.MOTION_KINDS) drawn from `seed`; cooperative if `bring`."""
        obj = lookup(object_name)
        spec = build_spec(params)
        add_human(spec, obj, palm)
        robot = SimRobot(params, spec)
        reachable = GraspWithinReach(obj.grasp_in_palm(), np.array(params.start_q),
                                     params.robot)
        person = SimulatedPerson(robot, obj, sample_motion(motion, palm, seed,
                                                           reachable=reachable),
                                 SimulatedHeadset(ANCHOR_IN_HEADSET, seed=seed), seed,
                                 bring=bring)
        person.start_palm, person.reachable = palm, reachable
        person._object_in_palm = np.linalg.inv(palm) @ person.scene.object_pose()
        return person

    def restart(self, t0: float, seed: int) -> None:
        """The next handover, from sim time t0: the object back in the hand at the start
        pose, a new motion of the same kind drawn from `seed`, a new judge."""
        if self.start_palm is None:
            raise ValueError("a person replaying a capture hands over once")
        self.t0, self.seed = t0, seed
        # The person lifts the hand into view again: until then the headset does not see
        # it, so nothing reacts to where the arm and hand were before.
        self.hidden_until = t0 + REAPPEAR_S
        self.motion = sample_motion(self.motion.kind, self.start_palm, seed,
                                    reachable=self.reachable)
        self.judge = HandoverJudge(self.judge.params)
        self.outcome = None
        self.brought_at = None
        self.answered, self._asked = [], False
        self._object_in_tcp = None
        self.scene.regrasp(self.start_palm, self._object_in_palm)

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
        self.motion.trigger(event, t - self.t0)

    def before_step(self, t: float) -> list[bytes]:
        palm = self.palm = self.motion.palm(t - self.t0)
        if self._object_in_tcp is not None:
            self._carry()
        if self.bring is not None and self.brought_at is None and self.scene.held:
            self._maybe_bring(t - self.t0, palm)
        if self.scene.held:
            self.scene.move_hand(palm)
        # The headset's clock goes on; between handovers the hand is out of view.
        return self.headset.frames_due(t, palm, tracked=t >= self.hidden_until)

    def _maybe_bring(self, t: float, palm: np.ndarray) -> None:
        if any(m.start is None or t < m.start + m.duration for m in self.motion.moves):
            return  # still busy with (or waiting for) a scripted move
        gap = self._gap_to_tcp(palm)
        if float(np.linalg.norm(gap)) < self.bring.trigger_distance:
            self.brought_at = t
            self.motion.add_move(Move(self.bring.duration,
                                      translation=self.bring.fraction * gap, start=t))

    def _gap_to_tcp(self, palm: np.ndarray) -> np.ndarray:
        """From the object's grasp point to the gripper's TCP (m, base frame)."""
        grasp = palm @ self._grasp_in_palm
        return self.robot.data.site_xpos[self._tcp_site] - grasp[:3, 3]

    def ask(self, request: str, t: float) -> None:
        """The gripper module's request this tick (GripperModuleState.request): a
        cooperative person asked to bring the object closer does, once per request; the
        authoritative person holds still whatever is asked (the robot does the work)."""
        asked = request == BRING_CLOSER
        if asked and not self._asked and self.bring is not None and self.scene.held:
            now = t - self.t0
            gap = self._gap_to_tcp(self.motion.palm(now))
            self.answered.append(now)
            self.motion.add_move(Move(self.bring.duration,
                                      translation=self.bring.answer_fraction * gap,
                                      start=now))
        self._asked = asked

    def after_step(self, t: float) -> Outcome:
        c = self.scene.contacts()
        reflex = self.robot.reflex
        self.outcome = self.judge.step(Contacts(t - self.t0, c.left_on_object,
                                                c.right_on_object, c.robot_touches_hand,
                                                c.object_height,
                                                None if reflex is None else reflex.reason))
        if self.judge.released and self.scene.held:
            if self.follows_fingers:
                self._object_in_tcp = np.linalg.inv(self._tcp_pose()) @ self.scene.object_pose()
                self._carried_width = self.robot.width
            self.scene.release()
        return self.outcome

    def _tcp_pose(self) -> np.ndarray:
        d, out = self.robot.data, np.eye(4)
        out[:3, :3] = d.site_xmat[self._tcp_site].reshape(3, 3)
        out[:3, 3] = d.site_xpos[self._tcp_site]
        return out

    def _carry(self) -> None:
        """The object where the other simulator's fingers hold it: with the TCP, as it was
        when the person let go; dropped once the fingers close to half that opening (on
        nothing: the object slipped out there)."""
        if self.robot.width < CARRY_SLIP_FRACTION * self._carried_width:
            self._object_in_tcp = None
            return
        self.scene.place_object(self._tcp_pose() @ self._object_in_tcp)

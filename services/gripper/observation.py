"""What the Gripper Control Module sees at one instant (`Observation`), and how it is read
from the messages its hosts receive (`observe`): the gripper service and the in-process
episode alike."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from shared.messages import CALIBRATION_TARGET


class Observation(NamedTuple):
    """What the module sees at time t (s).

    hand_speed: |v_h| (m/s), None while the hand is not tracked (the module then neither
    activates nor closes, and does not reset either). pair_distances: (3,) m, None before
    the controller has a target. The gripper's report: width (m), grasped, whether it is
    idle (its last command finished), and the seq of the last command it accepted.
    joint_limit_torque: the largest |torque| (Nm) of the controller's joint-limit
    springs this tick (0 when every joint is clear of its limits). tau_ext: the robot's
    external torque (Nm, 7) of the same tick (None: not reported): something pressing.
    status_stamp: the stamp of the robot state the pair distances were measured at, and
    report_stamp that of the hand's report (None: not older than t). Pair distances
    measured before the phase began are not acted on: across processes the newest status
    can predate the hand's report that changed the phase (simbot's next handover: the
    fingers reported open, the status still from the arm at the last grasp).
    """

    t: float
    hand_speed: float | None
    pair_distances: np.ndarray | None
    gripper_width: float
    gripper_grasped: bool
    gripper_idle: bool
    gripper_seq: int
    joint_limit_torque: float = 0.0
    calibration: bool = False  # the target is the bridge's calibration pose, no object
    status_stamp: float | None = None
    report_stamp: float | None = None
    object_width: float | None = None  # the held object's grasp width (m), if known
    object_depth: float | None = None  # how far short its grasp may close (m), if known
    tau_ext: np.ndarray | None = None


def observe(t: float, gripper_width: float, status=None, hand_target=None,
            gripper=None, hand_fresh: bool = True,
            objects: Mapping[str, ObjectGrasp] | None = None) -> Observation:
    """What the module sees at t from the messages its hosts receive: the controller's
    ControlStatus (pair distances count only while it tracks the hand), the HandTarget
    (the hand's speed, None while untracked, or while not `hand_fresh`: its sender fell
    silent; the grasp's width and depth it carries, or else the object it names, looked
    up in `objects`) and the hand's
    GripperState (None before its first report: idle, nothing grasped)."""
    speed = None
    if hand_target is not None and hand_target.tracking and hand_fresh:
        v = hand_target.twist
        speed = math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    distances = status.pair_distances if status is not None and status.tracking else None
    return Observation(
        t=t, hand_speed=speed, pair_distances=distances, gripper_width=gripper_width,
        gripper_grasped=bool(gripper is not None and gripper.grasped),
        gripper_idle=gripper is None or gripper.action == "idle",
        gripper_seq=gripper.command_seq if gripper is not None else 0,
        joint_limit_torque=status.joint_limit_torque if status is not None else 0.0,
        tau_ext=status.tau_ext if status is not None else None,
        # (an in-process episode's target names no object: never a calibration)
        calibration=getattr(hand_target, "object", "") == CALIBRATION_TARGET,
        status_stamp=status.stamp if status is not None else None,
        # (an in-process episode's reading carries no stamp: it is this tick's)
        report_stamp=getattr(gripper, "stamp", None),
        **_object_grasp(hand_target, objects))


class ObjectGrasp(NamedTuple):
    """What the module knows of an object's grasp: its width (m) and, for a generated
    grasp, how far short along the approach it may close (m; None: not known)."""

    width: float
    depth: float | None = None


def _object_grasp(hand_target, objects: Mapping[str, ObjectGrasp] | None) -> dict:
    """The grasp the target says (a generated one chosen for the object's pose), else
    the catalog's for the object it names."""
    width = getattr(hand_target, "grasp_width", 0.0)
    if width > 0.0:
        known = ObjectGrasp(width, hand_target.grasp_depth or None)
    else:
        known = None if hand_target is None or objects is None \
            else objects.get(hand_target.object)
    return {} if known is None else {"object_width": known.width,
                                     "object_depth": known.depth}

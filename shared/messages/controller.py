"""The controller's outputs: where it will grasp, its compact view of each tick, and everything
it computed in a tick."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from shared.messages.fields import POSE, STAMP, Array, Count, Flag, Scalar, _vec
from shared.messages.schema import Message

MAX_REPULSORS = 16  # spheres a ControllerDiagnostics carries (shared.params checks it)
MAX_TICK_VALUES = 1024  # a tick's output buffer, as ControllerDiagnostics carries it


class GraspPreview(Message):
    """Where the robot will grasp, for the headset to show.

    grasp_pose: TCP pose the target points define (alpha = 0); heading_pose: the TCP
    pose the gripper is being pulled to now (with the current alpha); alpha (m).
    tracking: false while the controller holds a lost target.
    """

    stamp: float
    grasp_pose: np.ndarray
    heading_pose: np.ndarray
    alpha: float
    tracking: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "grasp_pose": POSE, "heading_pose": POSE, "alpha": Scalar(0.0, 0.5),
        "tracking": Flag(),
    }


class ControlStatus(Message):
    """The controller's compact view of each tick (1 kHz), for the gripper module and the
    tools; ControllerDiagnostics has everything, less often.

    seq: the JointState tick it answers. Per pair (rows left, right, base):
    pair_distances (m) from gripper point to target point (zeros without a target);
    gripper_points, target_points (m; targets offset by alpha). tracking: the hand target
    is tracked (false while the controller holds a lost target). has_target: the
    controller has a target at all. alpha (m): the offset it used. joint_limit_torque
    (Nm): the largest |joint-limit spring torque| of the tick (0 with every joint clear of
    its limits). tau_ext (Nm): the robot's external torque of the state the tick answers
    (JointState.tau_ext: something pressing on the arm). clipped: the torque limiter
    changed the request. compute_us (us): time to compute the tick.
    """

    stamp: float
    seq: int
    pair_distances: np.ndarray
    gripper_points: np.ndarray
    target_points: np.ndarray
    tracking: bool
    has_target: bool
    alpha: float
    joint_limit_torque: float
    tau_ext: np.ndarray
    clipped: bool
    compute_us: float
    VERSION: ClassVar[int] = 2  # 2: tau_ext
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "pair_distances": _vec(3),
        "gripper_points": Array((3, 3)), "target_points": Array((3, 3)), "tracking": Flag(),
        "has_target": Flag(), "alpha": Scalar(0.0, 0.5), "joint_limit_torque": Scalar(0.0),
        "tau_ext": _vec(7), "clipped": Flag(), "compute_us": Scalar(0.0),
    }


class ControllerDiagnostics(Message):
    """Everything the controller computed in one tick, for plots and tests.

    values: the tick's output buffer, laid out by the components' declarations
    (shared.components.tick_layout for n_repulsors spheres and n_tips repelled points:
    every component's forces and torques, the points, the pair distances, the energy, ...;
    `shared.components.diagnostics_layout` reads it); layout: that layout's digest, which
    a reader checks (a controller of another version lays its buffer out otherwise).
    tau: the torques sent (Nm, after the limiter). compute_us: time to compute the tick.
    clipped: the limiter changed the request.
    """

    VERSION: ClassVar[int] = 2  # 1: a field per component's output
    stamp: float
    seq: int
    values: np.ndarray
    n_repulsors: int
    n_tips: int
    layout: int
    tau: np.ndarray
    alpha: float
    compute_us: float
    tracking: bool
    clipped: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "values": Array((-1,), MAX_TICK_VALUES),
        "n_repulsors": Count(), "n_tips": Count(), "layout": Count(), "tau": _vec(7),
        "alpha": Scalar(0.0, 0.5), "compute_us": Scalar(0.0), "tracking": Flag(),
        "clipped": Flag(),
    }

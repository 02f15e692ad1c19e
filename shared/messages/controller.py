"""The controller's outputs: where it will grasp, its compact view of each tick, and everything
it computed in a tick."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from shared.messages.schema import POSE, STAMP, Array, Count, Flag, Message, Scalar, _vec

MAX_REPULSORS = 16  # spheres a ControllerDiagnostics carries (shared.params checks it)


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
    its limits). clipped: the torque limiter changed the request. compute_us (us): time to
    compute the tick.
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
    clipped: bool
    compute_us: float
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "pair_distances": _vec(3),
        "gripper_points": Array((3, 3)), "target_points": Array((3, 3)), "tracking": Flag(),
        "has_target": Flag(), "alpha": Scalar(0.0, 0.5), "joint_limit_torque": Scalar(0.0),
        "clipped": Flag(), "compute_us": Scalar(0.0),
    }


class ControllerDiagnostics(Message):
    """Everything the controller computed in one tick, for plots and tests.

    Per pair (rows left, right, base): pair_distances (m); spring_main, spring_snap, damper:
    forces on the gripper points (N). repulsor_forces: total force of each sphere (N),
    repulsor_centres (m). gripper_points, target_points (offset by alpha) (m).
    Joint torques (Nm): joint_damping, joint_limit, gravity, tau_request (before the
    limiter), tau (sent). energy: stored virtual energy (J). compute_us: time to compute
    the tick. clipped: the limiter changed the request.
    """

    stamp: float
    seq: int
    pair_distances: np.ndarray
    spring_main: np.ndarray
    spring_snap: np.ndarray
    damper: np.ndarray
    repulsor_forces: np.ndarray
    repulsor_centres: np.ndarray
    gripper_points: np.ndarray
    target_points: np.ndarray
    joint_damping: np.ndarray
    joint_limit: np.ndarray
    gravity: np.ndarray
    tau_request: np.ndarray
    tau: np.ndarray
    energy: float
    alpha: float
    compute_us: float
    tracking: bool
    clipped: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "pair_distances": _vec(3),
        "spring_main": Array((3, 3)), "spring_snap": Array((3, 3)), "damper": Array((3, 3)),
        "repulsor_forces": Array((-1, 3), MAX_REPULSORS),
        "repulsor_centres": Array((-1, 3), MAX_REPULSORS),
        "gripper_points": Array((3, 3)), "target_points": Array((3, 3)),
        "joint_damping": _vec(7), "joint_limit": _vec(7), "gravity": _vec(7),
        "tau_request": _vec(7), "tau": _vec(7), "energy": Scalar(), "alpha": Scalar(0.0, 0.5),
        "compute_us": Scalar(0.0), "tracking": Flag(), "clipped": Flag(),
    }

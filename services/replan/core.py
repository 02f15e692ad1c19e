"""The re-planning baseline, in the style of Yang et al. 2021 (reactive handovers).

Instead of a virtual mechanism, the robot re-plans every 0.1 s toward the latest grasp
pose: first to a pre-grasp 0.2 m short of it along its approach (z) axis, then in to the
grasp pose, then it closes the fingers itself. Each plan is a resolved-rate step (damped
least squares on the TCP Jacobian, the TCP speed capped, every joint within the Franka
velocity limits, a null-space pull toward a rest posture), held until the next plan. The
planned joint trajectory becomes torques by joint impedance plus gravity; the caller
sends them through the same TorqueLimiter as the VMC torques.

Pure: `step` takes one tick's robot state, the latest grasp pose and the gripper's
report, and returns the torque request and, at most once per stage, a gripper command.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from shared.geometry import rotation_angle, rotation_vector
from shared.grasp import HALF_TURN_Z, grasp_tilt, offset_grasp, swap_fingers, tilted
from shared.kinematics import FrankaKinematics
from shared.params import ReplanParams
from shared.robot import PANDA_LIMITS, READY_Q, FrankaLimits


class Stage(str, enum.Enum):
    PREGRASP = "pregrasp"  # heading for the pose 0.2 m short of the grasp
    APPROACH = "approach"  # moving in along the approach axis
    CLOSING = "closing"  # at the grasp pose, fingers closing
    HOLD = "hold"  # object held: stop re-planning


@dataclass(frozen=True)
class ReplanOutput:
    """Torque request (Nm, gravity included), the planned joint position and velocity
    (rad, rad/s), the stage, a gripper command ("grasp", "open" or None), whether this
    tick re-planned, and the TCP pose (4x4, base frame)."""

    tau_request: np.ndarray
    q_des: np.ndarray
    dq_des: np.ndarray
    stage: Stage
    gripper: str | None
    replanned: bool
    tcp: np.ndarray


def pose_error(tcp: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(6,) twist that takes tcp to goal: position error (m), rotation vector (rad), base
    frame."""
    return np.concatenate((goal[:3, 3] - tcp[:3, 3],
                           rotation_vector(goal[:3, :3] @ tcp[:3, :3].T)))


def resolved_rate(jac: np.ndarray, twist: np.ndarray, lam: float,
                  null_velocity: np.ndarray | None = None) -> np.ndarray:
    """Joint velocities (7,) for a TCP twist (6,): damped least squares, plus a joint
    velocity projected into the Jacobian's null space."""
    jjt = jac @ jac.T + lam * lam * np.eye(6)
    dq = jac.T @ np.linalg.solve(jjt, twist)
    if null_velocity is not None:
        pinv = jac.T @ np.linalg.inv(jjt)
        dq = dq + null_velocity - pinv @ (jac @ null_velocity)
    return dq


def cap_twist(twist: np.ndarray, max_speed: float, max_rotation_speed: float) -> np.ndarray:
    """Scale a twist down (keeping its direction) so that |v| <= max_speed and
    |w| <= max_rotation_speed."""
    v, w = np.linalg.norm(twist[:3]), np.linalg.norm(twist[3:])
    scale = min(1.0, max_speed / max(v, 1e-12), max_rotation_speed / max(w, 1e-12))
    return twist * scale


def cap_joint_velocity(dq: np.ndarray, dq_max: np.ndarray) -> np.ndarray:
    """Scale joint velocities down uniformly (the path stays the same) to |dq_i| <= dq_max_i."""
    ratio = float(np.max(np.abs(dq) / dq_max))
    return dq / ratio if ratio > 1.0 else dq


class ReplanController:
    """The baseline's planner and joint impedance, one 1 kHz tick at a time."""

    def __init__(self, params: ReplanParams, kinematics: FrankaKinematics | None = None,
                 limits: FrankaLimits = PANDA_LIMITS, rest_q: np.ndarray = READY_Q,
                 tick_s: float = 0.001) -> None:
        self.params, self.tick_s = params, tick_s
        self.kin = kinematics or FrankaKinematics()
        q_min, q_max, dq_max, _ = limits.arrays()
        margin = 0.05  # rad: plans stop short of the joint limits
        self.q_lo, self.q_hi = q_min + margin, q_max - margin
        self.dq_cap = params.velocity_fraction * dq_max
        self.rest_q = np.asarray(rest_q, dtype=float)
        self.kp, self.kd = np.array(params.stiffness), np.array(params.damping)
        self.stage = Stage.PREGRASP
        self.q_des: np.ndarray | None = None
        self.dq_plan = np.zeros(7)
        self.next_plan = 0.0
        self.plan_times: list[float] = []
        self._best = (math.inf, 0.0)  # (closest distance to the pre-grasp so far, when)
        self.swapped: bool | None = None  # the finger order in use (symmetric_grasp)
        self.tilt = 0.0  # rad, the tilt of the last plan's grasp (grasp_tilt)

    def oriented(self, grasp: np.ndarray) -> np.ndarray:
        """The grasp in the finger order and tilt in use (the catalog's, unless swapped or
        tilted)."""
        grasp = grasp @ HALF_TURN_Z if self.swapped else grasp
        return tilted(grasp, self.tilt) if self.tilt else grasp

    def goal(self, grasp: np.ndarray) -> np.ndarray:
        """The pose the current stage heads to."""
        if self.stage is Stage.PREGRASP:
            return offset_grasp(grasp, self.params.pregrasp_distance)
        return grasp

    def _plan(self, t: float, q: np.ndarray, tcp: np.ndarray, jac: np.ndarray,
              grasp: np.ndarray, tilt_limit: float) -> str | None:
        """Re-plan from the latest grasp pose; returns a gripper command on a stage change."""
        p = self.params
        self.plan_times.append(t)
        command = None
        if p.symmetric_grasp:
            self.swapped = swap_fingers(float(q[6]), tcp[:3, :3], grasp[:3, :3],
                                        self.swapped)
        self.tilt = 0.0
        grasp = self.oriented(grasp)  # the finger order in use, untilted
        if p.grasp_tilt and tilt_limit > 0.0:
            self.tilt = grasp_tilt(tcp[:3, :3], grasp[:3, :3], tilt_limit)
            grasp = tilted(grasp, self.tilt)
        goal = self.goal(grasp)
        error = pose_error(tcp, goal)
        distance = float(np.linalg.norm(error[:3]))
        angle = math.degrees(rotation_angle(goal[:3, :3] @ tcp[:3, :3].T))
        if self.stage is Stage.PREGRASP and distance < self._best[0] - 0.005:
            self._best = (distance, t)
        # A pre-grasp 0.2 m back along a tilted approach axis can lie out of reach: when
        # the arm makes no progress toward it for stall_s, it moves in from where it is.
        stalled = t - self._best[1] > p.stall_s and angle < p.pregrasp_angle_deg
        if self.stage is Stage.PREGRASP and (stalled or (
                distance < p.pregrasp_tolerance and angle < p.pregrasp_angle_deg)):
            self.stage = Stage.APPROACH
            error = pose_error(tcp, self.goal(grasp))
        elif self.stage is Stage.APPROACH and distance < p.grasp_tolerance \
                and angle < p.grasp_angle_deg:
            self.stage, command = Stage.CLOSING, "grasp"
        speed = p.max_speed if self.stage is Stage.PREGRASP else p.approach_speed
        twist = cap_twist(p.gain * error, speed, p.max_rotation_speed)
        null = p.nullspace_gain * (self.rest_q - q)
        dq = resolved_rate(jac, twist, p.dls_lambda, null)
        self.dq_plan = cap_joint_velocity(dq, self.dq_cap)
        return command

    def step(self, t: float, q: np.ndarray, dq: np.ndarray, width: float,
             grasp: np.ndarray | None, gripper_grasped: bool = False,
             gripper_idle: bool = True, tilt_limit: float = 0.0) -> ReplanOutput:
        """One tick at time t (s): joints q (rad), dq (rad/s), opening width (m), the
        latest grasp pose (4x4, None before the first target), the gripper's report and
        how far the held object's grasp may tilt (rad, HandTarget.grasp_tilt)."""
        tcp, jac, gravity = self.kin.update(q, width)
        if self.q_des is None:
            self.q_des = q.copy()
        command, replanned = None, False
        if self.stage is Stage.CLOSING and gripper_grasped:
            self.stage, self.dq_plan = Stage.HOLD, np.zeros(7)
        elif self.stage is Stage.CLOSING and gripper_idle:
            # The fingers closed on nothing: open and start again from the pre-grasp.
            self.stage, command = Stage.PREGRASP, "open"
            self._best = (math.inf, t)
        if grasp is not None and self.stage is not Stage.HOLD and t >= self.next_plan - 1e-9:
            command = self._plan(t, q, tcp, jac, grasp, tilt_limit) or command
            self.next_plan = t + self.params.replan_period_s
            replanned = True
        if grasp is None:
            self.dq_plan = np.zeros(7)
        # Integrate the plan; keep the set-point within reach of the arm so that a blocked
        # arm does not wind the impedance up.
        q_des = np.minimum(np.maximum(self.q_des + self.dq_plan * self.tick_s, self.q_lo),
                           self.q_hi)
        self.q_des = np.minimum(np.maximum(q_des, q - 0.1), q + 0.1)
        tau = self.kp * (self.q_des - q) + self.kd * (self.dq_plan - dq) + gravity
        return ReplanOutput(tau, self.q_des.copy(), self.dq_plan.copy(), self.stage, command,
                            replanned, tcp)

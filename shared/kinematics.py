"""The arm's kinematics on pinocchio: the TCP pose, its Jacobian and the gravity torques
(`FrankaKinematics`), and whether a TCP pose is within the arm's reach (`within_reach`,
damped least squares inside the joint limits)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.robot import FRANKA_HAND, N_ARM_JOINTS, PANDA, RobotModel


class FrankaKinematics:
    """Pinocchio model of a Franka arm with its hand (9 joints: 7 arm + 2 fingers); the
    Panda unless `robot` names another model.

    `update(q, width)` computes, for arm joints q (rad) and an opening width (m), the TCP
    pose in the base frame, the 6x7 TCP Jacobian in the base-aligned frame at the TCP
    (rows: linear, angular) and the gravity torques of the 7 arm joints (Nm). The fingers
    enter only through their mass.
    """

    def __init__(self, robot: RobotModel = PANDA) -> None:
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.model = pin.buildModelFromUrdf(str(robot.urdf_path()))
        self.data = self.model.createData()
        self.tcp_frame = self.model.getFrameId(robot.tcp_frame)
        if self.tcp_frame >= self.model.nframes:
            raise ValueError(f"frame {robot.tcp_frame} missing from the {robot.name} URDF")
        self._q = np.zeros(self.model.nq)
        self._zero_v = np.zeros(self.model.nv)
        self._rf = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def _config(self, q: np.ndarray, width: float) -> np.ndarray:
        self._q[:N_ARM_JOINTS] = q
        self._q[N_ARM_JOINTS:] = 0.5 * width
        return self._q

    def update(self, q: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(TCP pose 4x4, TCP Jacobian 6x7, gravity torques (7,)) at (q, width)."""
        tcp, jac, gravity = self.compute(q, width)
        return tcp.copy(), jac[:, :N_ARM_JOINTS].copy(), gravity[:N_ARM_JOINTS].copy()

    def compute(self, q: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As `update`, without the copies, for the 1 kHz tick: the Jacobian (6, 9) and
        gravity (9,) of every joint, fingers last; the arrays are valid until the next
        call."""
        pin = self._pin
        qf = self._config(q, width)
        jac = pin.computeFrameJacobian(self.model, self.data, qf, self.tcp_frame, self._rf)
        gravity = pin.computeGeneralizedGravity(self.model, self.data, qf)
        return self.data.oMf[self.tcp_frame].homogeneous, jac, gravity

    def tcp_pose(self, q: np.ndarray, width: float = FRANKA_HAND.max_width) -> np.ndarray:
        """TCP pose (4x4, base frame) at arm joints q."""
        pin = self._pin
        qf = self._config(q, width)
        pin.framesForwardKinematics(self.model, self.data, qf)
        return self.data.oMf[self.tcp_frame].homogeneous.copy()


@dataclass(frozen=True)
class ReachParams:
    """When a TCP pose counts as within the Panda's reach: an inverse-kinematics solution
    with every joint at least `joint_margin` rad inside its limits, within `position_tol`
    m and `rotation_tol` rad of the pose. Damped least squares (damping `damping`) from
    each start in turn, at most `iterations` steps each."""

    # Loose enough for a local solver near the joint limits, tight enough for the
    # fingers' 1.5 cm of slack: the unreachable poses seen were 2-7 cm off.
    joint_margin: float = 0.05
    position_tol: float = 0.01
    rotation_tol: float = 0.087  # 5 degrees
    iterations: int = 200
    damping: float = 1e-4
    restarts: int = 6  # extra start poses drawn (a fixed seed) after the given ones


def reach_error(kin: FrankaKinematics, goal: np.ndarray, q0: np.ndarray,
                params: ReachParams = ReachParams()) -> tuple[float, float, np.ndarray]:
    """(position error m, rotation error rad, joints) where the solver, started from
    joints `q0` and kept inside the limits less the margin, ends: within the tolerances,
    or after `iterations` steps toward `goal` (TCP pose 4x4, base frame)."""
    pin = kin._pin
    lo = np.array(kin.robot.limits.q_min) + params.joint_margin
    hi = np.array(kin.robot.limits.q_max) - params.joint_margin
    q = np.clip(np.asarray(q0, dtype=float), lo, hi)
    eye = params.damping * np.eye(6)
    for step in range(params.iterations + 1):
        tcp, jac, _ = kin.update(q, FRANKA_HAND.max_width)
        error = np.concatenate([goal[:3, 3] - tcp[:3, 3],
                                pin.log3(goal[:3, :3] @ tcp[:3, :3].T)])
        p_err, r_err = float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:]))
        if (p_err < params.position_tol and r_err < params.rotation_tol) \
                or step == params.iterations:
            break
        q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + eye, error), lo, hi)
    return p_err, r_err, q


def within_reach(kin: FrankaKinematics, goal: np.ndarray, starts: list[np.ndarray],
                 params: ReachParams = ReachParams()) -> bool:
    """Whether `goal` (TCP pose) is within the Panda's reach (ReachParams), trying each of
    `starts` and then `params.restarts` fixed random poses: a local solver, so more
    starts make "out of reach" more certain."""
    rng = np.random.default_rng(0)
    lo, hi = np.array(kin.robot.limits.q_min), np.array(kin.robot.limits.q_max)
    extra = [rng.uniform(lo, hi) for _ in range(params.restarts)]
    for q0 in list(starts) + extra:
        p_err, r_err, _ = reach_error(kin, goal, q0, params)
        if p_err < params.position_tol and r_err < params.rotation_tol:
            return True
    return False

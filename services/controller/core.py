"""The VMC interaction layer as a pure function of one tick (Section III-A/B).

No Zenoh, no clocks: `VmcController.step` takes the robot state and the latest target and
returns the requested joint torques with everything it computed. `TorqueLimiter` is the
single exit every torque passes through before it leaves the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.controller.components import (
    _EPS,
    GaussianRepulsor,
    JointCoulombDamper,
    JointLimitSpring,
    SaturatedSpring,
    VariableDamper,
    norms,
)
from shared.geometry import cross, pose_to_matrix, quat_to_matrix, unit
from shared.params import ControllerParams, RepulsorParams
from shared.robot import (
    HALF_TURN_Z,
    PANDA_LIMITS,
    FrankaLimits,
    PandaKinematics,
    fingertip_offsets,
    offset_grasp,
    swap_fingers,
    virtual_link_offsets,
)


@dataclass(frozen=True)
class Target:
    """The latest target, base frame: the grasp pose (4x4 TCP pose that the held object's
    catalog entry defines), its twist (6,: linear m/s, angular rad/s), the palm position
    (3,) and rotation (3, 3)."""

    grasp: np.ndarray
    twist: np.ndarray
    palm_position: np.ndarray
    palm_rotation: np.ndarray

    @staticmethod
    def from_wire(grasp_pose: np.ndarray, twist: np.ndarray, palm_pose: np.ndarray) -> Target:
        return Target(pose_to_matrix(grasp_pose), np.asarray(twist),
                      np.asarray(palm_pose[:3]), quat_to_matrix(palm_pose[3:]))


@dataclass(frozen=True)
class TickInput:
    """Robot state (rad, rad/s), gripper width (m), the target (None before the first),
    whether it is tracked, the offset alpha (m), whether to add gravity torques, and the
    gripper module's sideways shift (m) along the finger travel."""

    q: np.ndarray
    dq: np.ndarray
    width: float
    target: Target | None
    tracking: bool
    alpha: float
    add_gravity: bool
    shift: float = 0.0


@dataclass(frozen=True)
class TickOutput:
    """Requested torques (Nm) and their parts; forces (N) on the gripper points; the
    distances (m) of the gripper-target pairs (zeros before the first target)."""

    tau_request: np.ndarray
    gravity: np.ndarray
    joint_damping: np.ndarray
    joint_limit: np.ndarray
    spring_main: np.ndarray
    spring_snap: np.ndarray
    damper: np.ndarray
    repulsor_forces: np.ndarray
    repulsor_centres: np.ndarray
    gripper_points: np.ndarray
    target_points: np.ndarray
    tips: np.ndarray
    tcp: np.ndarray
    pair_distances: np.ndarray
    grasp: np.ndarray | None = None  # the grasp pulled toward, in the finger order used


@dataclass(frozen=True)
class TickSummary:
    """Pair distances (m), stored virtual energy (J), and the grasp-pose preview: the
    grasp pose the target points define and the pose the gripper heads to (4x4, None
    before the first target)."""

    pair_distances: np.ndarray
    energy: float
    grasp_pose: np.ndarray | None
    heading_pose: np.ndarray | None


def add_gravity(mode: str, robot_adds_gravity: bool) -> tuple[bool, bool]:
    """(add gravity torques?, is the setting in conflict with the robot?).

    "auto": add them iff the robot does not compensate gravity itself; "off": never;
    "on": yes, except that gravity is never added twice (it would fling a real arm up),
    which is reported as a conflict instead.
    """
    if mode == "on" and robot_adds_gravity:
        return False, True
    return mode == "on" or (mode == "auto" and not robot_adds_gravity), False


def repulsor_centre(params: RepulsorParams, palm_position: np.ndarray,
                    palm_rotation: np.ndarray) -> np.ndarray:
    """Centre of a repulsive sphere gamma (m) from the palm (Section III-A, Auxiliary)."""
    if params.placement == "toward_robot":
        direction = -palm_position.copy()
        direction[2] = 0.0
        n = np.linalg.norm(direction)
        direction = direction / n if n > 1e-6 else np.array([-1.0, 0.0, 0.0])
    else:
        axis = np.asarray(params.axis)
        direction = palm_rotation @ unit(axis)
    return palm_position + params.gamma * direction


class VmcController:
    """The Main and Auxiliary Controller Modules plus joint-space safety components.

    tau = sum_i J_i^T F_i over the three gripper-target pairs (two saturated springs and
    one variable damper each) and the repulsive spheres acting on the finger pads, plus
    Coulomb-like joint damping, joint-limit dead-zone springs and, if asked, gravity.
    """

    def __init__(self, params: ControllerParams, kinematics: PandaKinematics | None = None,
                 limits: FrankaLimits = PANDA_LIMITS) -> None:
        self.params = params
        self.kin = kinematics or PandaKinematics()
        self.spring_main = SaturatedSpring(params.spring_main)
        self.spring_snap = SaturatedSpring(params.spring_snap)
        self.damper = VariableDamper(params.damper)
        self.repulsors = [GaussianRepulsor(r) for r in params.repulsors]
        self.joint_damper = JointCoulombDamper(params.joint_damping)
        q_min, q_max, _, _ = limits.arrays()
        self.joint_limit = JointLimitSpring(params.joint_limits, q_min, q_max)
        self._link_offsets = virtual_link_offsets(params.link_length, params.base_offset)
        self._repelled = np.array(params.repelled_points, dtype=float).reshape(-1, 3)
        self._tips_width: float | None = -1.0
        self._offsets: tuple[np.ndarray, int] = (np.zeros((0, 3)), 0)
        self._target_key: tuple | None = None
        self._target_ref: Target | None = None
        self._target_values: tuple = ()
        self._target_lever = np.zeros((3, 3))
        self._target_offset = (0.0, 0.0)  # (alpha, shift) the target points were placed at
        # The finger order (symmetric_grasp): the target it was chosen for, the choice
        # (None before the first), and that target with the grasp turned if swapped.
        self._order_source: Target | None = None
        self._swapped: bool | None = None
        self._oriented: Target | None = None

    def reset_grasp(self) -> None:
        """Forget the finger order (a new session: the next target chooses afresh)."""
        self._order_source, self._swapped, self._oriented = None, None, None

    def _orient(self, target: Target, q: np.ndarray, tcp: np.ndarray) -> Target:
        """The target with its grasp in the finger order to use (symmetric_grasp), chosen
        once per target (the headset's rate) and kept between targets."""
        if not self.params.symmetric_grasp:
            return target
        if target is not self._order_source:
            self._swapped, self._oriented = self._ordered(target, q, tcp)
            self._order_source = target
        return self._oriented

    def _ordered(self, target: Target, q: np.ndarray, tcp: np.ndarray) -> tuple[bool, Target]:
        """(swapped, the target in that order) for the arm at q, TCP pose tcp."""
        swapped = swap_fingers(float(q[6]), tcp[:3, :3], target.grasp[:3, :3], self._swapped)
        return swapped, replace(target, grasp=target.grasp @ HALF_TURN_Z) if swapped else target

    def virtual_energy(self, q: np.ndarray, width: float, target: Target, alpha: float,
                       shift: float = 0.0) -> float:
        """Stored energy (J) of every spring and repulsor at joints q for this target."""
        tcp = self.kin.tcp_pose(q, width)
        if self.params.symmetric_grasp:  # the order step() would choose, not stored
            _, target = self._ordered(target, q, tcp)
        gripper = _points(tcp, self._link_offsets)
        targets = _points(offset_grasp(target.grasp, alpha, shift), self._link_offsets)
        tips = _points(tcp, self._tip_offsets(width))
        return self._energy(q, gripper, targets, tips, target, alpha)

    def _energy(self, q: np.ndarray, gripper: np.ndarray, targets: np.ndarray,
                tips: np.ndarray, target: Target, alpha: float) -> float:
        p = targets - gripper
        e = float(self.spring_main.energy(p).sum() + self.spring_snap.energy(p).sum())
        fade = self._fade(alpha)
        for params, rep in zip(self.params.repulsors, self.repulsors):
            centre = repulsor_centre(params, target.palm_position, target.palm_rotation)
            e += fade * float(rep.energy(tips - centre).sum())
        return e + self.joint_limit.energy(q)

    def _fade(self, alpha: float) -> float:
        """The repulsors' scale: 1, or alpha / alpha (open) with repulsor_fade."""
        if not self.params.repulsor_fade or self.params.alpha <= 0.0:
            return 1.0
        return min(max(alpha / self.params.alpha, 0.0), 1.0)

    def step(self, inp: TickInput) -> TickOutput:
        """Torques for one tick. Only what the torque needs is computed here; `summarize`
        adds the stored energy and the grasp-pose preview after the command is out."""
        tcp, jac, gravity = self.kin.update(inp.q, inp.width)
        # Every point the forces act on, placed with one product: the gripper points, then
        # the repelled points once per repulsor (the levers of the wrench, in its order).
        offsets, n_tips = self._point_offsets(inp.width)
        levers = offsets @ tcp[:3, :3].T
        points = tcp[:3, 3] + levers
        lever, gripper = levers[:3], points[:3]
        tips = points[3:3 + n_tips]

        target = None if inp.target is None else self._orient(inp.target, inp.q, tcp)
        if target is None:
            n_rep = len(self.repulsors)
            f_main = f_snap = f_damp = _ZEROS33
            rep_forces, rep_centres = np.zeros((n_rep, 3)), np.zeros((n_rep, 3))
            targets = gripper
            r = _ZEROS3
            tau_vmc = _ZEROS7
        else:
            targets, v_target, rep_centres = self._target_side(target, inp.alpha,
                                                               inp.tracking, inp.shift)
            twist = jac @ inp.dq  # (v, w) of the TCP, base-aligned
            p = targets - gripper
            r = norms(p)
            f_main, f_snap, f_damp, f_pairs = self._pair_forces(p, r, twist, lever, v_target,
                                                                inp.tracking)
            forces = f_pairs
            rep_forces = np.empty((len(self.repulsors), 3))
            fade = self._fade(inp.alpha)
            for i, rep in enumerate(self.repulsors):
                f_tips = rep.force(tips - rep_centres[i])
                if fade != 1.0:
                    f_tips = fade * f_tips
                rep_forces[i] = f_tips.sum(axis=0)
                forces = forces + f_tips.tolist()
            # tau = sum_i J_i^T F_i, gathered as one wrench at the TCP:
            # J_i = Jv - [r_i]x Jw, so the wrench is (sum F_i, sum r_i x F_i).
            wrench = np.array(_wrench(levers[:len(forces)].tolist(), forces))
            tau_vmc = jac.T @ wrench

        tau_damp = self.joint_damper.torque(inp.q, inp.dq)
        tau = tau_vmc + tau_damp
        if self.joint_limit.inside(inp.q):
            tau_limit = self.joint_limit.zero_torque  # adding its -0.0s changes no bit
        else:
            tau_limit = self.joint_limit.torque(inp.q)
            tau = tau + tau_limit
        if inp.add_gravity:
            tau = tau + gravity
        return TickOutput(
            tau_request=tau, gravity=gravity, joint_damping=tau_damp, joint_limit=tau_limit,
            spring_main=f_main, spring_snap=f_snap, damper=f_damp,
            repulsor_forces=rep_forces, repulsor_centres=rep_centres, gripper_points=gripper,
            target_points=targets, tips=tips, tcp=tcp, pair_distances=r,
            grasp=None if target is None else target.grasp,
        )

    def _pair_forces(self, p: np.ndarray, r: np.ndarray, twist: np.ndarray,
                     lever: np.ndarray, v_target: np.ndarray, tracking: bool
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
        """The two springs' and the damper's forces on the three pairs ((3, 3) each), and
        their sum per pair (rows, as lists), for displacements p, distances r and the
        TCP twist.

        Written out on Python floats, three pairs at a time: the same operations in the
        same order as SaturatedSpring.scale, VariableDamper.coefficient and the array
        expressions over them, with one np.tanh for all three components, so the same
        bits; about twenty array operations on 3-vectors cost several times more.
        """
        main, snap, damper = self.spring_main, self.spring_snap, self.damper
        rs = r.tolist()
        springs = [s for s in (main, snap) if s.fmax]  # fmax = 0: the spring is off
        args = [s.k * x / s.fmax for s in springs for x in rs]
        args += [damper.beta * x for x in rs]
        th = np.tanh(args).tolist()
        scales = [[s.fmax * t / max(x, _EPS) for t, x in zip(th[3 * i:3 * i + 3], rs)]
                  for i, s in enumerate(springs)]
        coefficients = [damper.c1 + damper.c2 * t for t in th[-3:]]
        v0, v1, v2, w0, w1, w2 = twist.tolist()
        lost = None if tracking else self.params.lost_damping
        rows_main, rows_snap, rows_damp, rows_pair = [], [], [], []
        for i, ((px, py, pz), (x, y, z), (tx, ty, tz)) in enumerate(
                zip(p.tolist(), lever.tolist(), v_target.tolist())):
            s_main = scales[0][i] if main.fmax else 0.0
            fm = [px * s_main, py * s_main, pz * s_main]
            # The gripper point's velocity: v + w x lever (as shared.geometry.cross).
            gx, gy, gz = v0 + (w1 * z - w2 * y), v1 + (w2 * x - w0 * z), v2 + (w0 * y - w1 * x)
            c = coefficients[i]
            fd = [(tx - gx) * c, (ty - gy) * c, (tz - gz) * c]
            if lost is not None:
                # Tracking lost: hold the last target, and damp the gripper harder.
                fd = [fd[0] - lost * gx, fd[1] - lost * gy, fd[2] - lost * gz]
            if snap.fmax:  # off in the cooperative profile
                s_snap = scales[-1][i]
                fs = [px * s_snap, py * s_snap, pz * s_snap]
                pair = [fm[0] + fs[0], fm[1] + fs[1], fm[2] + fs[2]]
                rows_snap.append(fs)
            else:
                pair = fm
            rows_main.append(fm)
            rows_damp.append(fd)
            rows_pair.append([pair[0] + fd[0], pair[1] + fd[1], pair[2] + fd[2]])
        f_snap = np.array(rows_snap) if snap.fmax else _ZEROS33
        return np.array(rows_main), f_snap, np.array(rows_damp), rows_pair

    def _tip_offsets(self, width: float) -> np.ndarray:
        """The points the repulsors push (TCP frame): the finger pads (if repel_pads), then
        repelled_points."""
        pads = fingertip_offsets(width) if self.params.repel_pads else np.zeros((0, 3))
        return np.vstack((pads, self._repelled))

    def _point_offsets(self, width: float) -> tuple[np.ndarray, int]:
        """(offsets, n): the gripper points, the n points the repulsors push, and these
        again for every further repulsor (TCP frame); they change with the width only if
        the pads are pushed."""
        key = width if self.params.repel_pads else None  # without pads: the same every tick
        if key != self._tips_width:
            self._tips_width = key
            tips = self._tip_offsets(width)
            repeats = max(len(self.repulsors), 1)
            self._offsets = np.vstack([self._link_offsets] + [tips] * repeats), len(tips)
        return self._offsets

    def _target_side(self, target: Target, alpha: float, tracking: bool,
                     shift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Target points (offset by alpha), their velocities, and the repulsor centres.

        They depend on the target, which changes at the headset's rate (~90 Hz), not at
        1 kHz: the levers, velocities and centres are computed once per (target,
        tracking). While the gripper module is active alpha changes every tick, but the
        offsets (alpha, and the module's sideways shift) only move the points along the
        grasp's axes: only that is redone.
        """
        key = (id(target), tracking)
        if self._target_key != key or self._target_ref is not target:
            lever = self._link_offsets @ target.grasp[:3, :3].T
            if tracking:
                velocities = target.twist[:3] + cross(target.twist[3:], lever)
            else:
                velocities = _ZEROS33
            centres = np.array([
                repulsor_centre(params, target.palm_position, target.palm_rotation)
                for params in self.params.repulsors
            ]).reshape(-1, 3)
            self._target_key, self._target_ref = key, target
            self._target_lever = lever
            self._target_values = (None, velocities, centres)
        points, velocities, centres = self._target_values
        if points is None or (alpha, shift) != self._target_offset:
            # As offset_grasp(target.grasp, alpha, shift)[:3, 3] + lever, without the 4x4
            # copy.
            grasp = target.grasp
            origin = grasp[:3, 3] - alpha * grasp[:3, 2]
            if shift:
                origin = origin + shift * grasp[:3, 1]
            points = origin + self._target_lever
            self._target_offset = (alpha, shift)
            self._target_values = (points, velocities, centres)
        return self._target_values

    def summarize(self, inp: TickInput, out: TickOutput) -> TickSummary:
        """Pair distances, stored virtual energy and the grasp-pose preview of a tick."""
        distances = out.pair_distances
        if inp.target is None:
            return TickSummary(distances, self.joint_limit.energy(inp.q), None, None)
        energy = self._energy(inp.q, out.gripper_points, out.target_points, out.tips,
                              inp.target, inp.alpha)
        return TickSummary(distances, energy, out.grasp,
                           offset_grasp(out.grasp, inp.alpha, inp.shift))


_ZEROS33 = np.zeros((3, 3))
_ZEROS33.flags.writeable = False
_ZEROS7 = np.zeros(7)
_ZEROS7.flags.writeable = False
_ZEROS3 = np.zeros(3)
_ZEROS3.flags.writeable = False


def _wrench(levers: list, forces: list) -> list[float]:
    """(sum F_n, sum r_n x F_n) of forces F_n at levers r_n (rows of 3 floats): the sums
    in the order of forces.sum(axis=0) and shared.geometry.sum_of_cross (which adds the
    products of each row in turn), so the same bits, without two array calls."""
    f0 = f1 = f2 = m0 = m1 = m2 = 0.0  # both sums start from +0.0, as numpy's do
    for (x, y, z), (a, b, c) in zip(levers, forces):
        f0, f1, f2 = f0 + a, f1 + b, f2 + c
        m0 = m0 + y * c - z * b
        m1 = m1 - x * c + z * a
        m2 = m2 + x * b - y * a
    return [f0, f1, f2, m0, m1, m2]


def _points(tcp: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return tcp[:3, 3] + offsets @ tcp[:3, :3].T


class TorqueLimiter:
    """The one exit for torques: clip to the Franka torque limits and rate limit.

    The rate limit (1000 Nm/s, so 1 Nm per 1 ms tick) applies between consecutive
    commands; `reset(tau)` seeds the previous command (the torque the robot already
    holds, e.g. gravity at start-up) so the first command does not jump. Non-finite
    requests are replaced by the previous command and reported.
    """

    def __init__(self, limits: FrankaLimits = PANDA_LIMITS) -> None:
        self.tau_max = np.array(limits.tau_max)
        self._tau_min = -self.tau_max
        self.max_step = limits.dtau_max * limits.tick_s
        self.previous: np.ndarray | None = None

    def reset(self, tau: np.ndarray) -> None:
        self.previous = np.clip(np.asarray(tau, dtype=float), -self.tau_max, self.tau_max)

    def limit(self, request: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to send, whether the request was changed)."""
        if self.previous is None:
            self.reset(np.zeros_like(self.tau_max))
        prev = self.previous
        if not math.isfinite(float(request.sum())):
            return prev.copy(), True
        # np.minimum/np.maximum: several times cheaper than np.clip on 7 values.
        lo = np.maximum(prev - self.max_step, self._tau_min)
        hi = np.minimum(prev + self.max_step, self.tau_max)
        tau = np.minimum(np.maximum(request, lo), hi)
        self.previous = tau
        # Comparing 7 floats as lists: a third of (tau != request).any(), same answer.
        return tau.copy(), tau.tolist() != request.tolist()

"""The VMC interaction layer as pure functions of one tick (Section III-A/B).

No Zenoh, no clocks. Two rates, as the data arrive:
- `VmcController.prepare(target, q)`, once per hand frame (the headset's rate): the grasp
  in the finger order to use, the target points' levers and velocities, the repulsor
  centres, as a small frozen `PreparedTarget`;
- `VmcController.step(...)`, every 1 ms: the compiled tick (services.controller.kernel)
  from the robot state and the prepared target to the requested torques, with everything
  it computed, and no hidden state.
`TorqueLimiter` (shared.torque) is the single exit every torque passes through before
it leaves; the Franka driver sends its torques through the same one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from services.controller.components import GaussianRepulsor
from services.controller.kernel import P_LOST, vmc_tick
from shared import components as table
from shared.geometry import pose_to_matrix, quat_to_matrix, unit
from shared.grasp import (
    HALF_TURN_Z,
    grasp_tilt,
    offset_grasp,
    swap_fingers,
    tilted,
    virtual_link_offsets,
)
from shared.kinematics import FrankaKinematics
from shared.messages import N_HAND_JOINTS
from shared.params import ControllerParams, PostureParams, RepulsorParams
from shared.robot import PANDA, READY_Q, FrankaLimits, RobotModel
from shared.torque import TorqueLimiter

NO_JOINTS = np.zeros((0, 3))  # a target without the hand's joints
NO_JOINT_ROWS = np.zeros((0, 4))  # the same as a HandTarget carries it
# Where a hand repulsor sits while its joint is not known: so far that it pushes nothing
# (exp(-|p|^2 / 2 sigma^2) is 0 in float64 beyond about 40 sigma).
ABSENT_CENTRE = np.full(3, 1.0e3)
POSTURE_DLS = 0.05  # m (and rad): the damping of the posture push's pseudo-inverse
_POSTURE_DAMPING = POSTURE_DLS ** 2 * np.eye(6)


@dataclass(frozen=True)
class Target:
    """A hand target, base frame: the grasp pose (4x4 TCP pose that the held object's
    catalog entry defines), its twist (6,: linear m/s, angular rad/s), the palm position
    (3,) and rotation (3, 3), and the hand's 26 joint positions (26, 3) with whether each
    was tracked (26,: true, false), or none of either."""

    grasp: np.ndarray
    twist: np.ndarray
    palm_position: np.ndarray
    palm_rotation: np.ndarray
    joints: np.ndarray = field(default_factory=lambda: NO_JOINTS)
    joint_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @staticmethod
    def from_wire(grasp_pose: np.ndarray, twist: np.ndarray, palm_pose: np.ndarray,
                  hand_joints: np.ndarray = NO_JOINT_ROWS) -> Target:
        """From a HandTarget's fields (hand_joints: rows (x, y, z, tracked))."""
        rows = np.asarray(hand_joints, dtype=float).reshape(-1, 4)
        return Target(pose_to_matrix(grasp_pose), np.asarray(twist, dtype=float),
                      np.asarray(palm_pose[:3], dtype=float), quat_to_matrix(palm_pose[3:]),
                      rows[:, :3], rows[:, 3] > 0.5)


@dataclass(frozen=True, eq=False)
class PreparedTarget:
    """A target made ready for the 1 kHz tick, once per hand frame: the grasp (4x4) in the
    finger order chosen (`swapped`: turned half a turn about its z axis), the grasp-rotated
    link offsets (3, 3), the target points' velocities while tracked (3, 3), the
    repulsor centres (n, 3), and for the near-hand bounds the palm's position with the
    grasp point's velocity (6,; `hand_still`: the same at rest, while not tracked), all in
    the base frame."""

    target: Target
    grasp: np.ndarray
    swapped: bool
    lever: np.ndarray
    velocity: np.ndarray
    centres: np.ndarray
    hand: np.ndarray
    hand_still: np.ndarray


class TickOutput(NamedTuple):  # made every tick: a tuple is the cheapest to make
    """What one tick computed: its flat buffer, laid out as shared.components derives it
    from the components' declarations, with each part as an attribute (a view shaped as
    declared: torques Nm, forces N, points m, the energy J, ...; `part(name)` for a part
    of a component a ControllerParams subclass adds), and the grasp the arm heads for
    (None without a target)."""

    values: np.ndarray
    layout: table.TickLayout
    grasp: np.ndarray | None = None

    def part(self, name: str) -> np.ndarray | float:
        return self.layout.view(self.values, name)

    @property
    def repulsor_forces(self) -> np.ndarray:
        return self.part("repulsor_forces")

    @property
    def repulsor_centres(self) -> np.ndarray:
        return self.part("repulsor_centres")

    @property
    def tips(self) -> np.ndarray:
        return self.part("tips")

    def heading_pose(self, alpha: float, shift: float = 0.0,
                     shift_x: float = 0.0) -> np.ndarray | None:
        """The pose the gripper heads to: the grasp offset by alpha (and the funnel's
        pull-back) and the shifts."""
        return None if self.grasp is None else offset_grasp(self.grasp, alpha + self.funnel,
                                                            shift, shift_x)


def _view(part: slice, shape: tuple[int, ...]) -> property:
    """A TickOutput attribute: the `part` of its buffer, shaped (a float if a scalar)."""
    if shape == ():
        return property(lambda self: float(self.values[part.start]))
    if len(shape) == 1:  # the slice is the view already: no reshape on the 1 kHz path
        return property(lambda self: self.values[part])
    return property(lambda self: self.values[part].reshape(shape))


# Every fixed part of the layer's layout, as an attribute (their offsets are the same
# whatever the spheres' count).
TAU = table.tick_layout().parts["tau_request"][0]
for _name, (_part, _shape) in table.tick_layout().parts.items():
    if not hasattr(TickOutput, _name):
        setattr(TickOutput, _name, _view(_part, _shape))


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
        direction = -np.asarray(palm_position, dtype=float).copy()
        direction[2] = 0.0
        n = np.linalg.norm(direction)
        direction = direction / n if n > 1e-6 else np.array([-1.0, 0.0, 0.0])
    else:
        direction = palm_rotation @ unit(np.asarray(params.axis))
    return palm_position + params.gamma * direction


def repulsor_rows(params: ControllerParams) -> np.ndarray:
    """The kernel's rows (k_r, sigma, pushes the finger pads?, fades with alpha?), one per
    sphere: the palm's repulsors (repel_pads, repulsor_fade), then the hand's (both)."""
    palm = [(s.k, s.sigma, float(params.repel_pads), float(params.repulsor_fade))
            for s in map(GaussianRepulsor, params.repulsors)]
    hand = params.hand_repulsors
    sphere = GaussianRepulsor(RepulsorParams(hand.fmax, hand.sigma, 0.0))
    rows = palm + [(sphere.k, sphere.sigma, 1.0, 1.0)] * hand.count
    return np.array(rows, dtype=float).reshape(-1, 4)


def _hand(palm_position: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(palm position and grasp velocity, the same at rest) for the kernel's `hand`."""
    hand = np.concatenate([palm_position, velocity]).astype(float)
    still = hand.copy()
    still[3:] = 0.0
    return hand, still


def posture_push(jac: np.ndarray, q: np.ndarray, dq: np.ndarray, q_mid: np.ndarray,
                 params: PostureParams) -> np.ndarray:
    """Joint torques (Nm) that pull each joint toward the middle of its range (at most
    max_torque, damped), projected into the null space of the TCP's Jacobian jac (6, 7):
    N = I - J^T (J J^T + l^2 I)^-1 J. A torque N tau0 makes no wrench at the TCP
    (J^+T N = 0), so the arm changes its posture without the TCP being pushed; l keeps N
    finite where J is singular (the stretched elbow, where an approach stalls)."""
    # np.minimum(np.maximum()) is np.clip's result in a fifth of its time.
    tau0 = np.minimum(np.maximum(params.stiffness * (q_mid - q), -params.max_torque),
                      params.max_torque) - params.damping * dq
    jjt = jac @ jac.T + _POSTURE_DAMPING
    return tau0 - jac.T @ np.linalg.solve(jjt, jac @ tau0)


class VmcController:
    """The Main and Auxiliary Controller Modules plus joint-space safety components.

    tau = sum_i J_i^T F_i over the three gripper-target pairs (two saturated springs and
    one variable damper each) and the repulsive spheres acting on the finger pads, plus
    Coulomb-like joint damping, joint-limit dead-zone springs and, if asked, gravity.
    Constructing one compiles the tick (or loads it from numba's cache) and runs it once,
    so that no compilation lands in a robot's first ticks.
    """

    def __init__(self, params: ControllerParams, kinematics: FrankaKinematics | None = None,
                 limits: FrankaLimits | None = None, robot: RobotModel = PANDA) -> None:
        self.params = params
        self.kin = kinematics or FrankaKinematics(robot)
        self.limits = limits or self.kin.robot.limits
        self._p = table.pack(params)
        # Braking (no target heard of): the lost-tracking damping is the brake's.
        self._p_brake = self._p.copy()
        self._p_brake[P_LOST] = params.brake_damping
        self._jd_tau_max = np.array(params.joint_damping.max_torque, dtype=float)
        q_min, q_max, dq_max, _ = self.limits.arrays()
        self._js_max = params.joint_speed.fraction * dq_max
        self._q_mid = 0.5 * (q_min + q_max)
        self._jl_lower = q_min + params.joint_limits.margin
        self._jl_upper = q_max - params.joint_limits.margin
        self.link_offsets = virtual_link_offsets(params.link_length, params.base_offset)
        self._fixed_tips = np.array(params.repelled_points, dtype=float).reshape(-1, 3)
        self._repulsors = repulsor_rows(params)
        self._hand_joints = np.array(params.hand_repulsors.joints if
                                     params.hand_repulsors.enabled else (), dtype=int)
        n_rep = len(self._repulsors)
        self.layout = table.tick_layout(type(params), n_rep, 2 + len(self._fixed_tips))
        self._python_laws = tuple(
            (self.layout.parts[c.parts[0].name][0], c.declaration.law, c.params(params))
            for c in table.declared(type(params)) if c.declaration.law is not None)
        self._scratch = np.zeros(24)
        self._none = (np.eye(4), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((n_rep, 3)),
                      np.zeros(6))
        self.warm_up()

    def warm_up(self) -> None:
        """Run the compiled tick once (JIT or cache load happens here, not on the robot)."""
        q = READY_Q.copy()
        target = Target(self.kin.tcp_pose(q), np.zeros(6), np.array([0.5, 0.0, 0.3]),
                        np.eye(3))
        prepared = self.prepare(target, q)
        for tracking in (True, False):
            self.step(q, np.zeros(7), 0.08, prepared, tracking, 0.1, 0.0, True)
        self.step(q, np.zeros(7), 0.08, None, False, 0.1, 0.0, False)

    # --- headset rate ------------------------------------------------------------------

    def prepare(self, target: Target, q: np.ndarray, swapped: bool | None = None,
                tilt_limit: float = 0.0) -> PreparedTarget:
        """Target made ready for the tick, for the arm at joints q. With symmetric_grasp
        the finger order is chosen here (None: afresh; else the order in use, kept unless
        it would run joint 7 into its limit); with grasp_tilt the grasp tilts about its
        finger axis toward the TCP's, up to tilt_limit (rad, the held object's)."""
        grasp, order = target.grasp, False
        tilt = self.params.grasp_tilt and tilt_limit > 0.0
        if self.params.symmetric_grasp or tilt:
            tcp = self.kin.tcp_pose(q)
        if self.params.symmetric_grasp:
            order = swap_fingers(float(q[6]), tcp[:3, :3], grasp[:3, :3], swapped,
                                 self.limits)
            if order:
                grasp = grasp @ HALF_TURN_Z
        if tilt:
            grasp = tilted(grasp, grasp_tilt(tcp[:3, :3], grasp[:3, :3], tilt_limit))
        lever = self.link_offsets @ grasp[:3, :3].T
        twist = target.twist
        wx, wy, wz = twist[3:].tolist()
        if wx or wy or wz:
            velocity = np.ascontiguousarray(twist[:3] + np.cross(twist[3:], lever))
        else:  # every point moves with the hand
            velocity = np.empty((3, 3))
            velocity[:] = twist[:3]
        return PreparedTarget(target, np.ascontiguousarray(grasp), order, lever,
                              velocity, self._centres(target),
                              *_hand(target.palm_position, twist[:3]))

    def prepare_hold(self, q: np.ndarray, last: Target) -> PreparedTarget:
        """A target that holds the TCP where it is at joints q, at rest, in the finger
        order it has (no swap: that would turn the hand), with `last`'s palm for the
        repulsors."""
        grasp = self.kin.tcp_pose(q)
        lever = self.link_offsets @ grasp[:3, :3].T
        hold = Target(grasp, np.zeros(6), last.palm_position, last.palm_rotation,
                      last.joints, last.joint_valid)
        return PreparedTarget(hold, np.ascontiguousarray(grasp), False, lever,
                              np.zeros((3, 3)), self._centres(last),
                              *_hand(last.palm_position, np.zeros(3)))

    def _centres(self, target: Target) -> np.ndarray:
        """Every sphere's centre (n_rep, 3): the palm's repulsors, then the hand's, at
        their joints (ABSENT_CENTRE for a joint not tracked, or a target without them)."""
        centres = np.empty((self.layout.n_rep, 3))
        for i, r in enumerate(self.params.repulsors):
            centres[i] = repulsor_centre(r, target.palm_position, target.palm_rotation)
        chosen = self._hand_joints
        if len(chosen):
            hand = centres[len(self.params.repulsors):]
            hand[:] = ABSENT_CENTRE
            if len(target.joints) == len(target.joint_valid) == N_HAND_JOINTS:
                tracked = target.joint_valid[chosen]
                hand[tracked] = target.joints[chosen[tracked]]
        return centres

    # --- 1 kHz -------------------------------------------------------------------------

    def step(self, q: np.ndarray, dq: np.ndarray, width: float,
             target: PreparedTarget | None, tracking: bool, alpha: float, shift: float,
             add_gravity: bool, braking: bool = False, shift_x: float = 0.0,
             posture: bool = False) -> TickOutput:
        """Torques for one tick: joints q (rad), rates dq (rad/s), gripper width (m), the
        prepared target (None before the first), whether it is tracked, the offset alpha
        and the gripper module's sideways shift (m), whether to add gravity torques,
        whether the arm brakes (brake_damping instead of lost_damping), the module's
        shift across the finger pads (m), and whether to push the arm's posture (the
        module's stall escalation: posture_push, in the TCP's null space)."""
        tcp, jac, gravity = self.kin.compute(q, width)
        out = np.empty(self.layout.size)
        if target is None:
            grasp, lever, velocity, centres, hand = self._none
        else:
            grasp, lever, velocity, centres = (target.grasp, target.lever, target.velocity,
                                               target.centres)
            hand = target.hand if tracking else target.hand_still
        vmc_tick(tcp, jac, gravity, q, dq, width, target is not None, tracking, alpha, shift,
                 shift_x, add_gravity, self._p_brake if braking else self._p, self._jd_tau_max,
                 self._jl_lower, self._jl_upper, self._js_max,
                 self.link_offsets, self._fixed_tips, self._repulsors, grasp, lever,
                 velocity, centres, hand, self._scratch, out)
        if posture:  # numpy, off the compiled tick: it acts only while an approach stalls
            out[TAU] += posture_push(jac[:, :7], q, dq, self._q_mid, self.params.posture)
        for part, law, params in self._python_laws:  # components prototyped in Python
            out[part] = law(params, q, dq, jac[:, :7])
            out[TAU] += out[part]
        return TickOutput(out, self.layout, None if target is None else target.grasp)

    def virtual_energy(self, q: np.ndarray, width: float, target: PreparedTarget,
                       alpha: float, shift: float = 0.0) -> float:
        """Stored energy (J) of every spring and repulsor at joints q for this target."""
        return self.step(q, np.zeros(7), width, target, True, alpha, shift, False).energy


def compile_ahead() -> None:
    """Compile the tick and the limiter for both profiles' shapes into numba's cache
    (scripts/setup runs this once; later processes load the cache in well under 1 s)."""
    from shared.params import load_profile

    for name in ("authoritative", "cooperative"):
        VmcController(load_profile(name).controller)
    limiter = TorqueLimiter()
    limiter.limit(np.zeros(7))

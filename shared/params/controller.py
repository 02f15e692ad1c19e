"""The VMC interaction layer's parameters (Section III-A/B): the virtual components, the
safety layers around the hand, and ControllerParams that holds them."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from shared.messages import MAX_REPULSORS, N_HAND_JOINTS
from shared.params.declare import JOINTS, NAME, PAIRS, Declaration, Part
from shared.params.loader import _require, _require_nonnegative, _require_positive


@dataclass(frozen=True)
class SaturatedSpringParams:
    """Saturated spring, eq. (1): stiffness k (N/m) and maximal force fmax (N, 0 = off)."""

    KERNEL: ClassVar = Declaration(("k", "fmax"), (
        Part(NAME, (3, 3), "N", "its force on each gripper point", "force/" + NAME, "norm",
             PAIRS),))

    k: float
    fmax: float

    def __post_init__(self) -> None:
        _require(self.k > 0, "k", self.k, "must be > 0")
        _require(self.fmax >= 0, "fmax", self.fmax, "must be >= 0")


@dataclass(frozen=True)
class DamperParams:
    """Variable damper, eq. (2): c(|p|) = c1 + c2 tanh(beta |p|), in N s/m and 1/m."""

    KERNEL: ClassVar = Declaration(("c1", "c2", "beta"), (
        Part("damper", (3, 3), "N", "its force on each gripper point (with the lost-tracking"
             " damping)", "force/damper", "norm", PAIRS),))

    c1: float
    c2: float
    beta: float

    def __post_init__(self) -> None:
        _require(self.c1 >= 0, "c1", self.c1, "must be >= 0")
        _require(self.c1 + self.c2 > 0, "c2", self.c2, "c1 + c2 must be > 0")
        _require(self.c1 + min(self.c2, 0.0) >= 0, "c2", self.c2, "c(|p|) must stay >= 0")
        _require(self.beta >= 0, "beta", self.beta, "must be >= 0")


@dataclass(frozen=True)
class RepulsorParams:
    """Gaussian repulsive sphere, eq. (3), acting on the finger pads.

    fmax (N) is reached at distance sigma (m) from the centre (k_r = fmax e^0.5 / sigma).
    The centre sits gamma (m) from the palm: with placement "toward_robot" along the
    horizontal direction from the palm to the robot base (in front of the hand as the
    robot sees it); with "hand", along `axis`, a direction in the palm frame.
    """

    fmax: float
    sigma: float
    gamma: float
    placement: str = "toward_robot"
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _require(self.fmax >= 0, "fmax", self.fmax, "must be >= 0")
        _require(self.sigma > 0, "sigma", self.sigma, "must be > 0")
        _require(self.gamma >= 0, "gamma", self.gamma, "must be >= 0")
        _require(
            self.placement in ("toward_robot", "hand"),
            "placement",
            self.placement,
            'must be "toward_robot" or "hand"',
        )
        _require(math.hypot(*self.axis) > 0, "axis", self.axis, "must not be zero")


# The OpenXR hand joints the hand repulsors guard by default: the wrist, the thumb's
# distal joint and tip, and each finger's intermediate joint and tip (shared.headset's
# order). Two per digit, sigma apart, cover a digit; the joints at the palm's edge are left
# to the palm, where the object lies.
HAND_REPULSOR_JOINTS = (1, 4, 5, 8, 10, 13, 15, 18, 20, 23, 25)


@dataclass(frozen=True)
class HandRepulsorParams:
    """Repulsive spheres (eq. (3)) around the hand's joints, from the headset skeleton:
    one per joint in `joints` (OpenXR indices), each fmax (N) at sigma (m) from the
    joint, pushing the finger pads and the repelled points. They fade with alpha /
    alpha (open), as the gripper module takes over, so that the final approach can
    reach an object held between the fingers; a target without a skeleton has none.
    """

    enabled: bool = False
    fmax: float = 20.0
    sigma: float = 0.03
    joints: tuple[int, ...] = HAND_REPULSOR_JOINTS

    def __post_init__(self) -> None:
        _require(self.fmax >= 0, "fmax", self.fmax, "must be >= 0")
        _require(self.sigma > 0, "sigma", self.sigma, "must be > 0")
        _require(all(0 <= j < N_HAND_JOINTS for j in self.joints), "joints", self.joints,
                 f"OpenXR joint indices, 0 to {N_HAND_JOINTS - 1}")
        _require(len(set(self.joints)) == len(self.joints), "joints", self.joints,
                 "must not repeat")

    @property
    def count(self) -> int:
        """The spheres the controller's tick carries: one per joint, or none."""
        return len(self.joints) if self.enabled else 0


@dataclass(frozen=True)
class JointDampingParams:
    """Coulomb-like joint damping tau = -max_torque tanh(dq / width) (Nm, rad/s)."""

    KERNEL: ClassVar = Declaration(("width",), (
        Part("joint_damping", (7,), "Nm", "the joint damping's torques, the joint-speed brake's"
             " included"),))

    max_torque: tuple[float, ...]
    width: float

    def __post_init__(self) -> None:
        _require(len(self.max_torque) == 7, "max_torque", self.max_torque, "needs 7 values")
        _require(min(self.max_torque) >= 0, "max_torque", self.max_torque, "must be >= 0")
        _require(self.width > 0, "width", self.width, "must be > 0")


@dataclass(frozen=True)
class NearHandParams:
    """Speed and energy bounded near the person's hand: the power-and-force-limiting
    idea of ISO/TS 15066 for the hand and fingers.

    d is the TCP's distance to the hand: to the palm centre less `hand_radius` (m, the
    hand's reach around its palm). Within `near` (m) of the hand the TCP's speed, its own
    and its closing speed toward the hand, is held to `speed` (m/s: a set point under
    ISO 10218-1's reduced speed of 0.25 m/s, as the damper lets the arm overshoot it by a
    few cm/s), and the energy it could put into a hand it struck to `energy` (J; ISO/TS
    15066 Table A.2 for the hand and fingers: 0.49 J, from 280 N transient force,
    k_hand = 75 N/mm and an effective hand mass of 0.6 kg). That energy is the arm's
    kinetic energy relative to the hand, 1/2 mu v^2 (mu: the reduced mass of
    `effective_mass`, the arm's reflected mass at its hand, and `hand_mass`), plus what
    the pair springs' pull F stores in the hand's tissue as the arm presses on,
    F^2 / (2 `hand_stiffness`). From `near` to `far` both bounds rise linearly to
    `far_speed` and `far_energy`; beyond `far` nothing is bounded. A one-sided damper at
    the TCP (`damping`, N s/m) brakes the speed above the bound and does nothing below
    it, so it only ever takes energy out. `enabled = false` turns it off (the paper's
    controller).
    """

    KERNEL: ClassVar = Declaration(
        ("enabled", "speed", "energy", "near", "far", "far_speed", "far_energy", "hand_radius",
         "damping", "effective_mass", "hand_mass", "hand_stiffness"), (
            Part("hand_distance", (), "m", "the TCP's distance to the hand (0: no target or"
                 " off)", "distance/hand", series=("TCP to hand",)),
            Part("speed_bound", (), "m/s", "the TCP's speed bound near the hand (-1 beyond"
                 " far: none)"),
            Part("near_hand", (3,), "N", "the near-hand damper's force at the TCP",
                 "force/near_hand", "norm", ("near-hand damper",))))

    enabled: bool = True
    speed: float = 0.18
    energy: float = 0.49
    near: float = 0.20
    far: float = 0.40
    far_speed: float = 1.0
    far_energy: float = 5.0
    hand_radius: float = 0.10
    damping: float = 1500.0
    effective_mass: float = 3.0
    hand_mass: float = 0.6
    hand_stiffness: float = 75_000.0

    def __post_init__(self) -> None:
        _require(self.speed > 0, "speed", self.speed, "must be > 0")
        _require(self.energy > 0, "energy", self.energy, "must be > 0")
        _require(0 <= self.near < self.far, "far", self.far, "must be > near >= 0")
        _require(self.far_speed >= self.speed, "far_speed", self.far_speed, "must be >= speed")
        _require(self.far_energy >= self.energy, "far_energy", self.far_energy,
                 "must be >= energy")
        _require(self.hand_radius >= 0, "hand_radius", self.hand_radius, "must be >= 0")
        _require(self.damping >= 0, "damping", self.damping, "must be >= 0")
        _require_positive(self, "effective_mass", "hand_mass", "hand_stiffness")


@dataclass(frozen=True)
class JointSpeedParams:
    """Joint speeds held below a fraction of the Franka's limits (whose reflex stops the
    arm): each joint faster than `fraction` of its dq_max is braked by `damping` (Nm s/rad)
    times the excess, and not at all below it. `enabled = false` turns it off."""

    KERNEL: ClassVar = Declaration(("damping",), (
        Part("joint_speed", (7,), "Nm", "the joint-speed brake's torques (in joint_damping"
             " too)", "joint_space/speed_brake", series=JOINTS),))

    enabled: bool = True
    fraction: float = 0.70
    damping: float = 30.0

    def __post_init__(self) -> None:
        _require(0 < self.fraction <= 1, "fraction", self.fraction, "must be in (0, 1]")
        _require(self.damping >= 0, "damping", self.damping, "must be >= 0")


@dataclass(frozen=True)
class FunnelParams:
    """The approach funnel: a gripper off the grasp's approach axis heads for a target
    pulled back along it, so that it comes around the object from behind the pre-grasp
    instead of across it at the object's depth (where a finger's back can catch on the
    object's side and friction hold it: docs/safety.md, 4e). The pull-back is `gain` (m
    per m) times the TCP's distance from the axis beyond `radius` (m), at most
    `max_offset` (m), on top of alpha. The axis is the grasp's, moved by the gripper
    module's shifts. It makes the target a function of the TCP (as alpha's ramp makes it
    one of time), whose pull-back moves at most `gain` times as far as the TCP does.
    `enabled = false` turns it off (the paper's controller)."""

    KERNEL: ClassVar = Declaration(("gain", "radius", "max_offset"), (
        Part("funnel", (), "m", "the approach funnel's pull-back of the target points, on top"
             " of alpha", "alpha/funnel", series=("funnel pull-back",)),))

    enabled: bool = True
    gain: float = 0.5
    radius: float = 0.05
    max_offset: float = 0.30

    def __post_init__(self) -> None:
        _require_nonnegative(self, "gain", "radius", "max_offset")


@dataclass(frozen=True)
class PostureParams:
    """The null-space push of a stalled approach (GripperModuleParams' escalation): each
    joint is pulled toward the middle of its range by `stiffness` (Nm/rad) times its
    distance from it, at most `max_torque` (Nm; the Franka's own limit is far above),
    with `damping` (Nm s/rad), all projected into the null space of the TCP's Jacobian,
    so that the arm changes its posture, away from its joint limits and from the
    stretched elbow, without the TCP being pushed anywhere."""

    stiffness: float = 4.0
    max_torque: float = 4.0
    damping: float = 2.0

    def __post_init__(self) -> None:
        _require_nonnegative(self, "stiffness", "max_torque", "damping")


@dataclass(frozen=True)
class JointLimitParams:
    """Dead-zone springs: stiffness (Nm/rad) acting within `margin` (rad) of a joint limit."""

    KERNEL: ClassVar = Declaration(("stiffness",), (
        Part("joint_limit", (7,), "Nm", "the joint-limit springs' torques"),
        Part("joint_limit_max", (), "Nm", "the largest |joint-limit spring torque| (0: every"
             " joint clear)")))

    stiffness: float
    margin: float

    def __post_init__(self) -> None:
        _require(self.stiffness >= 0, "stiffness", self.stiffness, "must be >= 0")
        _require(self.margin > 0, "margin", self.margin, "must be > 0")


@dataclass(frozen=True)
class ControllerParams:
    """The VMC interaction layer (Section III-A/B).

    link_length: virtual rigid links (m) carrying the two finger points.
    base_offset: distance (m) of the third point behind the TCP (0.1034 = the hand base).
    alpha: offset (m) of the target points toward the gripper base, until the gripper
        module publishes another.
    gravity: "auto" (add gravity torques iff the robot says it does not), "on" or "off".
    max_initial_energy: refuse a first target storing more virtual energy than this (J).
    target_timeout_s: no target newer than this (the bridge died, its link did): the arm
        brakes where it is, until a fresh target comes.
    lost_damping: extra damping (N s/m) on each gripper point while the target is lost.
    brake_damping: the extra damping (N s/m) on each gripper point while braking.
    repelled_points: robot points (TCP frame, m) that the repulsive spheres push, besides
        the two finger pads: e.g. the hand's body, which leads when the gripper comes
        from below the human hand.
    repel_pads: whether the repulsive spheres push the finger pads (False: only the
        repelled_points, so that a sphere near the palm does not push the pads off an
        object that lies low on it).
    repulsor_fade: scale the repulsive spheres by alpha / alpha (open): full strength
        while the gripper approaches, none once the gripper module has brought the offset
        to 0 for the final approach, where the gripper must come near the hand.
    hand_repulsors: spheres around the hand's joints from the headset skeleton
        (HandRepulsorParams); off unless a profile turns them on.
    near_hand: speed and energy bounded near the hand (NearHandParams); off unless a
        profile turns it on.
    joint_speed: joint speeds braked above a fraction of their limits (JointSpeedParams);
        off unless a profile turns it on.
    funnel: the approach funnel (FunnelParams); off unless a profile turns it on.
    posture: the null-space push the gripper module asks for when an approach stalls
        (PostureParams); it acts only while asked.
    symmetric_grasp: the hand's two fingers are alike, so a grasp and its half turn
        about the approach axis are the same grasp: take the one that leaves joint 7 the
        more room (shared.robot.swap_fingers). Off: the grasp as the catalog gives it.
    grasp_tilt: tilt the grasp about its finger axis toward the arm's own tilt, as far
        as the held object allows (HandTarget.grasp_tilt, from the catalog): the arm
        need not turn its hand to a tilt it may not reach. Off: the catalog's tilt.
    """

    # The layer's own: what every tick reads and writes whichever components it has.
    KERNEL: ClassVar = Declaration(("lost_damping", "alpha"), (
        Part("tau_request", (7,), "Nm", "the requested torques, before the limiter"),
        Part("gravity", (7,), "Nm", "the gravity torques (added if asked)"),
        Part("gripper_points", (3, 3), "m", "the gripper points (rows: left, right, base)"),
        Part("target_points", (3, 3), "m", "the target points, offset by alpha"),
        Part("pair_distances", (3,), "m", "each pair's distance (zeros without a target)"),
        Part("energy", (), "J", "the stored virtual energy", "energy/stored",
             series=("stored",)),
        Part("tcp", (4, 4), "m", "the TCP's pose")))

    spring_main: SaturatedSpringParams
    spring_snap: SaturatedSpringParams
    damper: DamperParams
    joint_damping: JointDampingParams
    joint_limits: JointLimitParams
    repulsors: tuple[RepulsorParams, ...] = ()
    hand_repulsors: HandRepulsorParams = field(default_factory=HandRepulsorParams)
    near_hand: NearHandParams = field(default_factory=lambda: NearHandParams(enabled=False))
    joint_speed: JointSpeedParams = field(
        default_factory=lambda: JointSpeedParams(enabled=False))
    funnel: FunnelParams = field(default_factory=lambda: FunnelParams(enabled=False))
    posture: PostureParams = field(default_factory=PostureParams)
    link_length: float = 0.45
    base_offset: float = 0.45
    alpha: float = 0.10
    gravity: str = "auto"
    max_initial_energy: float = 50.0
    target_timeout_s: float = 0.15
    lost_damping: float = 20.0
    brake_damping: float = 200.0
    repelled_points: tuple[tuple[float, float, float], ...] = ()
    repel_pads: bool = True
    repulsor_fade: bool = False
    symmetric_grasp: bool = False
    grasp_tilt: bool = False

    def __post_init__(self) -> None:
        _require(self.link_length > 0, "link_length", self.link_length, "must be > 0")
        _require(self.base_offset > 0, "base_offset", self.base_offset, "must be > 0")
        _require(0 <= self.alpha <= 0.5, "alpha", self.alpha, "must be in [0, 0.5] m")
        _require(
            self.gravity in ("auto", "on", "off"), "gravity", self.gravity, "auto, on or off"
        )
        _require(self.max_initial_energy > 0, "max_initial_energy", self.max_initial_energy, "> 0")
        _require(self.target_timeout_s > 0, "target_timeout_s", self.target_timeout_s, "> 0")
        _require(self.lost_damping >= 0, "lost_damping", self.lost_damping, ">= 0")
        _require(self.brake_damping >= 0, "brake_damping", self.brake_damping, ">= 0")
        spheres = len(self.repulsors) + self.hand_repulsors.count
        _require(spheres <= MAX_REPULSORS, "repulsors", spheres,
                 f"the palm's and the hand's spheres: at most {MAX_REPULSORS}")

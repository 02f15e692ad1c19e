"""Parameters as frozen dataclasses, loaded from TOML profiles with strict validation.

A profile file is `configs/profiles/<name>.toml`. It may start with `extends = "<other>"`
to inherit another profile and override some keys (tables merge, arrays replace). Every
key is checked: an unknown key, a missing required one, a wrong type, a wrong length or a
value out of range raises ConfigError naming the key (`controller.spring_snap.fmax`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from shared.messages import MAX_REPULSORS, N_HAND_JOINTS

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
PROFILE_DIR = CONFIG_DIR / "profiles"


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


@dataclass(frozen=True)
class SaturatedSpringParams:
    """Saturated spring, eq. (1): stiffness k (N/m) and maximal force fmax (N, 0 = off)."""

    k: float
    fmax: float

    def __post_init__(self) -> None:
        _require(self.k > 0, "k", self.k, "must be > 0")
        _require(self.fmax >= 0, "fmax", self.fmax, "must be >= 0")


@dataclass(frozen=True)
class DamperParams:
    """Variable damper, eq. (2): c(|p|) = c1 + c2 tanh(beta |p|), in N s/m and 1/m."""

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
    """Repulsive spheres (eq. (3)) around the hand's joints, from the headset skeleton
    (issue 13): one per joint in `joints` (OpenXR indices), each fmax (N) at sigma (m)
    from the joint, pushing the finger pads and the repelled points. They fade with
    alpha / alpha (open), as the gripper module takes over, so that the final approach
    can reach an object held between the fingers; a target without a skeleton has none.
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

    max_torque: tuple[float, ...]
    width: float

    def __post_init__(self) -> None:
        _require(len(self.max_torque) == 7, "max_torque", self.max_torque, "needs 7 values")
        _require(min(self.max_torque) >= 0, "max_torque", self.max_torque, "must be >= 0")
        _require(self.width > 0, "width", self.width, "must be > 0")


@dataclass(frozen=True)
class NearHandParams:
    """Speed and energy bounded near the person's hand (issue 13): the power-and-force-
    limiting idea of ISO/TS 15066 for the hand and fingers.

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
        for key in ("effective_mass", "hand_mass", "hand_stiffness"):
            _require(getattr(self, key) > 0, key, getattr(self, key), "must be > 0")


@dataclass(frozen=True)
class JointSpeedParams:
    """Joint speeds held below a fraction of the Franka's limits (whose reflex stops the
    arm): each joint faster than `fraction` of its dq_max is braked by `damping` (Nm s/rad)
    times the excess, and not at all below it. `enabled = false` turns it off."""

    enabled: bool = True
    fraction: float = 0.70
    damping: float = 30.0

    def __post_init__(self) -> None:
        _require(0 < self.fraction <= 1, "fraction", self.fraction, "must be in (0, 1]")
        _require(self.damping >= 0, "damping", self.damping, "must be >= 0")


@dataclass(frozen=True)
class FunnelParams:
    """The approach funnel (issue 13): a gripper off the grasp's approach axis heads for a
    target pulled back along it, so that it comes around the object from behind the
    pre-grasp instead of across it at the object's depth (where a finger's back caught on
    the box's side and friction held it: docs/safety.md, 4e). The pull-back is `gain` (m
    per m) times the TCP's distance from the axis beyond `radius` (m), at most
    `max_offset` (m), on top of alpha. The axis is the grasp's, moved by the gripper
    module's shifts. It makes the target a function of the TCP (as alpha's ramp makes it
    one of time), whose pull-back moves at most `gain` times as far as the TCP does.
    `enabled = false` turns it off (the paper's controller)."""

    enabled: bool = True
    gain: float = 0.5
    radius: float = 0.05
    max_offset: float = 0.30

    def __post_init__(self) -> None:
        for key in ("gain", "radius", "max_offset"):
            _require(getattr(self, key) >= 0, key, getattr(self, key), "must be >= 0")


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
        for key in ("stiffness", "max_torque", "damping"):
            _require(getattr(self, key) >= 0, key, getattr(self, key), "must be >= 0")


@dataclass(frozen=True)
class JointLimitParams:
    """Dead-zone springs: stiffness (Nm/rad) acting within `margin` (rad) of a joint limit."""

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


@dataclass(frozen=True)
class GripperModuleParams:
    """The Gripper Control Module (Section III-C).

    Active when the hand is slower than activate_speed (m/s) and every pair is closer
    than activate_distance (m); then alpha falls from the controller's alpha to 0 at
    alpha_rate (m/s); the fingers close once the module has been active for
    close_after_s (s) and every pair is closer than close_distance (m). The grasp closes
    at grasp_speed (m/s) with grasp_force (N) and succeeds when the fingers stop on
    something at least min_object_width (m) wide; reopening goes to open_width at
    open_speed.

    A blocked approach (a finger resting on the object instead of beside it): active
    with alpha at 0 for close_after_s, the hand still, and the largest pair distance above
    blocked_distance (m) and no more than blocked_progress (m) closer than it was
    blocked_window_s (s) ago, with the three pair distances alike (the smallest within
    blocked_spread of the largest, as a fraction of it). The module then backs off
    (alpha back to its open value for backoff_s, s) and approaches again, at most
    max_backoffs times; after that it closes as before. blocked_distance = 0 turns this
    off. With search_step (m), each back-off also shifts the target sideways along the
    finger travel, +search_step then -search_step: an object farther to one side than
    the headset says (a finger on its edge) is found on one of the two. A block while the
    controller's joint-limit springs push with more than limit_torque (Nm) on some joint
    may be the arm at its limits rather than a finger on the object: the back-off then
    keeps the shift it had (a shift moved the fingers off the 8 mm spoon handle), and a
    second such block closes there (the arm's own stop).

    A stalled approach (issue 13): approaching, the hand still and the pairs not within
    activate_distance, and the largest pair no more than stall_progress (m) closer in
    stall_window_s (s). The module escalates, one step per stall: it re-seeds the
    pre-grasp nearer the object (alpha reseed_alpha, m, instead of the open offset, until
    the hand moves: a grasp within reach can have its pre-grasp out of it, 10 cm behind
    the grasp, when the gripper must point back at the robot); then asks the controller
    for a null-space
    push away from the joint limits for posture_s (s, ControllerParams.posture); then asks
    the person to bring the object closer (`request`, shown on the headset), and waits. A
    hand that moves or is lost, a close or a grasp starts again from the first step.
    stall_window_s = 0 turns this off. lost_reset_s (s, 0: off): active, a hand untracked
    this long sends the module back to approach (it may reappear elsewhere unseen).
    closing_move_s (s): closing, the hand must move (|v_h| >= activate_speed) this long
    before the fingers reopen: one noisy speed estimate of a still hand (5.2 cm/s, a
    handover fed through the page on a loaded machine) reopened them and dropped the box.
    """

    activate_speed: float = 0.05
    activate_distance: float = 0.10
    close_distance: float = 0.05
    close_after_s: float = 1.0
    alpha_rate: float = 0.10
    grasp_speed: float = 0.1
    grasp_force: float = 20.0
    min_object_width: float = 0.005
    open_width: float = 0.08
    open_speed: float = 0.1
    blocked_distance: float = 0.0
    blocked_progress: float = 0.002
    blocked_window_s: float = 0.25
    blocked_spread: float = 0.5
    backoff_s: float = 0.5
    max_backoffs: int = 2
    search_step: float = 0.0
    limit_torque: float = 0.5
    stall_window_s: float = 0.0
    stall_progress: float = 0.01
    reseed_alpha: float = 0.02
    posture_s: float = 2.0
    lost_reset_s: float = 0.0
    closing_move_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("blocked_distance", "blocked_progress", "blocked_window_s",
                     "blocked_spread", "backoff_s", "max_backoffs", "search_step",
                     "limit_torque", "stall_window_s", "stall_progress", "reseed_alpha",
                     "posture_s", "lost_reset_s", "closing_move_s"):
            _require(getattr(self, name) >= 0, name, getattr(self, name), "must be >= 0")
        for name in ("activate_speed", "activate_distance", "close_distance", "alpha_rate",
                     "grasp_speed", "grasp_force", "open_speed", "min_object_width"):
            _require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")
        _require(self.close_after_s >= 0, "close_after_s", self.close_after_s, ">= 0")
        _require(self.close_distance <= self.activate_distance, "close_distance",
                 self.close_distance, "must not exceed activate_distance")
        _require(self.min_object_width < self.open_width <= 0.08, "open_width",
                 self.open_width, "must be in (min_object_width, 0.08] m")
        _require(max(self.grasp_speed, self.open_speed) <= 0.1, "grasp_speed",
                 self.grasp_speed, "the Franka Hand moves at most 0.1 m/s")
        _require(self.grasp_force <= 140.0, "grasp_force", self.grasp_force, "<= 140 N")


@dataclass(frozen=True)
class ReplanParams:
    """The re-planning baseline (in the style of Yang et al. 2021; services.replan.core).

    Every replan_period_s (s) it re-plans toward the latest grasp pose: first to a
    pre-grasp pregrasp_distance (m) short of it along the grasp approach (z) axis, then in
    to the grasp pose, then it closes the fingers. Each plan is a resolved-rate step:
    gain (1/s) on the pose error, the TCP speed capped at max_speed (m/s) and
    max_rotation_speed (rad/s), approach_speed (m/s) while moving in, and every joint
    within velocity_fraction of the Franka velocity limit. The plan becomes torques by
    joint impedance (stiffness Nm/rad, damping Nm s/rad) plus gravity. A stage ends when
    the position error is below its tolerance (m) and the angle below its own (deg); the
    pre-grasp stage also ends when the arm has come no closer to it for stall_s (s).
    symmetric_grasp: as the controller's, each plan takes the grasp or its half turn
    about the approach axis, whichever leaves joint 7 the more room.
    grasp_tilt: as the controller's, each plan tilts the grasp about its finger axis
    toward the TCP's, within the held object's grasp_tilt (HandTarget.grasp_tilt).
    """

    replan_period_s: float = 0.1
    pregrasp_distance: float = 0.20
    gain: float = 3.0
    max_speed: float = 0.5
    max_rotation_speed: float = 1.5
    approach_speed: float = 0.15
    # 0.9 tripped the Franka's joint-speed reflex in 100 of 360 bench trials (its impedance
    # overshoots the planned speed: the cup's joint 4 within 0.1 s); 0.6 trips it in 3 of 180.
    velocity_fraction: float = 0.6
    pregrasp_tolerance: float = 0.02
    pregrasp_angle_deg: float = 10.0
    grasp_tolerance: float = 0.01
    grasp_angle_deg: float = 5.0
    stall_s: float = 1.0
    dls_lambda: float = 0.05
    nullspace_gain: float = 0.5
    stiffness: tuple[float, ...] = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
    damping: tuple[float, ...] = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)
    symmetric_grasp: bool = False
    grasp_tilt: bool = False

    def __post_init__(self) -> None:
        for name in ("replan_period_s", "pregrasp_distance", "gain", "max_speed",
                     "max_rotation_speed", "approach_speed", "pregrasp_tolerance",
                     "pregrasp_angle_deg", "grasp_tolerance", "grasp_angle_deg", "stall_s"):
            _require(getattr(self, name) > 0, name, getattr(self, name), "must be > 0")
        _require(0 < self.velocity_fraction <= 1, "velocity_fraction",
                 self.velocity_fraction, "must be in (0, 1]")
        _require(self.gain * self.replan_period_s < 1.0, "gain", self.gain,
                 "gain * replan_period_s must stay below 1 (one plan must not overshoot)")
        _require(self.dls_lambda >= 0 and self.nullspace_gain >= 0, "dls_lambda",
                 self.dls_lambda, "dls_lambda and nullspace_gain must be >= 0")
        for name in ("stiffness", "damping"):
            value = getattr(self, name)
            _require(len(value) == 7 and min(value) >= 0, name, value, "needs 7 values >= 0")


@dataclass(frozen=True)
class Profile:
    """A named robot behaviour profile (authoritative, cooperative, or a user's own).
    `replan` parameterises the re-planning baseline, which the bench runs beside VMC."""

    name: str
    controller: ControllerParams
    gripper: GripperModuleParams = field(default_factory=GripperModuleParams)
    replan: ReplanParams = field(default_factory=ReplanParams)
    description: str = ""


@dataclass(frozen=True)
class SimbotParams:
    """MuJoCo robot: physics and actuator realism, watchdog.

    armature (kg m^2) and damping (Nm s/rad) per arm joint; timestep (s) of the physics,
    one control tick per step; watchdog_s: no fresh command for this long holds the arm;
    reflexes: the Franka's reflexes stop the arm (services.simbot.reflex); off only to
    study a controller as if the arm had none.
    """

    armature: tuple[float, ...] = (0.1,) * 7
    damping: tuple[float, ...] = (1.0,) * 7
    timestep: float = 0.001
    watchdog_s: float = 0.020
    lockstep_timeout_s: float = 2.0
    start_q: tuple[float, ...] = (0.0, -0.7853981634, 0.0, -2.3561944902, 0.0, 1.5707963268,
                                  0.7853981634)
    start_width: float = 0.08
    gripper_state_every: int = 10
    robot: str = "panda"  # the model simulated (shared.robot.ROBOT_MODELS)
    reflexes: bool = True

    def __post_init__(self) -> None:
        for name in ("armature", "damping", "start_q"):
            value = getattr(self, name)
            _require(len(value) == 7, name, value, "needs 7 values")
        _require(min(self.armature) >= 0, "armature", self.armature, "must be >= 0")
        _require(min(self.damping) >= 0, "damping", self.damping, "must be >= 0")
        _require(0 < self.timestep <= 0.005, "timestep", self.timestep, "must be in (0, 5 ms]")
        _require(self.watchdog_s > 0, "watchdog_s", self.watchdog_s, "must be > 0")
        _require(0 <= self.start_width <= 0.08, "start_width", self.start_width, "in [0, 0.08]")
        _require(self.gripper_state_every >= 1, "gripper_state_every", self.gripper_state_every,
                 ">= 1")
        _require(self.robot in ("panda", "fr3"), "robot", self.robot, "is panda or fr3")


def _require(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ConfigError(f"{key} = {value!r}: {why}")


def build(cls: type, data: Any, where: str = "") -> Any:
    """Build dataclass `cls` from plain TOML data, checking every key and type."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{_join(where, unknown[0])}: unknown key (known: {sorted(fields)})")
    kwargs = {}
    for name, f in fields.items():
        key = _join(where, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing")
            continue
        kwargs[name] = _convert(hints[name], data[name], key)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where + '.' if where else ''}{exc}") from None


def _convert(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected an array, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{key}: unsupported union type")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp}")


def read_toml(path: str | Path, what: str) -> dict:
    """The TOML file at `path` as data; ConfigError naming `what` and the file when it
    cannot be read, is not UTF-8 text or is not TOML."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path}: not UTF-8 text (byte {exc.start})") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{what} {path}: {exc}") from None


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _profile_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    return PROFILE_DIR / f"{name_or_path}.toml"


def _profile_data(name_or_path: str | Path, seen: tuple[str, ...] = ()) -> dict:
    path = _profile_path(name_or_path)
    if not path.is_file():
        known = sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))
        raise ConfigError(f"profile {str(name_or_path)!r} not found (known: {known})")
    if str(path) in seen:
        raise ConfigError(f"profile {path}: circular 'extends'")
    data = read_toml(path, "profile")
    name = data.get("name", path.stem)
    parent = data.pop("extends", None)
    if parent is not None:
        if not isinstance(parent, str):
            raise ConfigError(f"{path}: extends must be a profile name")
        parent_path = path.parent / f"{parent}.toml"
        data = _merge(_profile_data(parent_path, seen + (str(path),)), data)
    data["name"] = name
    return data


def apply_overrides(data: dict, overrides: dict[str, Any]) -> dict:
    """Set dotted keys (`controller.spring_main.k`) in nested TOML data, returning a copy."""
    out = _merge(data, {})
    for dotted, value in overrides.items():
        node = out
        parts = dotted.split(".")
        for part in parts[:-1]:
            child = node.get(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{dotted}: {part} is not a table")
            node[part] = dict(child)
            node = node[part]
        node[parts[-1]] = value
    return out


def load_profile(name_or_path: str | Path = "authoritative",
                 overrides: dict[str, Any] | None = None) -> Profile:
    """Load a profile by name (configs/profiles/<name>.toml) or path, with dotted overrides."""
    data = _profile_data(name_or_path)
    if overrides:
        data = apply_overrides(data, overrides)
    return build(Profile, data)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse a `key=value` command-line override; the value is read as TOML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word is a string
    return key.strip(), value


def load_simbot_params(path: str | Path | None = None) -> SimbotParams:
    """Simbot parameters from a TOML file's [simbot] table, or the defaults."""
    if path is None:
        return SimbotParams()
    data = read_toml(path, "simbot config")
    return build(SimbotParams, data.get("simbot", {}), "simbot")


__all__ = [
    "ConfigError",
    "ControllerParams",
    "DamperParams",
    "FunnelParams",
    "GripperModuleParams",
    "HandRepulsorParams",
    "JointDampingParams",
    "JointLimitParams",
    "JointSpeedParams",
    "NearHandParams",
    "PostureParams",
    "Profile",
    "ReplanParams",
    "RepulsorParams",
    "SaturatedSpringParams",
    "SimbotParams",
    "apply_overrides",
    "build",
    "load_profile",
    "load_simbot_params",
    "parse_override",
    "read_toml",
]


def add_profile_arguments(parser, example: str = "controller.spring_main.k=30") -> None:
    """--profile and --set, as every service and tool takes them."""
    parser.add_argument("--profile", default="authoritative",
                        help="profile name (configs/profiles) or TOML path")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override a profile value, e.g. {example}")


def profile_from_args(args, who: str) -> Profile:
    """The profile the command line asks for; a bad one ends the program, naming the key."""
    try:
        return load_profile(args.profile, dict(parse_override(s) for s in args.set))
    except ConfigError as exc:
        raise SystemExit(f"{who}: {exc}") from None

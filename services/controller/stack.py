"""The controller stack: the per-tick policy around the VMC tick, in one place.

Every host runs this same stack: the standalone controller service (one Zenoh hop from
the robot), the robot-side process that hosts the controller in its own 1 kHz loop
(simbot in realtime, a Franka driver), the in-process episode and bench, `handover tune`
and the benchmark scripts. Per tick it takes the robot's state and the newest inputs as
the wire carries them (a HandTarget, an Alpha) and decides, in this order:

1. gravity: add it iff the robot does not (never twice, a conflict is an event);
2. alpha and shift from the gripper module (the profile's alpha until it speaks);
3. the target: a fresh tracked target is prepared once per hand frame; an untracked one
   (the bridge says the hand is not seen) holds the last tracked target, with the
   lost-tracking damping; a stale one (nothing from the bridge for target_timeout_s: it
   died, or its link did) brakes the arm where it is then: a target at the TCP's own
   pose, alpha 0, with the lost-tracking damping, until a fresh target comes;
4. arming: the first target is refused while its stored virtual energy exceeds
   max_initial_energy (the arm then only damps and holds);
5. the compiled tick, then the torque limiter, the one exit of every torque.

No Zenoh, no clocks: time is the state's stamp, and a target's stamp must be of the same
clock (in realtime the hosts map the bridge's stamps into it on receipt, shared.clock).
What it decided comes back as a `StackTick`; counters and events go to the sinks the host
gives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from services.controller.core import (
    NO_JOINT_ROWS,
    PreparedTarget,
    Target,
    TickOutput,
    TorqueLimiter,
    VmcController,
    add_gravity,
)
from shared.kinematics import FrankaKinematics
from shared.params import ControllerParams
from shared.robot import PANDA, FrankaLimits, RobotModel


class TargetInput(NamedTuple):
    """A hand target as the stack reads it: the fields of a HandTarget message (stamp s;
    grasp and palm poses (px, py, pz, qx, qy, qz, qw), base frame; twist (6,); the hand's
    joints as rows (x, y, z, tracked), 26 or none; how far the grasp may tilt, rad),
    for hosts that have the values without the message (tools, unit tests)."""

    stamp: float
    grasp_pose: np.ndarray
    twist: np.ndarray
    palm_pose: np.ndarray
    tracking: bool
    hand_joints: np.ndarray = NO_JOINT_ROWS
    grasp_tilt: float = 0.0


class AlphaInput(NamedTuple):
    """The gripper module's offset as the stack reads it: an Alpha message's fields."""

    stamp: float
    alpha: float
    shift: float
    shift_x: float = 0.0
    posture: bool = False
    tilt: bool = True
    deeper: float = 0.0


class RobotState(NamedTuple):  # made every tick: a tuple is the cheapest to make
    """What the stack needs of the robot each tick: stamp (s), q (rad), dq (rad/s),
    gripper width (m), whether the robot compensates gravity itself, and its tick
    counter. A JointState message has these fields."""

    stamp: float
    seq: int
    q: np.ndarray
    dq: np.ndarray
    gripper_width: float
    robot_adds_gravity: bool


class StackTick(NamedTuple):  # made every tick: a tuple is the cheapest to make
    """One tick of the stack: the torque to send (Nm, limited) and whether the limiter
    changed the request; the tick's output; the inputs it used (tracking, alpha, shift,
    whether gravity was added); and whether the arm is armed."""

    tau: np.ndarray
    clipped: bool
    out: TickOutput
    tracking: bool
    alpha: float
    shift: float
    gravity_added: bool
    armed: bool
    shift_x: float = 0.0
    posture: bool = False  # the null-space posture push acted
    deeper: float = 0.0  # m along the approach (the module's, after a miss)

    @property
    def offset(self) -> float:
        """The target's offset back along the approach (m): alpha less deeper."""
        return self.alpha - self.deeper

    @property
    def has_target(self) -> bool:
        return self.out.grasp is not None


def _ignore(*_args) -> None:
    return None


class ControlStack:
    """The VMC controller with its per-tick policy and its torque limiter (see module
    docstring). `count(name)` receives counter increments (stale_target_ticks,
    refused_target_energy, torque_clipped (a non-finite request included),
    gravity_conflict);
    `event(stamp, code, severity, detail)` the events (armed, target_refused,
    gravity_conflict)."""

    def __init__(self, params: ControllerParams, kinematics: FrankaKinematics | None = None,
                 limits: FrankaLimits | None = None,
                 count: Callable[[str], None] = _ignore,
                 event: Callable[[float, str, str, str], None] = _ignore,
                 robot: RobotModel = PANDA) -> None:
        self.params = params
        self.core = VmcController(params, kinematics, limits, robot)
        self.limits = self.core.limits
        self.count, self.event = count, event
        self.reset()

    def reset(self) -> None:
        """A new session (the robot restarted): forget the target, arming, finger order
        and the limiter's previous torque."""
        self.limiter = TorqueLimiter(self.limits)
        self.armed = False
        self.refusals = 0
        self.arming_energy: float | None = None  # of the last first target it judged (J)
        self._warned_gravity = False
        self._key: tuple | None = None  # the hand frame `_prepared` was made from
        # ... and the arrays it came in: a target restamped for the next tick carries the
        # same arrays, so it is the same frame without comparing its bytes.
        self._arrays: tuple = ()
        self._prepared: PreparedTarget | None = None  # the last tracked target, prepared
        self._brake: PreparedTarget | None = None  # where a stale target stopped the arm

    # --- inputs ------------------------------------------------------------------------

    def _gravity(self, state: RobotState) -> bool:
        add, conflict = add_gravity(self.params.gravity, state.robot_adds_gravity)
        if conflict:
            self.count("gravity_conflict")
            if not self._warned_gravity:
                self._warned_gravity = True
                self.event(state.stamp, "gravity_conflict", "error",
                           "gravity = 'on' but the robot compensates gravity itself: "
                           "not adding it a second time")
        return add

    def prepare_target(self, msg, q: np.ndarray, alpha_msg=None) -> None:
        """The headset-rate work for a HandTarget, once per hand frame: a tracked frame
        not seen before becomes the prepared target (for the arm at joints q), tilted
        within the object's grasp_tilt unless the newest Alpha (None: none yet) says
        not to. The tick calls this itself; a host with time between ticks (a robot loop,
        after the torque went out) calls it there, so that no tick waits on it."""
        if msg is None or not msg.tracking:
            return
        tilt = msg.grasp_tilt if alpha_msg is None or alpha_msg.tilt else 0.0
        seen = self._arrays
        if seen and msg.grasp_pose is seen[0] and msg.twist is seen[1] and \
                msg.palm_pose is seen[2] and msg.hand_joints is seen[3] and tilt == seen[4]:
            return
        self._arrays = (msg.grasp_pose, msg.twist, msg.palm_pose, msg.hand_joints, tilt)
        key = (msg.grasp_pose.tobytes(), msg.twist.tobytes(), msg.palm_pose.tobytes(),
               msg.hand_joints.tobytes(), tilt)
        if key != self._key:
            self._key = key
            target = Target.from_wire(msg.grasp_pose, msg.twist, msg.palm_pose,
                                      msg.hand_joints)
            previous = None if self._prepared is None else self._prepared.swapped
            self._prepared = self.core.prepare(target, q, previous, tilt)

    def _target(self, state: RobotState, msg,
                alpha_msg) -> tuple[PreparedTarget | None, bool, bool]:
        """(the prepared target to pull toward, tracked?, braking?) for a HandTarget (or
        None) and the newest Alpha."""
        if msg is None:
            return None, False, False
        if state.stamp - msg.stamp > self.params.target_timeout_s:
            self.count("stale_target_ticks")
            return self._braking(state), False, self._prepared is not None
        self._brake = None
        self.prepare_target(msg, state.q, alpha_msg)
        # Untracked: hold the last tracked target (none yet: no target at all).
        return self._prepared, msg.tracking, False

    def _braking(self, state: RobotState) -> PreparedTarget | None:
        """The hand is no longer heard of: no target to follow. The target is the TCP's
        own pose, each tick: the springs hold nothing back (no bounce), the dampers stop
        the arm (the palm's repulsors stay where the hand was last seen)."""
        if self._prepared is None:
            return None
        if self._brake is None:
            self.event(state.stamp, "target_stale", "warning",
                       f"no hand target for {self.params.target_timeout_s:.2f} s: "
                       "braking the arm where it is")
        self._brake = self.core.prepare_hold(state.q, self._prepared.target)
        return self._brake

    # --- the tick ----------------------------------------------------------------------

    def tick(self, state: RobotState, hand_target=None, alpha_msg=None) -> StackTick:
        """One tick for `state`, with the newest HandTarget and Alpha (None: none yet)."""
        gravity = self._gravity(state)
        alpha = self.params.alpha if alpha_msg is None else alpha_msg.alpha
        shift = 0.0 if alpha_msg is None else alpha_msg.shift
        shift_x = 0.0 if alpha_msg is None else alpha_msg.shift_x
        deeper = 0.0 if alpha_msg is None else alpha_msg.deeper
        target, tracking, braking = self._target(state, hand_target, alpha_msg)
        # The module's posture push, while it tracks a target it approaches.
        posture = alpha_msg is not None and alpha_msg.posture and tracking and not braking
        if braking:  # the TCP itself is the target: no offset may pull it anywhere
            alpha = shift = shift_x = deeper = 0.0
        # Deeper is a negative offset back: the kernel's repulsors fade with it as at 0.
        back = alpha - deeper
        out = self.core.step(state.q, state.dq, state.gripper_width, target, tracking,
                             back, shift, gravity, braking=braking, shift_x=shift_x,
                             posture=posture)
        if target is not None and not self.armed:
            out = self._arm(state, out, back, shift, gravity, shift_x)
            tracking = tracking and self.armed
        if self.limiter.previous is None:
            # The first command starts from what the robot already holds: gravity here.
            self.limiter.reset(out.gravity if gravity else np.zeros(7))
        tau, clipped = self.limiter.limit(out.tau_request)
        if clipped:
            self.count("torque_clipped")
        return StackTick(tau, clipped, out, tracking, alpha, shift, gravity, self.armed,
                         shift_x, posture, deeper)

    def _arm(self, state: RobotState, out: TickOutput, alpha: float, shift: float,
             gravity: bool, shift_x: float) -> TickOutput:
        """Refuse a first target whose stored virtual energy is above the bound: the
        tick is then made again without a target."""
        energy = self.arming_energy = out.energy
        if energy <= self.params.max_initial_energy:
            self.armed = True
            self.event(state.stamp, "armed", "info", f"initial virtual energy {energy:.2f} J")
            return out
        self.count("refused_target_energy")
        self.refusals += 1
        if self.refusals % 1000 == 1:
            self.event(state.stamp, "target_refused", "warning",
                       f"virtual energy {energy:.1f} J exceeds max_initial_energy "
                       f"{self.params.max_initial_energy:.1f} J: move the target closer")
        return self.core.step(state.q, state.dq, state.gripper_width, None, False, alpha,
                              shift, gravity, shift_x=shift_x)

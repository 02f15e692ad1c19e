"""The Gripper Control Module (Section III-C) as a pure state machine.

approach -> active: the hand is still (|v_h| < 5 cm/s) and every gripper-target pair is
    within 10 cm. While active, alpha falls from its open value (10 cm) to 0.
active -> closing: alpha has reached 0, the module has been active for at least 1 s, and
    every pair is within 5 cm: the fingers close (a grasp command).
closing -> grasped: the hand reports the object held.
active or closing -> approach: the hand moved (|v_h| >= 5 cm/s) before the grasp
    completed, or the grasp closed on nothing: alpha goes back to 10 cm and the gripper
    reopens, and the interaction layer carries on.
grasped -> approach: the object slipped out of the fingers.

No clocks and no I/O: `step` takes an observation stamped with its time and returns
alpha, the phase, and at most one gripper command and one transition (with its reason).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from shared.params import GripperModuleParams


class Phase(str, enum.Enum):
    APPROACH = "approach"
    ACTIVE = "active"
    CLOSING = "closing"
    GRASPED = "grasped"


@dataclass(frozen=True)
class Observation:
    """What the module sees at time t (s).

    hand_speed: |v_h| (m/s), None while the hand is not tracked (the module then neither
    activates nor closes, and does not reset either). pair_distances: (3,) m, None before
    the controller has a target. The gripper's report: width (m), grasped, whether it is
    idle (its last command finished), and the seq of the last command it accepted.
    """

    t: float
    hand_speed: float | None
    pair_distances: np.ndarray | None
    gripper_width: float
    gripper_grasped: bool
    gripper_idle: bool
    gripper_seq: int


@dataclass(frozen=True)
class GripperAction:
    """A command for the hand: action "grasp" or "move" (to open), as GripperCommand."""

    action: str
    width: float
    speed: float
    force: float
    epsilon_inner: float
    epsilon_outer: float


@dataclass(frozen=True)
class Transition:
    t: float
    source: Phase
    target: Phase
    reason: str


@dataclass(frozen=True)
class Decision:
    alpha: float
    phase: Phase
    command: GripperAction | None
    transition: Transition | None


class GripperModule:
    """Section III-C. `alpha_open` is the controller's offset (0.10 m in the paper)."""

    def __init__(self, params: GripperModuleParams, alpha_open: float) -> None:
        self.params, self.alpha_open = params, alpha_open
        self.phase = Phase.APPROACH
        self.active_since = 0.0
        self.command_seq = 0  # commands issued so far; the service numbers them 1, 2, ...
        self._grasp_seq = 0
        self._started = False

    # --- conditions, with the words a transition's reason uses -------------------------

    def _still(self, obs: Observation) -> bool:
        return obs.hand_speed is not None and obs.hand_speed < self.params.activate_speed

    def _moving(self, obs: Observation) -> bool:
        return obs.hand_speed is not None and obs.hand_speed >= self.params.activate_speed

    @staticmethod
    def _within(obs: Observation, distance: float) -> bool:
        # Every pair closer than distance, as max(distances) < distance (a NaN is not
        # closer); over a list of three floats: cheaper than np.max.
        return obs.pair_distances is not None and all(
            d < distance for d in np.asarray(obs.pair_distances).tolist())

    @staticmethod
    def _speed_text(obs: Observation) -> str:
        return f"|v_h| = {100 * obs.hand_speed:.1f} cm/s"

    @staticmethod
    def _distance_text(obs: Observation) -> str:
        return f"max pair distance {100 * float(np.max(obs.pair_distances)):.1f} cm"

    # --- commands --------------------------------------------------------------------

    def _issue(self, action: GripperAction) -> GripperAction:
        self.command_seq += 1
        return action

    def _open(self) -> GripperAction:
        p = self.params
        return self._issue(GripperAction("move", p.open_width, p.open_speed, 0.0, 0.0, 0.0))

    def _grasp(self) -> GripperAction:
        # Success means the fingers stopped on something between min_object_width and
        # the open width: centre the tolerance band there.
        p = self.params
        width = 0.5 * (p.min_object_width + p.open_width)
        action = self._issue(GripperAction("grasp", width, p.grasp_speed, p.grasp_force,
                                           width - p.min_object_width, p.open_width - width))
        self._grasp_seq = self.command_seq
        return action

    # --- the machine -------------------------------------------------------------------

    def alpha(self, t: float) -> float:
        if self.phase is Phase.APPROACH:
            return self.alpha_open
        if self.phase is Phase.ACTIVE:
            return max(0.0, self.alpha_open - self.params.alpha_rate * (t - self.active_since))
        return 0.0

    def _go(self, obs: Observation, target: Phase, reason: str) -> Transition:
        transition = Transition(obs.t, self.phase, target, reason)
        self.phase = target
        if target is Phase.ACTIVE:
            self.active_since = obs.t
        return transition

    def step(self, obs: Observation) -> Decision:
        command = transition = None
        if not self._started:
            self._started = True
            if obs.gripper_width < self.params.open_width - 0.001:
                command = self._open()
        p = self.params
        if self.phase is Phase.APPROACH:
            if self._still(obs) and self._within(obs, p.activate_distance):
                transition = self._go(obs, Phase.ACTIVE, f"hand still ({self._speed_text(obs)})"
                                      f" and {self._distance_text(obs)} < "
                                      f"{100 * p.activate_distance:.0f} cm")
        elif self.phase is Phase.ACTIVE:
            if self._moving(obs):
                transition = self._go(obs, Phase.APPROACH,
                                      f"hand moved ({self._speed_text(obs)}): alpha back to "
                                      f"{100 * self.alpha_open:.0f} cm")
            elif (self.alpha(obs.t) == 0.0 and obs.t - self.active_since >= p.close_after_s
                  and self._still(obs) and self._within(obs, p.close_distance)):
                transition = self._go(obs, Phase.CLOSING,
                                      f"active {obs.t - self.active_since:.2f} s, alpha 0 and "
                                      f"{self._distance_text(obs)} < "
                                      f"{100 * p.close_distance:.0f} cm")
                command = self._grasp()
        elif self.phase is Phase.CLOSING:
            finished = obs.gripper_seq >= self._grasp_seq and obs.gripper_idle
            if obs.gripper_grasped and obs.gripper_seq >= self._grasp_seq:
                transition = self._go(obs, Phase.GRASPED,
                                      f"object held at width {100 * obs.gripper_width:.1f} cm")
            elif self._moving(obs):
                transition = self._go(obs, Phase.APPROACH,
                                      f"hand moved while closing ({self._speed_text(obs)}): "
                                      "reopen, alpha back to "
                                      f"{100 * self.alpha_open:.0f} cm")
                command = self._open()
            elif finished:
                transition = self._go(obs, Phase.APPROACH,
                                      f"grasp closed on nothing (width "
                                      f"{100 * obs.gripper_width:.1f} cm): reopen")
                command = self._open()
        elif self.phase is Phase.GRASPED and not obs.gripper_grasped:
            transition = self._go(obs, Phase.APPROACH, "object slipped out: reopen")
            command = self._open()
        return Decision(self.alpha(obs.t), self.phase, command, transition)

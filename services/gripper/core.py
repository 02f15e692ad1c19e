"""The Gripper Control Module (Section III-C) as a pure state machine.

approach -> active: the hand is still (|v_h| < 5 cm/s) and every gripper-target pair is
    within 10 cm. While active, alpha falls from its open value (10 cm) to 0.
active -> closing: alpha has reached 0, the module has been active for at least 1 s, and
    every pair is within 5 cm: the fingers close (a grasp command).
closing -> grasped: the hand reports the object held.
active -> approach: the hand untracked for lost_reset_s (if > 0): it may come back
    elsewhere unseen (the next handover's hand lifted into view).
active or closing -> approach: the hand moved (|v_h| >= 5 cm/s; while closing, for
    closing_move_s) before the grasp completed, or the grasp closed on nothing: alpha
    goes back to 10 cm and the gripper reopens, and the interaction layer carries on.
    A grasp that closed on nothing (the object beside the finger pads, not between
    them: a thin object and the headset's centimetre offset) moves the next one: with
    miss_depth, the first goes that much deeper along the approach (deeper: the pads
    most often closed in front of the object), then the target shifts across the pads
    by search_step, then the other way, then twice as far each way (shift_x).
active -> approach (back-off, if blocked_distance > 0): the approach stalled short of
    the target with alpha at 0, as when a finger lands on top of the object instead of
    beside it (a tracking offset; with contact_torque, within close_distance only while
    something presses on the arm, and with nothing pressing it closes without waiting
    for the approach to settle). Closing there would pinch the object's edge; instead
    alpha goes back to 10 cm for a moment, the gripper lifts off and turns free, and it
    approaches again (at most max_backoffs times), shifted sideways by search_step.
    Blocked while a joint-limit spring pushes ("limited"): the arm at its own limits,
    not a finger on the object. The back-off keeps its shift and drops the grasp's tilt
    (`tilt` false, until the hand moves): the tilt toward the arm's own approach axis
    (controller.grasp_tilt) can be what holds a joint at its limit.
grasped -> approach: the object slipped out of the fingers.
approach -> approach, active -> active (stall escalation, if stall_window_s > 0): the
    hand still, short of activation or of closing (alpha at 0, the back-offs spent), and
    no closer for stall_window_s: the arm is stuck (a local minimum, a joint limit, or
    the object out of reach, the elbow straight: docs/safety.md, 4b). One step per
    stall, each with its reason: re-seed the pre-grasp nearer the object (alpha
    reseed_alpha until the hand moves: the grasp within reach, the pre-grasp 10 cm behind
    it not), then a null-space push of the posture away from the joint limits (`posture`
    for posture_s), then ask the person to bring the object closer (`request`, until the
    hand moves or the fingers close).
active -> active (ask, if ask_short_s > 0: the cooperative robot, which stops short by
    design): alpha at 0 for close_after_s, the hand still and not every pair within
    close_distance: ask the person to bring the object closer, before any back-off. A
    hand that moves while asked, no pair farther than when asked, is the answer, not a
    new approach. Still short ask_short_s after asking: ask again if the answer brought
    it closer; if not, the gripper itself is held back (a finger on top), and the
    back-off and closing rules above act.

No clocks and no I/O: `step` takes an observation stamped with its time and returns
alpha, the phase, and at most one gripper command and one transition (with its reason).
"""

from __future__ import annotations

import math

import numpy as np

from services.gripper.decision import ASKED, STALL_STEPS, Decision, GripperAction, Phase, Transition
from services.gripper.observation import Observation
from shared.messages import BRING_CLOSER
from shared.params import GripperModuleParams


class GripperModule:
    """Section III-C. `alpha_open` is the controller's offset (0.10 m in the paper)."""

    def __init__(self, params: GripperModuleParams, alpha_open: float) -> None:
        self.params, self.alpha_open = params, alpha_open
        self.phase = Phase.APPROACH
        self.active_since = 0.0
        self.command_seq = 0  # commands issued so far; the service numbers them 1, 2, ...
        self._preshape = params.open_width  # the width an open goes to (preshape_margin)
        self._opened_to = params.open_width  # the last open's (the fingers start open)
        self._grasp_seq = 0
        self._started = False
        self._search_afresh()
        self._backoff_until = -1.0
        self._settling: list[tuple[float, float]] = []  # (t, max pair), alpha at 0
        self._calibrating = False
        self.escalation = 0  # stall steps taken since the hand last moved (STALL_STEPS)
        self.request = ""
        self.asks = 0  # requests to bring the object closer while stopped short
        self._asked_at = -math.inf
        self._asked_largest: float | None = None  # the largest pair when last asked
        self._stall: tuple[float, float] | None = None  # (t, max pair) of the last progress
        self._posture_until = -1.0
        self.approach_alpha = alpha_open  # the pre-grasp's offset (re-seeded nearer)
        self.untilted = False  # a limited back-off dropped the grasp's tilt (`_moved`)
        self._lost_since: float | None = None  # since when the hand is untracked
        self._phase_stamp = -math.inf  # the newest input stamp when the phase began
        self._moving_since: float | None = None  # since when |v_h| >= activate_speed

    # --- conditions, with the words a transition's reason uses -------------------------

    def _still(self, obs: Observation) -> bool:
        return obs.hand_speed is not None and obs.hand_speed < self.params.activate_speed

    def _moving(self, obs: Observation) -> bool:
        return obs.hand_speed is not None and obs.hand_speed >= self.params.activate_speed

    def _within(self, obs: Observation, distance: float) -> bool:
        # Every pair closer than distance, as max(distances) < distance (a NaN is not
        # closer); over a list of three floats: cheaper than np.max. Distances measured
        # before this phase began are not this phase's (Observation).
        if obs.pair_distances is None or (obs.status_stamp is not None
                                          and obs.status_stamp < self._phase_stamp):
            return False
        return all(d < distance for d in np.asarray(obs.pair_distances).tolist())

    @staticmethod
    def _largest(obs: Observation) -> float:
        """The largest pair distance (m); over three floats, cheaper than np.max."""
        return max(np.asarray(obs.pair_distances).tolist())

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

    def _open(self, width: float | None = None) -> GripperAction:
        """Open to `width` (default: the pre-shape, open_width without one)."""
        p = self.params
        self._opened_to = self._preshape if width is None else width
        return self._issue(GripperAction("move", self._opened_to, p.open_speed, 0.0, 0.0, 0.0))

    def _shape(self, obs: Observation) -> GripperAction | None:
        """The pre-shape for the object now held (preshape_margin): a move when it
        differs from the width the fingers last opened to, once they are idle."""
        p = self.params
        if p.preshape_margin <= 0.0 or obs.object_width is None:
            return None
        self._preshape = p.preshape_width(obs.object_width)
        if abs(self._preshape - self._opened_to) < 0.001 or not obs.gripper_idle \
                or self.phase not in (Phase.APPROACH, Phase.ACTIVE):
            return None
        return self._open()

    def _grasp(self, obs: Observation) -> GripperAction:
        p = self.params
        width, inner, outer = p.grasp_band(obs.object_width)
        action = self._issue(GripperAction("grasp", width, p.grasp_speed, p.grasp_force,
                                           inner, outer))
        self._grasp_seq = self.command_seq
        return action

    # --- the machine -------------------------------------------------------------------

    def _hold_for_calibration(self, obs: Observation) -> Decision:
        """The bridge's robot-assisted calibration: the arm holds its hand at the pose the
        target gives (alpha 0) with the fingers open, and nothing is ever grasped, since
        a person pinches between the fingertips. With nothing in the fingers only: a
        closing or holding gripper keeps its phase. Afterwards it starts from approach."""
        command = transition = None
        if not self._calibrating:
            self._calibrating = True
            command = self._open(self.params.open_width)  # the person pinches between
            if self.phase is not Phase.APPROACH:
                transition = self._go(obs, Phase.APPROACH, "calibration: hold the pose open")
            self._started = True
        return Decision(0.0, self.phase, command, transition)

    def alpha(self, t: float) -> float:
        if self.phase is Phase.APPROACH:
            return self.approach_alpha
        if self.phase is Phase.ACTIVE:
            return max(0.0, self.approach_alpha - self.params.alpha_rate * (t - self.active_since))
        return 0.0

    def _go(self, obs: Observation, target: Phase, reason: str) -> Transition:
        transition = Transition(obs.t, self.phase, target, reason)
        self.phase = target
        self._phase_stamp = obs.t if obs.report_stamp is None else max(obs.t, obs.report_stamp)
        if target is Phase.ACTIVE:
            self.active_since = obs.t
        elif target is Phase.CLOSING:
            self._calm()  # closing: whatever stalled is over
        elif target is Phase.GRASPED:
            self._moved()  # handed over: the next approach starts afresh
            self._search_afresh()
        self._settling.clear()
        self._stall = None  # a stall is watched within one phase (targets move between)
        if target is not Phase.ACTIVE and self._asked_largest is not None:
            # A request made while active ends with it; the next stop asks afresh.
            self.request, self._asked_largest = "", None
        return transition

    def _lost_too_long(self, obs: Observation) -> bool:
        """Active, the hand untracked for lost_reset_s: it may come back anywhere (the
        next handover's hand, lifted into view at its start) without a move the module
        saw, and an active module would pull straight at it with alpha at 0."""
        p = self.params
        return p.lost_reset_s > 0.0 and self._lost_since is not None \
            and obs.t - self._lost_since >= p.lost_reset_s

    def _search_afresh(self) -> None:
        """No back-off or miss yet: the target where the headset puts it. Each handover
        starts so: the last one's search (shifted, deeper) found that object, not this."""
        self.backoffs = 0
        self.limited_backoffs = 0  # back-offs while a joint limit pushed (no shift)
        self.shift = 0.0
        self.misses = 0  # grasps that closed on nothing
        self.shift_x = 0.0
        self.deeper = 0.0  # m along the approach, after a miss (miss_depth)

    def _calm(self) -> None:
        """No stall: the escalation starts again from its first step (a re-seeded
        pre-grasp stays until the hand moves: `_moved`)."""
        self.escalation, self.request, self._stall, self._posture_until = 0, "", None, -1.0

    def _escalated(self) -> bool:
        return bool(self.escalation) or self.approach_alpha != self.alpha_open or self.untilted

    def _moved(self) -> None:
        """The hand moved: a new approach, from the open pre-grasp, tilted again."""
        self._calm()
        self.approach_alpha = self.alpha_open
        self.untilted = False

    def _watch_stall(self, obs: Observation) -> Transition | None:
        """Short of activation (approaching) or of closing (active, alpha at 0), the hand
        still: the next escalation step once the largest pair has come no closer for
        stall_window_s. A moving or lost hand ends the escalation (`step`)."""
        p = self.params
        if p.stall_window_s <= 0.0 or obs.pair_distances is None:
            return None
        if not self._still(obs):  # (a moving hand has reset the escalation: `step`)
            self._stall = None
            return None
        largest = self._largest(obs)
        if self._stall is None or largest < self._stall[1] - p.stall_progress:
            self._stall = (obs.t, largest)
            return None
        stuck_s = obs.t - self._stall[0]
        if stuck_s < p.stall_window_s or obs.t < self._posture_until \
                or self.escalation >= len(STALL_STEPS):
            return None
        self._stall = None
        step = STALL_STEPS[self.escalation]
        self.escalation += 1
        if self.escalation == 1:
            self.approach_alpha = min(p.reseed_alpha, self.alpha_open)
            step += f" nearer the object (alpha {100 * self.approach_alpha:.0f} cm)"
        elif self.escalation == 2:
            self._posture_until = obs.t + p.posture_s
            step += f" for {p.posture_s:.1f} s"
        else:
            self.request = BRING_CLOSER
        # The phase stays (approach -> approach, active -> active): a step, not a move.
        return Transition(obs.t, self.phase, self.phase,
                          f"approach stalled: {self._distance_text(obs)}, no "
                          f"{100 * p.stall_progress:.0f} cm closer in {stuck_s:.1f} s: {step} "
                          f"(step {self.escalation} of {len(STALL_STEPS)})")

    def _settle(self, obs: Observation) -> tuple[str, str]:
        """Active with alpha at 0 and the hand still: how the approach is ending, and why.

        "settled": every pair within blocked_distance (or the watch is off or used up),
        or within close_distance with nothing pressing on the arm (contact_torque: `_free`);
        "settling": still coming closer, or not watched for blocked_window_s yet;
        "blocked": no closer, the three pairs alike (within blocked_spread of the largest):
        the whole gripper is held back, as by a finger on top of the object;
        "limited": blocked while a joint-limit spring pushes back (limit_torque), the
        first time (the next is "stalled");
        "stalled": no closer, the pairs unlike (the arm cannot turn the gripper all the
        way, which backing off would not change), or alike and `_free`: the springs' rest.
        Fed every such tick: the window covers one unbroken stretch.
        """
        p = self.params
        d = obs.pair_distances
        largest = float(np.max(d))
        if p.blocked_distance <= 0.0 or self.backoffs >= p.max_backoffs \
                or largest <= p.blocked_distance:
            self._settling.clear()
            return "settled", ""
        window = self._settling
        window.append((obs.t, largest))
        while len(window) > 1 and window[1][0] <= obs.t - p.blocked_window_s:
            window.pop(0)
        then_t, then = window[0]
        if obs.t - then_t < p.blocked_window_s or then - largest > p.blocked_progress:
            # A block is told from a slow settle by waiting, unless there is none to tell.
            return ("settled" if self._free(obs) else "settling"), ""
        spread = (largest - float(np.min(d))) / largest
        why = (f"max pair distance {100 * largest:.1f} cm, {100 * (then - largest):.1f} cm "
               f"closer in {obs.t - then_t:.2f} s, pairs within {100 * spread:.0f}%")
        if obs.joint_limit_torque > p.limit_torque:
            why += f", joint limit pushing {obs.joint_limit_torque:.1f} Nm"
            # Held at a joint limit again after backing off once: the arm's own stop.
            return ("stalled" if self.limited_backoffs else "limited"), why
        if spread > p.blocked_spread:
            return "stalled", why
        if p.contact_torque <= 0.0 or obs.tau_ext is None:  # what presses cannot be told
            return "blocked", why
        why += f", pressed with {float(np.abs(obs.tau_ext).max()):.1f} Nm"
        # At rest within closing distance: no finger on top. (Farther: a fresh approach.)
        return ("stalled" if self._free(obs) else "blocked"), why

    def _free(self, obs: Observation) -> bool:
        """Within close_distance (or a shorter known grasp depth: a pen's pads would close
        past it) with nothing pressing on the arm (contact_torque)."""
        limit, distance = self.params.contact_torque, self.params.close_distance
        distance = distance if obs.object_depth is None else min(distance, obs.object_depth)
        return limit > 0.0 and obs.tau_ext is not None \
            and float(np.abs(obs.tau_ext).max()) <= limit and self._within(obs, distance)

    def _back_off(self, obs: Observation, why: str, search: bool = True) -> Transition:
        p = self.params
        self.backoffs += 1
        self._backoff_until = obs.t + p.backoff_s
        # Search sideways: +step, -step, +step, ... (the side of the offset is unknown).
        if search:
            self.shift = p.search_step * (1.0 if self.backoffs % 2 else -1.0)
        else:
            self.limited_backoffs += 1
            self.untilted = True
        return self._go(obs, Phase.APPROACH,
                        f"{why}: back off, alpha {100 * self.approach_alpha:.0f} cm for "
                        f"{p.backoff_s:.1f} s, shift {100 * self.shift:+.1f} cm"
                        f"{'' if search else ', the grasp untilted'} (back-off "
                        f"{self.backoffs} of {p.max_backoffs})")

    def step(self, obs: Observation) -> Decision:
        if obs.calibration and self.phase in (Phase.APPROACH, Phase.ACTIVE):
            return self._hold_for_calibration(obs)
        if (obs.hand_speed is None or self._moving(obs)) and self._escalated():
            # A hand that moves (a new approach, or the person's answer) or is lost (the
            # next handover's, out of view until it is lifted): what was escalated for
            # the last approach does not carry over.
            self._moved()
        if obs.hand_speed is not None:
            self._lost_since = None
        elif self._lost_since is None:
            self._lost_since = obs.t
        if not self._moving(obs):
            self._moving_since = None
        elif self._moving_since is None:
            self._moving_since = obs.t
        self._calibrating = False
        command = transition = None
        if not self._started:
            self._started = True
            if obs.gripper_width < self.params.open_width - 0.001:
                command = self._open()
        p = self.params
        if self.phase is Phase.APPROACH:
            if obs.t < self._backoff_until:
                pass  # backing off: let the gripper lift off before approaching again
            elif self._still(obs) and self._within(obs, p.activate_distance):
                transition = self._go(obs, Phase.ACTIVE, f"hand still ({self._speed_text(obs)})"
                                      f" and {self._distance_text(obs)} < "
                                      f"{100 * p.activate_distance:.0f} cm")
            else:
                transition = self._watch_stall(obs)
        elif self.phase is Phase.ACTIVE:
            if self._lost_too_long(obs):
                transition = self._go(obs, Phase.APPROACH,
                                      f"hand lost for {obs.t - self._lost_since:.1f} s: "
                                      f"approach again, alpha back to "
                                      f"{100 * self.alpha_open:.0f} cm")
            elif self._moving(obs) and not self._answering(obs):
                transition = self._go(obs, Phase.APPROACH,
                                      f"hand moved ({self._speed_text(obs)}): alpha back to "
                                      f"{100 * self.alpha_open:.0f} cm")
            elif self.alpha(obs.t) == 0.0 and self._still(obs) and obs.pair_distances is not None:
                state, why = self._settle(obs)
                if obs.t - self.active_since < p.close_after_s or state == "settling":
                    pass
                elif p.ask_short_s > 0.0 and not self._within(obs, p.close_distance) \
                        and self._worth_asking(obs):
                    transition = self._ask_closer(obs)
                elif state in ("blocked", "limited"):
                    transition = self._back_off(obs, f"approach blocked: {why}",
                                                search=state == "blocked")
                elif self._within(obs, p.close_distance):
                    transition = self._go(obs, Phase.CLOSING,
                                          f"active {obs.t - self.active_since:.2f} s, alpha 0"
                                          f" and {self._distance_text(obs)} < "
                                          f"{100 * p.close_distance:g} cm")
                    command = self._grasp(obs)
                else:  # stopped short of closing, the back-offs spent: a stall
                    transition = self._watch_stall(obs)
            else:
                self._settling.clear()
        elif self.phase is Phase.CLOSING:
            finished = obs.gripper_seq >= self._grasp_seq and obs.gripper_idle
            if obs.gripper_grasped and obs.gripper_seq >= self._grasp_seq:
                transition = self._go(obs, Phase.GRASPED,
                                      f"object held at width {100 * obs.gripper_width:.1f} cm")
            elif self._moving(obs) and obs.t - self._moving_since >= p.closing_move_s:
                transition = self._go(obs, Phase.APPROACH,
                                      f"hand moved while closing ({self._speed_text(obs)}): "
                                      f"reopen, alpha back to {100 * self.alpha_open:.0f} cm")
                command = self._open()
            elif finished:
                transition = self._missed(obs)
                command = self._open()
        elif self.phase is Phase.GRASPED and not obs.gripper_grasped:
            transition = self._go(obs, Phase.APPROACH, "object slipped out: reopen")
            command = self._open()
        if command is None and transition is None:
            command = self._shape(obs)
        return Decision(self.alpha(obs.t), self.phase, command, transition, self.shift,
                        self.shift_x, obs.t < self._posture_until, self.request,
                        not self.untilted, self.deeper)

    def _answering(self, obs: Observation) -> bool:
        """Asked to bring the object closer, the hand moves, and no pair is farther than
        when asked (with stall_progress to spare): the person answering, which is no new
        approach (alpha stays at 0)."""
        return bool(self.request) and self._asked_largest is not None \
            and obs.pair_distances is not None \
            and self._largest(obs) <= self._asked_largest + self.params.stall_progress

    def _worth_asking(self, obs: Observation) -> bool:
        """Not asked yet in this approach, still waiting for the answer, or the last
        answer brought it stall_progress closer. Otherwise the person's move did not help
        (the gripper itself held back, as by a finger on top): the robot's own remedies."""
        if self._asked_largest is None or self.request:
            return True
        return self._largest(obs) < self._asked_largest - self.params.stall_progress

    def _ask_closer(self, obs: Observation) -> Transition | None:
        """Stopped short of closing (the cooperative robot does, by design): ask the person
        to bring the object closer, and again every ask_short_s while it stays short (an
        unanswered or too small a move). The request ends with a close or a moving hand."""
        if self.request:
            if obs.t - self._asked_at >= self.params.ask_short_s:
                self.request = ""  # asked again from the next tick: a new request
            return None
        self.request, self._asked_at = BRING_CLOSER, obs.t
        self._asked_largest = self._largest(obs)
        self.asks += 1
        return Transition(obs.t, self.phase, self.phase,
                          f"stopped short: {self._distance_text(obs)} >= "
                          f"{100 * self.params.close_distance:g} cm, the hand still: ask the "
                          f"person to bring the object closer (ask {self.asks})", ASKED)

    def _missed(self, obs: Observation) -> Transition:
        """The grasp closed on nothing: reopen, and close the next one elsewhere."""
        self.misses += 1
        p = self.params
        if p.miss_depth > 0.0 and self.misses == 1:
            # A thin object's pads close in front of it when the target lands short along
            # the approach (where the headset's error takes a 1.2 cm pen off the 1.85 cm
            # pads); one beside them across the pads is the rarer miss: deeper first.
            self.deeper = p.miss_depth
            moved = f", the next grasp {100 * self.deeper:.1f} cm deeper"
        else:
            across = self.misses - (1 if p.miss_depth > 0.0 else 0)
            # +1, -1, +2, -2, +1, ... steps across the pads: the side is unknown.
            size = 1 + ((across - 1) // 2) % 2
            self.shift_x = p.search_step * size * (1.0 if across % 2 else -1.0)
            moved = (f", the next grasp {100 * self.shift_x:+.1f} cm across the pads"
                     if p.search_step else "")
        return self._go(obs, Phase.APPROACH, f"grasp closed on nothing (width "
                                             f"{100 * obs.gripper_width:.1f} cm): reopen"
                                             f"{moved} (miss {self.misses})")

"""The Gripper Control Module (Section III-C) on synthetic streams: every transition."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.gripper.core import GripperModule
from services.gripper.decision import Phase
from services.gripper.observation import Observation
from shared.params import GripperModuleParams

DT = 0.001


class Stream:
    """Feeds a GripperModule with observations over time and keeps what it decided."""

    def __init__(self, params: GripperModuleParams | None = None) -> None:
        self.module = GripperModule(params or GripperModuleParams(), alpha_open=0.10)
        self.t = 0.0
        self.width, self.grasped, self.idle, self.seq = 0.08, False, True, 0
        self.limit_torque = 0.0  # the controller's largest joint-limit spring torque (Nm)
        self.object_width: float | None = None  # the held object's grasp width (m)
        self.object_depth: float | None = None  # how far short its grasp may close (m)
        self.tau_ext: np.ndarray | None = None  # the robot's external torque (Nm)
        self.decisions = []

    def run(self, seconds: float, speed: float | None, distance) -> None:
        """distance: every pair's (m), or the three pairs' (left, right, base), or None."""
        for _ in range(round(seconds / DT)):
            d = None if distance is None else np.broadcast_to(distance, (3,)).astype(float)
            obs = Observation(self.t, speed, d, self.width, self.grasped, self.idle,
                              self.seq, self.limit_torque, object_width=self.object_width,
                              object_depth=self.object_depth, tau_ext=self.tau_ext)
            decision = self.module.step(obs)
            if decision.command is not None:
                self.seq = self.module.command_seq  # the hand accepts it at once
                self.idle = False
                self.last_command = decision.command
            self.decisions.append(decision)
            self.t += DT

    def transitions(self):
        return [(d.transition.source, d.transition.target, d.transition.reason)
                for d in self.decisions if d.transition is not None]

    @property
    def last_transition_t(self) -> float:
        return next(d.transition.t for d in reversed(self.decisions) if d.transition)

    @property
    def phase(self) -> Phase:
        return self.module.phase

    @property
    def alpha(self) -> float:
        return self.decisions[-1].alpha


def test_stays_in_approach_while_the_hand_moves_or_the_gripper_is_far():
    s = Stream()
    s.run(0.5, speed=0.20, distance=0.05)  # close but the hand moves
    s.run(0.5, speed=0.01, distance=0.15)  # still but 15 cm away
    s.run(0.5, speed=None, distance=0.02)  # hand not tracked
    assert s.phase is Phase.APPROACH and not s.transitions()
    assert s.alpha == pytest.approx(0.10)


def test_activates_when_the_hand_is_still_and_every_pair_within_10cm():
    s = Stream()
    s.run(0.2, speed=0.049, distance=0.099)
    (source, target, reason), = s.transitions()
    assert (source, target) == (Phase.APPROACH, Phase.ACTIVE)
    assert "4.9 cm/s" in reason and "9.9 cm" in reason


def test_alpha_ramps_from_10cm_to_zero_while_active():
    s = Stream()
    s.run(0.001, speed=0.0, distance=0.08)  # activates at t = 0
    s.run(0.5, speed=0.0, distance=0.08)    # 8 cm: too far to close
    assert s.alpha == pytest.approx(0.05, abs=0.002)
    s.run(0.6, speed=0.0, distance=0.08)
    assert s.alpha == 0.0
    alphas = [d.alpha for d in s.decisions]
    assert np.all(np.diff(alphas) <= 1e-12)
    assert s.phase is Phase.ACTIVE  # still 8 cm away: no closing


def test_closes_only_after_1s_active_and_within_5cm():
    s = Stream()
    s.run(0.999, speed=0.0, distance=0.03)
    assert s.phase is Phase.ACTIVE
    s.run(0.01, speed=0.0, distance=0.03)
    assert s.phase is Phase.CLOSING
    assert s.last_command.action == "grasp"
    source, target, reason = s.transitions()[-1]
    assert (source, target) == (Phase.ACTIVE, Phase.CLOSING) and "3.0 cm < 5 cm" in reason
    # The grasp succeeds for anything between 5 mm and the open width.
    c = s.last_command
    assert c.width - c.epsilon_inner == pytest.approx(0.005)
    assert c.width + c.epsilon_outer == pytest.approx(0.08)


def test_completes_when_the_hand_reports_the_object_held():
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    s.width, s.grasped = 0.045, True
    s.run(0.01, speed=0.0, distance=0.02)
    assert s.phase is Phase.GRASPED and s.alpha == 0.0
    assert "4.5 cm" in s.transitions()[-1][2]


def test_one_fast_speed_estimate_of_a_still_hand_does_not_reopen_closing_fingers():
    # Seen in a handover fed through the page: one 5.2 cm/s estimate of a still hand
    # reopened the closing fingers and the box fell.
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    assert s.phase is Phase.CLOSING
    s.run(0.04, speed=0.052, distance=0.02)  # shorter than closing_move_s (0.05 s)
    s.run(0.01, speed=0.01, distance=0.02)
    s.run(0.04, speed=0.052, distance=0.02)  # again: the count starts afresh
    assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"
    s.run(0.02, speed=0.052, distance=0.02)  # 0.06 s on end: a move
    assert s.phase is Phase.APPROACH and s.last_command.action == "move"


def test_a_hand_that_moves_while_closing_resets_alpha_and_reopens():
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    assert s.phase is Phase.CLOSING
    s.run(0.06, speed=0.12, distance=0.06)  # pulled away (Experiment II) for 60 ms
    assert s.phase is Phase.APPROACH
    assert s.alpha == pytest.approx(0.10)
    assert s.last_command.action == "move" and s.last_command.width == pytest.approx(0.08)
    assert "hand moved while closing (|v_h| = 12.0 cm/s)" in s.transitions()[-1][2]
    # ... and the handover carries on: still again, close again, grasp again.
    s.idle = True
    s.run(1.2, speed=0.0, distance=0.02)
    assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"


def test_a_hand_that_moves_while_active_resets_alpha():
    s = Stream()
    s.run(0.5, speed=0.0, distance=0.08)
    s.run(0.01, speed=0.2, distance=0.08)
    assert s.phase is Phase.APPROACH and s.alpha == pytest.approx(0.10)


def test_a_grasp_on_nothing_reopens_and_tries_again():
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    s.width, s.idle = 0.0, True  # closed fully, not grasped
    s.run(DT, speed=0.0, distance=0.02)
    assert s.phase is Phase.APPROACH and s.last_command.action == "move"
    assert "closed on nothing" in s.transitions()[-1][2]
    s.run(DT, speed=0.0, distance=0.02)  # still close and still: active again at once
    assert s.phase is Phase.ACTIVE and s.alpha == pytest.approx(0.10)


def test_an_object_that_slips_out_reopens():
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    s.grasped = True
    s.run(0.01, speed=0.0, distance=0.02)
    s.grasped = False
    s.run(DT, speed=0.0, distance=0.02)
    assert s.phase is Phase.APPROACH and s.last_command.action == "move"
    assert "slipped" in s.transitions()[-1][2]


def test_pair_distances_older_than_the_hands_report_do_not_activate():
    # Seen in the soak: simbot's next handover reopened the fingers and moved the arm
    # back to its start; the report reached the module with the controller's newest
    # status still from the arm at the last grasp (0.2 cm), and the module activated at
    # once, 60 cm from the new hand: a 13 s timeout.
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    s.grasped = True
    s.run(0.01, speed=0.0, distance=0.02)
    at_grasp = np.full(3, 0.002)

    def step(status_stamp: float, report_stamp: float, distances=at_grasp):
        obs = Observation(s.t, 0.0, distances, 0.08, False, True, s.seq)._replace(
            status_stamp=status_stamp, report_stamp=report_stamp)
        decision = s.module.step(obs)
        s.t += DT
        return decision

    report_t = s.t + 0.003  # the report is newer than the state handled with it
    assert "slipped" in step(s.t - DT, report_t).transition.reason
    for _ in range(5):  # statuses from before the report: not this approach's
        assert step(report_t - DT, report_t).transition is None
    assert s.phase is Phase.APPROACH
    # The status of the arm at its start: far; then one close enough, measured now.
    assert step(report_t, report_t, np.full(3, 0.6)).transition is None
    assert step(s.t, report_t).transition.target is Phase.ACTIVE


def test_opens_a_closed_gripper_at_start():
    s = Stream()
    s.width = 0.01
    s.run(0.001, speed=None, distance=None)
    assert s.last_command.action == "move" and s.module.command_seq == 1


BLOCKED = GripperModuleParams(close_distance=0.035, alpha_rate=0.2, blocked_distance=0.015,
                              search_step=0.01)


def test_a_stalled_approach_backs_off_and_searches_sideways_instead_of_closing():
    s = Stream(BLOCKED)
    s.run(1.002, speed=0.0, distance=0.027)  # a finger on top of the object: stuck at 2.7 cm
    _, (source, target, reason) = s.transitions()
    assert (source, target) == (Phase.ACTIVE, Phase.APPROACH)
    assert "approach blocked: max pair distance 2.7 cm" in reason and "back-off 1 of 2" in reason
    assert s.alpha == pytest.approx(0.10) and s.decisions[-1].shift == pytest.approx(0.01)
    assert s.module.command_seq == 0  # no grasp on the object's edge
    # It lifts off for backoff_s before approaching again, even though still and near.
    s.run(0.45, speed=0.0, distance=0.027)
    assert s.phase is Phase.APPROACH
    s.run(0.1, speed=0.0, distance=0.027)
    assert s.phase is Phase.ACTIVE
    # Blocked again on the shifted side: the other side next.
    s.run(1.1, speed=0.0, distance=0.027)
    assert "back-off 2 of 2" in s.transitions()[-1][2]
    assert s.decisions[-1].shift == pytest.approx(-0.01)
    # Out of back-offs: it closes as the paper's module does, and keeps the last shift.
    s.run(0.6, speed=0.0, distance=0.027)
    s.run(1.1, speed=0.0, distance=0.027)
    assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"
    assert s.decisions[-1].shift == pytest.approx(-0.01)


def test_a_settling_approach_is_not_blocked_and_closes_once_within_blocked_distance():
    s = Stream(BLOCKED)
    distance = 0.03
    while distance > 0.012:  # 1 cm/s: 2.5 mm per 0.25 s window, more than 2 mm
        s.run(0.05, speed=0.0, distance=distance)
        assert s.phase is not Phase.CLOSING or distance < 0.015
        distance -= 0.0005
    assert [t for _, t, _ in s.transitions()] == [Phase.ACTIVE, Phase.CLOSING]
    assert s.decisions[-1].shift == 0.0


def test_a_stall_with_unlike_pairs_is_a_turn_the_arm_cannot_make_and_it_closes():
    s = Stream(BLOCKED)
    s.run(1.3, speed=0.0, distance=(0.032, 0.012, 0.02))  # one finger point lags: a turn
    assert [t for _, t, _ in s.transitions()] == [Phase.ACTIVE, Phase.CLOSING]
    assert s.module.backoffs == 0


def test_a_block_against_a_joint_limit_backs_off_without_moving_sideways():
    s = Stream(BLOCKED)
    s.limit_torque = 5.0  # joint 7 in its limit spring's dead zone: the turn stops short
    s.run(1.002, speed=0.0, distance=0.022)  # pairs alike, as for a finger on the object
    _, (source, target, reason) = s.transitions()
    assert (source, target) == (Phase.ACTIVE, Phase.APPROACH)
    assert "joint limit pushing 5.0 Nm" in reason and "back-off 1 of 2" in reason
    assert s.alpha == pytest.approx(0.10) and s.decisions[-1].shift == 0.0
    # Held at the limit again: the arm's own stop, so it closes there, still unshifted.
    s.run(2.0, speed=0.0, distance=0.022)
    assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"
    assert s.module.backoffs == 1 and s.decisions[-1].shift == 0.0


def test_a_block_against_a_joint_limit_drops_the_grasps_tilt_until_the_hand_moves():
    s = Stream(BLOCKED)
    s.run(0.5, speed=0.0, distance=0.2)
    assert s.decisions[-1].tilt  # approaching freely: the controller may tilt the grasp
    s.limit_torque = 2.6  # Experiment II seed 1003: joints 4 and 7 in their limit springs
    s.run(1.502, speed=0.0, distance=0.053)
    _, (_, target, reason) = s.transitions()
    assert target is Phase.APPROACH and "the grasp untilted" in reason
    assert not s.decisions[-1].tilt
    s.limit_torque = 0.0
    s.run(0.5, speed=0.0, distance=0.053)  # the next approach, untilted
    assert not s.decisions[-1].tilt
    s.run(0.01, speed=0.2, distance=0.3)  # the person moves: a new approach, tilted again
    assert s.decisions[-1].tilt
    # A block with the pairs alike and no joint limit: a finger on the object, the tilt
    # stays (the back-off searches sideways instead).
    b = Stream(BLOCKED)
    b.run(1.002, speed=0.0, distance=0.022)
    assert b.phase is Phase.APPROACH and "back-off 1 of 2" in b.transitions()[-1][2]
    assert all(d.tilt for d in b.decisions)


FELT = dataclasses.replace(BLOCKED, contact_torque=2.0)


def test_stopped_short_with_nothing_pressing_it_closes_instead_of_backing_off():
    s = Stream(FELT)
    s.tau_ext = np.array([0.0, 0.4, 0.0, -0.3, 0.0, 0.1, 0.0])  # the estimate's noise
    s.run(1.002, speed=0.0, distance=0.022)  # pairs alike, 2.2 cm short: the springs' rest
    assert [t for _, t, _ in s.transitions()] == [Phase.ACTIVE, Phase.CLOSING]
    assert s.module.backoffs == 0 and s.last_command.action == "grasp"


def test_still_settling_within_closing_distance_with_nothing_pressing_it_closes_on_time():
    # Coming 1 cm/s closer (more than blocked_progress a window) at 2-3 cm: without the
    # external torque the module waits to tell a block from a settle; with it, nothing
    # presses, so there is no block to tell and it closes at close_after_s.
    felt, guessed = Stream(FELT), Stream(BLOCKED)
    felt.tau_ext = guessed.tau_ext = np.zeros(7)
    for step in range(22):  # 1.1 s, from 3 cm to 2 cm
        for s in (felt, guessed):
            s.run(0.05, speed=0.0, distance=0.03 - 0.0005 * step)
    closing = [why for (_, to, why) in felt.transitions() if to is Phase.CLOSING]
    assert closing and "active 1.00 s" in closing[0], felt.transitions()
    assert guessed.phase is Phase.ACTIVE  # still waiting for the settle to end


def test_a_thin_objects_grasp_depth_keeps_it_from_closing_early_past_it():
    # A pen's generated grasp: its pads meet it only within 1.3 cm short of the grasp.
    # Settling 2-3 cm short with nothing pressing, the module closed at close_after_s
    # (the test above), and would close over the pen; with the depth known it waits.
    thin, wide = Stream(FELT), Stream(FELT)
    thin.object_depth, wide.object_depth = 0.013, 0.05
    for s in (thin, wide):
        s.tau_ext = np.zeros(7)
        for step in range(22):
            s.run(0.05, speed=0.0, distance=0.03 - 0.0005 * step)
    assert wide.phase is Phase.CLOSING  # deeper than close_distance: as without it
    assert thin.phase is Phase.ACTIVE
    thin.run(0.6, speed=0.0, distance=0.012)  # within its depth: it closes
    assert thin.phase is Phase.CLOSING


def test_a_known_grasp_thinner_than_min_object_width_is_held_when_squeezed():
    # A 6 mm wrench reads 5 mm between the pads: at min_object_width (5 mm) the hand
    # would report nothing held. The grasp command's band starts at 60 % of a thinner
    # known grasp; a wider one keeps min_object_width.
    lows = {}
    for width in (0.006, 0.05, None):
        s = Stream(FELT)
        s.object_width, s.tau_ext = width, np.zeros(7)
        s.run(1.2, speed=0.0, distance=0.01)
        assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"
        lows[width] = s.last_command.width - s.last_command.epsilon_inner
    assert lows[0.006] == pytest.approx(0.0036)
    assert lows[0.05] == pytest.approx(0.005) and lows[None] == pytest.approx(0.005)


def test_stopped_beyond_closing_distance_it_backs_off_pressed_or_not():
    s = Stream(FELT)
    s.tau_ext = np.zeros(7)  # nothing touches it, 4 cm short (the cooperative robot's
    s.run(1.002, speed=0.0, distance=0.04)  # springs): a fresh approach comes closer
    assert s.phase is Phase.APPROACH and "back-off 1 of 2" in s.transitions()[-1][2]


def test_a_finger_pressing_on_the_object_still_backs_off():
    s = Stream(FELT)
    s.tau_ext = np.array([0.0, -14.0, 0.0, 6.0, 0.0, 0.5, 0.0])  # a finger on the box top
    s.run(1.002, speed=0.0, distance=0.022)
    reason = s.transitions()[-1][2]
    assert s.phase is Phase.APPROACH and "back-off 1 of 2" in reason
    assert "pressed with 14.0 Nm" in reason
    # A robot that reports no external torque: a block is a block, as without the watch.
    r = Stream(FELT)
    r.run(1.002, speed=0.0, distance=0.022)
    assert r.phase is Phase.APPROACH and r.module.backoffs == 1


def test_without_blocked_distance_it_closes_on_a_stalled_approach_as_the_paper_does():
    s = Stream(GripperModuleParams(close_distance=0.035, alpha_rate=0.2))
    s.run(1.1, speed=0.0, distance=0.027)
    assert s.phase is Phase.CLOSING and s.decisions[-1].shift == 0.0


def test_blocked_parameters_are_checked():
    with pytest.raises(ValueError, match="search_step"):
        GripperModuleParams(search_step=-0.01)
    with pytest.raises(ValueError, match="max_backoffs"):
        GripperModuleParams(max_backoffs=-1)
    with pytest.raises(ValueError, match="contact_torque"):
        GripperModuleParams(contact_torque=-1.0)


def test_a_calibration_target_is_held_open_and_never_grasped():
    """The bridge's robot-assisted calibration: alpha 0 (the arm goes to the pose), the
    fingers open once, no closing however still and close the target is; afterwards the
    module starts from approach."""
    s = Stream()
    s.run(0.3, speed=0.0, distance=0.02)  # still and close: active
    assert s.phase is Phase.ACTIVE
    decisions = []
    for _ in range(3000):
        obs = Observation(s.t, 0.0, np.full(3, 0.001), s.width, False, True, s.seq, 0.0,
                          calibration=True)
        decisions.append(s.module.step(obs))
        s.t += DT
    assert all(d.alpha == 0.0 for d in decisions)
    assert s.module.phase is Phase.APPROACH
    assert [d.command.action for d in decisions if d.command is not None] == ["move"]
    s.run(0.05, speed=0.2, distance=0.3)  # a hand again
    assert s.phase is Phase.APPROACH and s.alpha == pytest.approx(0.10)


def test_a_calibration_target_does_not_open_a_gripper_holding_an_object():
    s = Stream()
    s.run(1.1, speed=0.0, distance=0.02)
    s.width, s.grasped = 0.045, True
    s.run(0.01, speed=0.0, distance=0.02)
    assert s.phase is Phase.GRASPED
    obs = Observation(s.t, 0.0, np.full(3, 0.001), s.width, True, True, s.seq, 0.0,
                      calibration=True)
    decision = s.module.step(obs)
    assert decision.command is None and s.module.phase is Phase.GRASPED


def test_a_grasp_on_nothing_moves_the_next_one_across_the_pads():
    s = Stream(BLOCKED)  # search_step 1 cm
    shifts = []
    for _ in range(4):
        s.run(1.1, speed=0.0, distance=0.005)  # settled: it closes
        assert s.phase is Phase.CLOSING
        s.width, s.idle = 0.0, True  # closed fully on nothing
        s.run(DT, speed=0.0, distance=0.005)
        assert s.phase is Phase.APPROACH and "closed on nothing" in s.transitions()[-1][2]
        shifts.append(s.decisions[-1].shift_x)
        s.width, s.idle = 0.08, True  # reopened
    # Each miss closes the next grasp elsewhere: one step each side, then two.
    assert shifts == pytest.approx([0.01, -0.01, 0.02, -0.02])
    assert "the next grasp -2.0 cm across the pads (miss 4)" in s.transitions()[-1][2]
    assert s.decisions[-1].shift == 0.0  # the blocked-approach search is a separate one


def test_a_grasp_on_nothing_goes_deeper_first_then_across_the_pads():
    # A thin object's pads close in front of it when the target lands short: the grasp
    # after the first miss goes miss_depth deeper, and the controller is told so.
    s = Stream(dataclasses.replace(BLOCKED, miss_depth=0.01))
    offsets = []
    for _ in range(3):
        s.run(1.1, speed=0.0, distance=0.005)
        assert s.phase is Phase.CLOSING
        s.width, s.idle = 0.0, True
        s.run(DT, speed=0.0, distance=0.005)
        assert s.phase is Phase.APPROACH and "closed on nothing" in s.transitions()[-1][2]
        offsets.append((s.decisions[-1].deeper, s.decisions[-1].shift_x))
        s.width, s.idle = 0.08, True
    assert offsets == [(0.01, 0.0), (0.01, 0.01), (0.01, -0.01)]
    misses = [r for _, _, r in s.transitions() if "closed on nothing" in r]
    assert "the next grasp 1.0 cm deeper (miss 1)" in misses[0]
    assert "the next grasp +1.0 cm across the pads (miss 2)" in misses[1]
    assert all(d.deeper == 0.01 for d in s.decisions[-20:])  # kept through the approach


def test_a_handover_that_held_leaves_no_search_offset_to_the_next():
    # A session hands over again and again: one handover's misses (deeper, then across
    # the pads) found that object; the next is approached where the headset puts it.
    s = Stream(dataclasses.replace(BLOCKED, miss_depth=0.01))
    for _ in range(2):  # two misses: 1 cm deeper, then 1 cm across
        s.run(1.1, speed=0.0, distance=0.005)
        s.width, s.idle = 0.0, True
        s.run(DT, speed=0.0, distance=0.005)
        s.width, s.idle = 0.08, True
    assert (s.decisions[-1].deeper, s.decisions[-1].shift_x) == (0.01, 0.01)
    s.run(1.1, speed=0.0, distance=0.005)
    assert s.phase is Phase.CLOSING
    s.width, s.grasped = 0.02, True
    s.run(DT, speed=0.0, distance=0.005)
    assert s.phase is Phase.GRASPED
    s.width, s.grasped = 0.08, False  # taken from the fingers: the next handover
    s.run(DT, speed=0.0, distance=0.3)
    assert s.phase is Phase.APPROACH
    assert (s.decisions[-1].deeper, s.decisions[-1].shift_x, s.decisions[-1].shift) == \
        (0.0, 0.0, 0.0)
    s.run(1.1, speed=0.0, distance=0.005)  # its first miss goes deeper again, not across
    s.width, s.idle, s.grasped = 0.0, True, False
    s.run(DT, speed=0.0, distance=0.005)
    assert "1.0 cm deeper (miss 1)" in s.transitions()[-1][2]


STALLING = GripperModuleParams(stall_window_s=1.5, stall_progress=0.01, reseed_alpha=0.02,
                               posture_s=2.0)


def test_a_stalled_approach_escalates_reseed_then_posture_then_asks_the_person():
    s = Stream(STALLING)
    for d in np.linspace(0.30, 0.13, 1000):  # coming closer for 1 s
        s.run(DT, speed=0.0, distance=d)
    # Then stuck 3 cm short of activation: 1.5 s after it last came 1 cm closer (at
    # 14 cm, 59 ms before the ramp's end) it escalates.
    s.run(1.4, speed=0.0, distance=0.13)
    assert s.transitions() == [] and s.alpha == pytest.approx(0.10)
    s.run(0.1, speed=0.0, distance=0.13)
    (source, target, reason), = s.transitions()
    assert source is target is Phase.APPROACH
    assert "approach stalled: max pair distance 13.0 cm, no 1 cm closer in 1.5 s" in reason
    assert "re-seed the pre-grasp nearer the object (alpha 2 cm) (step 1 of 3)" in reason
    # The pre-grasp 2 cm from the grasp instead of 10, for the rest of this approach.
    s.run(1.4, speed=0.0, distance=0.125)
    assert s.alpha == pytest.approx(0.02) and s.phase is Phase.APPROACH
    assert not s.decisions[-1].posture and s.decisions[-1].request == ""
    # Stuck again, 1.5 s: the posture push for 2 s.
    s.run(0.2, speed=0.0, distance=0.125)
    assert "push the arm's posture away from its joint limits for 2.0 s (step 2 of 3)" \
        in s.transitions()[1][2]
    assert s.decisions[-1].posture and s.alpha == pytest.approx(0.02)
    s.run(s.last_transition_t + 1.99 - s.t, speed=0.0, distance=0.12)
    assert s.decisions[-1].posture and len(s.transitions()) == 2
    # Still stuck once the push is over: ask the person, and keep asking.
    s.run(0.02, speed=0.0, distance=0.12)
    assert "ask the person to bring the object closer (step 3 of 3)" in s.transitions()[-1][2]
    assert s.decisions[-1].request == "bring_closer" and not s.decisions[-1].posture
    s.run(5.0, speed=0.0, distance=0.12)
    assert len(s.transitions()) == 3 and s.decisions[-1].request == "bring_closer"
    # The person brings it: the hand moves, the request ends, the pre-grasp is the open
    # one again, and the module activates.
    s.run(0.5, speed=0.2, distance=0.06)
    assert s.decisions[-1].request == "" and s.module.escalation == 0
    assert s.alpha == pytest.approx(0.10)
    s.run(0.01, speed=0.0, distance=0.06)
    assert s.phase is Phase.ACTIVE


def test_a_stall_short_of_closing_escalates_without_leaving_active():
    s = Stream(STALLING)
    s.run(1.0, speed=0.0, distance=0.06)  # active, alpha 10 cm -> 0 in 1 s
    assert s.phase is Phase.ACTIVE
    s.run(1.6, speed=0.0, distance=0.06)  # 6 cm: never within the 5 cm to close
    (source, target, reason), = s.transitions()[1:]
    assert source is target is Phase.ACTIVE and "step 1 of 3" in reason
    assert s.alpha == 0.0  # the ramp is not restarted
    s.run(1.5, speed=0.0, distance=0.06)
    assert "step 2 of 3" in s.transitions()[-1][2] and s.decisions[-1].posture
    assert s.phase is Phase.ACTIVE and s.alpha == 0.0
    # The push brings it within reach: it closes, and the escalation is over.
    s.run(0.1, speed=0.0, distance=0.04)
    assert s.phase is Phase.CLOSING and not s.decisions[-1].posture
    assert s.module.escalation == 0


def test_an_approach_that_keeps_coming_closer_never_stalls():
    s = Stream(STALLING)
    # 1.2 cm every 1.4 s, from 40 cm: slow, but never 1.5 s without 1 cm.
    for d in np.arange(0.40, 0.11, -0.012):
        s.run(1.4, speed=0.0, distance=d)
    assert s.transitions() == [] and s.module.escalation == 0


def test_a_moving_or_untracked_hand_is_no_stall():
    s = Stream(STALLING)
    s.run(3.0, speed=0.2, distance=0.13)  # the person still moving the object
    s.run(3.0, speed=None, distance=0.13)  # or out of view
    assert s.transitions() == []


def test_without_stall_window_a_stuck_approach_waits_as_the_paper_does():
    s = Stream(GripperModuleParams())
    s.run(8.0, speed=0.0, distance=0.13)
    assert s.transitions() == [] and s.alpha == pytest.approx(0.10)


BLOCKED_AND_STALLING = dataclasses.replace(BLOCKED, stall_window_s=1.5)


def test_time_spent_active_or_backing_off_is_not_counted_as_a_stall():
    s = Stream(BLOCKED_AND_STALLING)
    s.run(1.2, speed=0.0, distance=0.11)  # approaching, then 11 cm
    s.run(0.01, speed=0.0, distance=0.09)  # active
    s.run(1.3, speed=0.0, distance=0.09)  # alpha at 0, blocked at 9 cm: a back-off
    assert [t[1] for t in s.transitions()] == [Phase.ACTIVE, Phase.APPROACH]
    # Backing off for 0.5 s, then approaching at 11 cm again: a stall needs 1.5 s of it.
    s.run(1.4, speed=0.0, distance=0.11)
    assert len(s.transitions()) == 2
    s.run(0.7, speed=0.0, distance=0.11)
    assert "step 1 of 3" in s.transitions()[-1][2]


def test_an_escalated_approach_does_not_carry_over_to_the_next_handover():
    s = Stream(STALLING)
    s.run(3.2, speed=0.0, distance=0.13)  # stalled twice: re-seeded, then pushing
    assert s.module.escalation == 2 and s.alpha == pytest.approx(0.02)
    s.run(0.5, speed=None, distance=None)  # the hand out of view (between handovers)
    assert s.module.escalation == 0 and not s.decisions[-1].posture
    s.run(0.01, speed=0.0, distance=0.13)  # the next approach: the open pre-grasp again
    assert s.alpha == pytest.approx(0.10)
    # And a handover that completes after a re-seed leaves the next one the open one too.
    s.run(1.6, speed=0.0, distance=0.13)
    assert s.alpha == pytest.approx(0.02)
    s.run(0.01, speed=0.0, distance=0.005)
    s.run(1.1, speed=0.0, distance=0.005)  # active 1 s: it closes
    assert s.phase is Phase.CLOSING
    s.grasped, s.idle = True, True
    s.run(0.01, speed=0.0, distance=0.005)
    assert s.phase is Phase.GRASPED and s.module.approach_alpha == pytest.approx(0.10)


def test_active_with_the_hand_lost_too_long_it_approaches_again():
    s = Stream(dataclasses.replace(STALLING, lost_reset_s=0.5))
    s.run(1.2, speed=0.0, distance=0.05)  # active, alpha at 0
    assert s.phase is Phase.ACTIVE and s.alpha == 0.0
    s.run(0.3, speed=None, distance=None)  # a short loss: it waits, as the paper's does
    s.run(0.01, speed=0.0, distance=0.05)
    assert s.phase is Phase.ACTIVE
    s.run(0.51, speed=None, distance=None)  # lost 0.5 s: it may come back anywhere
    assert s.phase is Phase.APPROACH and "hand lost for 0.5 s" in s.transitions()[-1][2]
    assert s.alpha == pytest.approx(0.10)


ASKING = dataclasses.replace(BLOCKED, close_distance=0.02, ask_short_s=1.0)


def _asked(s: Stream, distance: float) -> None:
    """Active and stopped short at `distance`: the cooperative robot's first request."""
    s.run(1.002, speed=0.0, distance=distance)
    (_, _, activated), (source, target, reason) = s.transitions()
    assert source is target is Phase.ACTIVE
    assert (f"stopped short: max pair distance {100 * distance:.1f} cm >= 2 cm, the hand "
            f"still: ask the person to bring the object closer (ask 1)") == reason
    assert next(d.transition for d in reversed(s.decisions) if d.transition).event \
        == "asked_closer"
    assert s.decisions[-1].request == "bring_closer" and s.alpha == 0.0
    assert s.module.command_seq == 0  # neither a grasp short of the object nor a back-off


def test_the_cooperative_robot_stopped_short_asks_the_person_before_backing_off():
    s = Stream(ASKING)
    _asked(s, 0.027)  # the authoritative module backs off here (the test above)
    # The person answers: the hand moves, the pairs come closer. That is no new
    # approach: alpha stays at 0, and the request stays until the fingers close.
    for d in np.linspace(0.027, 0.012, 300):
        s.run(DT, speed=0.08, distance=d)
    assert s.phase is Phase.ACTIVE and s.alpha == 0.0
    assert s.decisions[-1].request == "bring_closer"
    s.run(0.01, speed=0.0, distance=0.012)
    assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"
    assert s.decisions[-1].request == ""


def test_an_answer_that_brings_it_closer_is_followed_by_another_request():
    s = Stream(ASKING)
    _asked(s, 0.045)
    asked_at = s.last_transition_t
    for d in np.linspace(0.045, 0.03, 200):
        s.run(DT, speed=0.08, distance=d)
    s.run(asked_at + 1.0 - s.t, speed=0.0, distance=0.03)  # still short, 1 s after asking
    assert len(s.transitions()) == 2
    s.run(0.005, speed=0.0, distance=0.03)
    assert "(ask 2)" in s.transitions()[-1][2] and s.decisions[-1].request == "bring_closer"


def test_an_answer_that_brings_it_no_closer_leaves_the_robot_to_back_off():
    s = Stream(ASKING)
    _asked(s, 0.027)
    s.run(1.005, speed=0.0, distance=0.027)  # no answer, or one that did not help
    source, target, reason = s.transitions()[-1]
    assert (source, target) == (Phase.ACTIVE, Phase.APPROACH)
    assert "approach blocked" in reason and "back-off 1 of 2" in reason
    assert s.decisions[-1].request == ""


def test_a_hand_moving_away_while_asked_is_a_new_approach_and_ends_the_request():
    s = Stream(ASKING)
    _asked(s, 0.027)
    s.run(0.01, speed=0.1, distance=0.05)
    source, target, reason = s.transitions()[-1]
    assert (source, target) == (Phase.ACTIVE, Phase.APPROACH) and "hand moved" in reason
    assert s.decisions[-1].request == "" and s.alpha == pytest.approx(0.10)


def test_without_ask_short_s_the_module_never_asks_when_stopped_short():
    s = Stream(dataclasses.replace(ASKING, ask_short_s=0.0))
    s.run(1.002, speed=0.0, distance=0.027)
    assert "back-off 1 of 2" in s.transitions()[-1][2]
    assert all(d.request == "" for d in s.decisions)


PRESHAPED = GripperModuleParams(preshape_margin=0.03)


def test_the_fingers_preshape_to_the_objects_width_while_approaching():
    s = Stream(PRESHAPED)
    s.run(0.01, speed=0.2, distance=0.3)  # no object named yet: open as they are
    assert s.module.command_seq == 0
    s.object_width = 0.036  # the banana's (the catalog's grasp width)
    s.run(DT, speed=0.2, distance=0.3)
    assert s.last_command.action == "move" and s.last_command.width == pytest.approx(0.066)
    s.width, s.idle = 0.066, True
    s.run(0.5, speed=0.2, distance=0.3)  # shaped: no more commands
    assert s.module.command_seq == 1
    s.object_width = 0.07  # a wider object than the margin allows: open_width at most
    s.run(DT, speed=0.2, distance=0.3)
    assert s.last_command.width == pytest.approx(0.08)


def test_a_reopen_after_a_miss_goes_to_the_preshape_and_a_calibration_opens_fully():
    s = Stream(PRESHAPED)
    s.object_width = 0.036
    s.run(DT, speed=0.2, distance=0.3)
    s.width, s.idle = 0.066, True
    s.run(1.1, speed=0.0, distance=0.02)  # active, alpha at 0, within 5 cm: closing
    assert s.phase is Phase.CLOSING and s.last_command.action == "grasp"
    s.width, s.idle = 0.001, True  # closed on nothing
    s.run(DT, speed=0.0, distance=0.02)
    assert "closed on nothing" in s.transitions()[-1][2]
    assert s.last_command.action == "move" and s.last_command.width == pytest.approx(0.066)
    decision = s.module.step(Observation(s.t, 0.0, np.full(3, 0.02), 0.066, False, True,
                                         s.module.command_seq, calibration=True,
                                         object_width=0.036))
    # The person pinches between the fingertips: fully open.
    assert decision.command.action == "move" and decision.command.width == pytest.approx(0.08)

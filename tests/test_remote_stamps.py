"""The robot side's receive path for hand targets stamped by another machine's clock:
mapped into the robot's clock on receipt (shared.clock.RemoteClock.restamp, as the hosts
do), a target from a bridge whose clock is 3 s ahead or behind is fresh while it comes
and stale once it stops, for the controller stack and for the gripper module."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from services.controller.stack import ControlStack, RobotState
from services.gripper.observation import observe
from shared import messages as m
from shared.clock import RemoteClock
from shared.geometry import matrix_to_pose
from shared.kinematics import FrankaKinematics
from shared.robot import READY_Q

T0 = 1.78e9  # the robot's clock at the start of the script (s)
LATENCY_S = 0.0008


def _state(t: float, seq: int) -> RobotState:
    return RobotState(t, seq, READY_Q.copy(), np.zeros(7), 0.08, False)


def _target(stamp: float, speed: float = 0.0) -> m.HandTarget:
    tcp = FrankaKinematics().tcp_pose(READY_Q)
    tcp[0, 3] += 0.05  # 5 cm in front of the gripper: a small first energy
    pose = matrix_to_pose(tcp)
    return m.HandTarget(stamp=stamp, grasp_pose=pose, twist=np.array([speed, 0, 0, 0, 0, 0.0]),
                        palm_pose=pose, tracking=True, object="banana")


@pytest.mark.parametrize("bridge_ahead_s", [3.0, -3.0])
def test_the_stack_tracks_a_remote_target_while_it_comes_and_holds_once_it_stops(
        profile, bridge_ahead_s):
    counts = collections.Counter()
    stack = ControlStack(profile.controller, count=lambda name, n=1: counts.update({name: n}))
    clock = RemoteClock()
    target, seq, received = None, 0, None
    for k in range(300):  # 0.3 s of 1 kHz ticks, a target every 11 ms
        t = T0 + k * 0.001
        if k % 11 == 0:
            sent = _target(t - LATENCY_S + bridge_ahead_s)  # the bridge's own clock
            target, received = clock.restamp(sent, t), t
        tick = stack.tick(_state(t, seq), target)
        seq += 1
        assert tick.tracking or not stack.armed
    assert stack.armed and counts["stale_target_ticks"] == 0
    timeout = profile.controller.target_timeout_s
    # The bridge stops (killed, the link cut) after the target received last: within the
    # timeout the arm still tracks it, then holds.
    t = received + timeout - 0.01
    assert stack.tick(_state(t, seq), target).tracking
    t = received + timeout + 0.01
    tick = stack.tick(_state(t, seq + 1), target)
    assert not tick.tracking and counts["stale_target_ticks"] == 1
    assert tick.has_target  # it holds the last tracked target, it does not drop it


def test_a_target_delayed_in_transit_is_stale_on_arrival(profile):
    """A target queued for 1 s (a link cut) and delivered afterwards is as old as it is."""
    counts = collections.Counter()
    stack = ControlStack(profile.controller, count=lambda name, n=1: counts.update({name: n}))
    clock = RemoteClock()
    for k in range(100):
        t = T0 + k * 0.011
        clock.restamp(_target(t - LATENCY_S + 3.0), t)
    t = T0 + 100 * 0.011 + 1.0
    late = clock.restamp(_target(t - 1.0 + 3.0), t)  # sent 1 s ago by the bridge's clock
    assert late.stamp == pytest.approx(t - 1.0 + LATENCY_S, abs=1e-5)
    assert not stack.tick(_state(t, 0), late).tracking
    assert counts["stale_target_ticks"] == 1


def test_the_gripper_module_sees_no_hand_in_a_stale_target():
    still = _target(T0)
    seen = observe(T0, 0.08, hand_target=still, hand_fresh=True)
    assert seen.hand_speed == pytest.approx(0.0)
    lost = observe(T0, 0.08, hand_target=still, hand_fresh=False)
    assert lost.hand_speed is None  # untracked: it neither activates nor closes on it
    calibration = m.HandTarget(stamp=T0, grasp_pose=still.grasp_pose, twist=np.zeros(6),
                               palm_pose=still.palm_pose, tracking=True,
                               object=m.CALIBRATION_TARGET)
    # a calibration pose stays one when its target goes quiet: the arm keeps holding it
    assert observe(T0, 0.08, hand_target=calibration, hand_fresh=False).calibration

"""When the hand targets stop (the bridge died, its link did), the stack brakes the arm
where it is: the target becomes the TCP's own pose, no offset, the brake's damping; a
fresh target resumes the handover."""

from __future__ import annotations

import numpy as np

from services.controller.stack import ControlStack, RobotState
from shared import messages as m
from shared.geometry import matrix_to_pose
from shared.kinematics import FrankaKinematics
from shared.robot import READY_Q


def _target(stamp: float) -> m.HandTarget:
    tcp = FrankaKinematics().tcp_pose(READY_Q)
    tcp[0, 3] += 0.2  # the hand 20 cm ahead: the springs pull the arm forward
    pose = matrix_to_pose(tcp)
    return m.HandTarget(stamp=stamp, grasp_pose=pose, twist=np.zeros(6), palm_pose=pose,
                        tracking=True, object="banana")


def _moving_state(t: float, seq: int) -> RobotState:
    dq = np.zeros(7)
    dq[1] = 0.5  # the shoulder swings the arm forward, as during an approach
    return RobotState(t, seq, READY_Q.copy(), dq, 0.08, False)


def test_a_stale_target_brakes_the_arm_where_it_is_and_a_fresh_one_resumes(profile):
    events = []
    stack = ControlStack(profile.controller, event=lambda *e: events.append(e[1]))
    kin = FrankaKinematics()
    target = _target(0.0)
    pulling = stack.tick(RobotState(0.0, 0, READY_Q.copy(), np.zeros(7), 0.08, False), target)
    assert pulling.tracking and stack.armed
    timeout = profile.controller.target_timeout_s

    braking = stack.tick(_moving_state(timeout + 0.01, 1), target)
    assert not braking.tracking and "target_stale" in events
    # The target is the TCP itself, without the offset: no spring pulls anywhere...
    assert np.allclose(braking.out.grasp, kin.tcp_pose(READY_Q))
    assert braking.alpha == 0.0
    # ...and the torque beside gravity opposes the motion (the dampers): it takes power.
    vmc = braking.out.tau_request - braking.out.gravity
    power = float(vmc @ _moving_state(0, 0).dq)
    assert power < -1.0, f"the brake pushes the arm on ({power:.3f} W)"

    fresh = stack.tick(_moving_state(timeout + 0.02, 2), _target(timeout + 0.02))
    assert fresh.tracking and np.allclose(fresh.out.grasp, pulling.out.grasp)
    assert events.count("target_stale") == 1  # once per loss, not per tick


def test_what_an_operator_reads_of_arming_and_braking(profile):
    """The events a user sees (the log, the recording, `handover run`'s output): arming
    says the energy it started with, braking says why, each stamped with the robot's
    state and at the severity an operator filters by."""
    events = []
    stack = ControlStack(profile.controller, event=lambda *e: events.append(e))
    stack.tick(RobotState(0.25, 0, READY_Q.copy(), np.zeros(7), 0.08, False), _target(0.25))
    t_stale = 0.25 + profile.controller.target_timeout_s + 0.01
    stack.tick(_moving_state(t_stale, 1), _target(0.25))
    (armed, *_), (stale, *_) = [e for e in events if e[1] == "armed"], \
        [e for e in events if e[1] == "target_stale"]
    assert armed[:3] == (0.25, "armed", "info")
    assert armed[3].startswith("initial virtual energy ") and armed[3].endswith(" J")
    assert stale[:3] == (t_stale, "target_stale", "warning")
    assert f"{profile.controller.target_timeout_s:.2f} s" in stale[3]
    assert stale[3].endswith("braking the arm where it is")


def test_a_first_target_too_far_is_refused_said_once_a_thousand_ticks_and_counted(profile):
    """A target whose springs would store more than max_initial_energy at the start (the
    hand a metre away) is refused: the arm only damps, the refusal is counted each tick
    and said at the first and then every 1000th, so the log is not flooded at 1 kHz."""
    from dataclasses import replace
    events, counts = [], []
    params = replace(profile.controller, max_initial_energy=0.01)
    stack = ControlStack(params, count=counts.append, event=lambda *e: events.append(e))
    for k in range(1002):
        tick = stack.tick(RobotState(0.001 * k, k, READY_Q.copy(), np.zeros(7), 0.08, False),
                          _target(0.001 * k))
        assert not tick.has_target and not stack.armed
    refused = [e for e in events if e[1] == "target_refused"]
    assert [e[0] for e in refused] == [0.0, 1.0]  # ticks 0 and 1000
    assert all(e[2] == "warning" and "max_initial_energy 0.0 J" in e[3] for e in refused)
    assert counts.count("refused_target_energy") == 1002
    assert stack.refusals == 1002

"""The stack prepares a hand frame once: a target repeated for the next tick (restamped,
or the same values in new arrays) is not prepared again, which would re-choose the
finger order and re-tilt the grasp at every tick; a new frame or tilt is."""

from __future__ import annotations

import numpy as np

from services.controller.stack import AlphaInput, ControlStack, RobotState
from shared import messages as m
from shared.geometry import matrix_to_pose
from shared.kinematics import FrankaKinematics
from shared.robot import READY_Q


def _target(stamp: float, dx: float = 0.2) -> m.HandTarget:
    tcp = FrankaKinematics().tcp_pose(READY_Q)
    tcp[0, 3] += dx
    pose = matrix_to_pose(tcp)
    return m.HandTarget(stamp=stamp, grasp_pose=pose, twist=np.zeros(6), palm_pose=pose,
                        tracking=True, object="banana", grasp_tilt=0.3)


def _state(k: int) -> RobotState:
    return RobotState(0.001 * k, k, READY_Q.copy(), np.zeros(7), 0.08, False)


def _counting(stack: ControlStack) -> list:
    made = []
    prepare = stack.core.prepare

    def counted(*args):
        made.append(args[0])
        return prepare(*args)

    stack.core.prepare = counted
    return made


def test_a_repeated_frame_is_prepared_once_and_a_new_one_again(profile):
    stack = ControlStack(profile.controller)
    made = _counting(stack)
    target = _target(0.0)
    stack.tick(_state(0), target)
    stack.tick(_state(1), target.restamped(0.001))  # the bridge's answer to the next tick
    same_values = _target(0.002)  # a new message with the same hand frame's values
    stack.tick(_state(2), same_values)
    assert len(made) == 1
    moved = _target(0.003, dx=0.21)
    stack.tick(_state(3), moved)
    assert len(made) == 2
    assert np.allclose(made[1].grasp[:3, 3], made[0].grasp[:3, 3] + [0.01, 0.0, 0.0])
    # The module says not to tilt: the same frame is prepared again, untilted.
    stack.tick(_state(4), moved, AlphaInput(0.003, 0.1, 0.0, tilt=False))
    assert len(made) == 3
    stack.tick(_state(5), moved.restamped(0.005), AlphaInput(0.004, 0.1, 0.0, tilt=False))
    assert len(made) == 3


def test_a_grasp_tilts_toward_the_tcp_within_the_objects_limit_unless_the_module_says_not(
        profile):
    """The object allows 0.3 rad of tilt about the finger axis; the hand holds it turned
    0.6 rad from the TCP's approach: the prepared grasp turns 0.3 rad toward the TCP, and
    none at all when the module's Alpha says not to tilt."""
    from shared.grasp import tilted

    tcp = FrankaKinematics().tcp_pose(READY_Q)
    turned = tilted(tcp, 0.6)
    turned[0, 3] += 0.2
    pose = matrix_to_pose(turned)
    msg = m.HandTarget(stamp=0.0, grasp_pose=pose, twist=np.zeros(6), palm_pose=pose,
                       tracking=True, object="banana", grasp_tilt=0.3)
    for alpha, expected in ((None, tilted(turned, -0.3)),
                            (AlphaInput(0.0, 0.1, 0.0, tilt=False), turned)):
        stack = ControlStack(profile.controller)
        made = _counting(stack)
        tick = stack.tick(_state(0), msg, alpha)
        assert np.allclose(made[0].grasp, turned)  # the hand's grasp, as received
        assert np.allclose(tick.out.grasp, expected, atol=1e-9)  # the one it pulls to


def test_an_untracked_frame_is_not_prepared_and_the_last_tracked_target_is_held(profile):
    """The bridge sends the hand's last pose when it loses it: the stack holds the target
    it had, and never pulls toward what an untracked frame says."""
    stack = ControlStack(profile.controller)
    made = _counting(stack)
    first = stack.tick(_state(0), _target(0.0))
    lost = _target(0.001, dx=0.35).replace(tracking=False)
    held = stack.tick(_state(1), lost)
    assert len(made) == 1 and not held.tracking
    assert np.array_equal(held.out.grasp, first.out.grasp)


def test_the_modules_deeper_moves_the_pull_along_the_approach_toward_the_fingertips(profile):
    """After a grasp that closed on nothing the module asks for the next one deeper: the
    target points and the preview's heading pose move that far along the grasp's approach
    (z), and the offset the stack reports is alpha less it."""
    target = _target(0.0)
    points, offsets, headings = [], [], []
    for deeper in (0.0, 0.01):
        stack = ControlStack(profile.controller)
        tick = stack.tick(_state(0), target, AlphaInput(0.0, 0.0, 0.0, deeper=deeper))
        points.append(tick.out.target_points.copy())
        offsets.append(tick.offset)
        headings.append(tick.out.heading_pose(tick.offset, tick.shift, tick.shift_x)[:3, 3])
    approach = tick.out.grasp[:3, 2]
    assert np.allclose(points[1] - points[0], 0.01 * approach, atol=1e-9)
    assert np.allclose(headings[1] - headings[0], 0.01 * approach, atol=1e-9)
    assert offsets == [0.0, -0.01]

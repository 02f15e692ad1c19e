"""The simulated person's hand motions: minimum-jerk moves in the paper's ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.simbot.human import (
    MOTION_KINDS,
    WORKSPACE,
    HandMotion,
    Move,
    Tremor,
    min_jerk,
    sample_motion,
)
from shared.geometry import rotation_angle

START = np.eye(4)
START[:3, 3] = [0.55, 0.0, 0.30]


def test_minimum_jerk_starts_and_ends_at_rest():
    assert min_jerk(0.0) == (0.0, 0.0)
    assert min_jerk(1.0) == pytest.approx((1.0, 0.0))
    assert min_jerk(0.5) == pytest.approx((0.5, 1.875))


def test_a_translation_arrives_and_its_twist_is_the_pose_derivative():
    move = Move(1.0, translation=np.array([0.0, 0.3, 0.0]), start=0.2)
    motion = HandMotion(START, [move])
    end, twist_end = motion.pose(1.3)
    assert np.allclose(end[:3, 3] - START[:3, 3], [0.0, 0.3, 0.0])
    assert np.allclose(twist_end, 0.0)
    h = 1e-5
    for t in (0.3, 0.7, 1.1):
        (a, _), (b, _) = motion.pose(t - h), motion.pose(t + h)
        assert np.allclose((b[:3, 3] - a[:3, 3]) / (2 * h), motion.pose(t)[1][:3], atol=1e-6)


def test_a_rotation_turns_about_the_palm_centre():
    move = Move(0.8, axis=np.array([0.0, 0.0, 1.0]), angle=math.radians(30), start=0.0)
    end, _ = HandMotion(START, [move]).pose(1.0)
    assert np.allclose(end[:3, 3], START[:3, 3])
    assert math.degrees(rotation_angle(end[:3, :3])) == pytest.approx(30.0)


@pytest.mark.parametrize("seed", range(25))
def test_sampled_one_motion_moves_stay_within_the_papers_ranges(seed):
    for kind in ("translation", "rotation"):
        motion = sample_motion(kind, START, seed, tremor=False)
        (move,) = motion.moves
        assert 0.5 <= move.duration <= 1.5 and move.start == 0.0
        end, _ = motion.pose(move.duration + 0.1)
        if kind == "translation":
            assert 0.15 <= np.linalg.norm(end[:3, 3] - START[:3, 3]) <= 0.55
            assert np.all(end[:3, 3] >= WORKSPACE[0]) and np.all(end[:3, 3] <= WORKSPACE[1])
        else:
            assert 10.0 <= math.degrees(rotation_angle(end[:3, :3])) <= 50.0


def test_a_move_after_activation_waits_for_its_trigger():
    motion = sample_motion("after_activation", START, seed=3, tremor=False)
    assert np.allclose(motion.pose(5.0)[0], START)  # nothing happens on its own
    motion.trigger("gripper_active", 2.0)
    assert not np.allclose(motion.pose(2.0 + motion.moves[0].duration)[0], START)
    assert np.allclose(motion.pose(1.9)[0], START)


def test_tremor_is_a_millimetre_scale_shake():
    motion = sample_motion("still", START, seed=1)
    offsets = np.array([motion.pose(t)[0][:3, 3] - START[:3, 3]
                        for t in np.arange(0, 3, 0.001)])
    assert 0.0001 < np.abs(offsets).max() <= 0.001


def test_the_tremor_s_velocity_is_the_rate_of_its_shake():
    tremor = Tremor(phases=(0.3, 1.1, 2.0))
    for t in (0.0, 0.37, 1.9):
        position, velocity = tremor.offset(t)
        assert position == tremor.position(t)
        h = 1e-6
        rate = (np.array(tremor.position(t + h)) - np.array(tremor.position(t - h))) / (2 * h)
        assert np.allclose(velocity, rate, rtol=1e-5, atol=1e-9)
        assert np.abs(velocity).max() > 0.01  # 8-12 Hz at 0.5 mm: centimetres a second


def test_the_same_seed_gives_the_same_motion():
    for kind in MOTION_KINDS:
        a = sample_motion(kind, START, seed=11)
        b = sample_motion(kind, START, seed=11)
        for t in (0.0, 0.5, 1.7, 4.0):
            assert np.array_equal(a.pose(t)[0], b.pose(t)[0])
    assert not np.array_equal(sample_motion("random", START, 1).pose(2.0)[0],
                              sample_motion("random", START, 2).pose(2.0)[0])


def test_a_pull_away_waits_for_the_fingers_to_start_closing():
    motion = sample_motion("pull_away", START, seed=4, tremor=False)
    motion.trigger("gripper_active", 1.0)  # not this one
    assert np.allclose(motion.pose(3.0)[0], START)
    motion.trigger("gripper_closing", 2.0)
    moved = motion.pose(2.0 + motion.moves[0].duration)[0]
    assert np.linalg.norm(moved[:3, 3] - START[:3, 3]) >= 0.15


@pytest.mark.parametrize("kind", ["translation", "rotation", "random"])
def test_a_move_ends_where_the_hand_motion_puts_it(kind):
    motion = sample_motion(kind, START, seed=5, tremor=False)
    end = START
    for move in motion.moves:
        end = move.end_pose(end)
    last = max(m.start + m.duration for m in motion.moves)
    assert np.allclose(motion.pose(last + 0.1)[0], end)


def test_a_move_that_fails_the_reach_test_is_drawn_again_and_the_rest_are_kept():
    seen: list[np.ndarray] = []

    def reachable(palm: np.ndarray) -> bool:  # refuse the first end pose only
        seen.append(palm)
        return len(seen) > 1

    free = sample_motion("rotation", START, seed=3, tremor=False).moves[0]
    kept = sample_motion("rotation", START, seed=3, tremor=False, reachable=lambda p: True)
    redrawn = sample_motion("rotation", START, seed=3, tremor=False, reachable=reachable)
    assert kept.moves[0].angle == free.angle  # a passing move: the same draw as without
    assert len(seen) == 2
    assert np.allclose(seen[0], free.end_pose(START))
    assert redrawn.moves[0].angle != free.angle
    assert np.allclose(seen[1], redrawn.moves[0].end_pose(START))


def test_a_start_pose_from_which_nothing_is_reachable_is_refused_by_name():
    with pytest.raises(ValueError, match="within the robot's reach"):
        sample_motion("translation", START, seed=0, reachable=lambda p: False)

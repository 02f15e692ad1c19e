"""The cooperative person (user-study conditions C and D): once the gripper has come near,
the hand brings the object part of the remaining way toward it, with one minimum-jerk
move, and only after its own scripted moves."""

from __future__ import annotations

import numpy as np

from services.simbot.person import BringParams, SimulatedPerson
from shared.params import SimbotParams


def person(motion: str, bring: BringParams | None) -> SimulatedPerson:
    return SimulatedPerson.build(SimbotParams(), "cardboard_box", motion, 0, bring=bring)


def test_a_still_hand_brings_the_object_toward_the_gripper():
    bring = BringParams(trigger_distance=0.30, fraction=0.3, duration=0.6)
    p = person("still", bring)
    tcp = p.robot.data.site_xpos[p._tcp_site].copy()  # the ready pose, 26 cm away
    start, _ = p.motion.pose(0.0)
    grasp = start @ p.object.grasp_in_palm()
    p.before_step(0.0)
    assert p.brought_at == 0.0
    end, _ = p.motion.pose(1.0)
    moved = end[:3, 3] - start[:3, 3]
    expected = bring.fraction * (tcp - grasp[:3, 3])
    assert np.allclose(moved, expected, atol=0.002)  # tremor: a few tenths of a mm
    mid, twist = p.motion.pose(0.3)
    assert np.linalg.norm(twist[:3]) > 0.1  # moving at its peak speed


def test_no_bring_beyond_the_trigger_distance_or_while_a_move_runs():
    far = person("still", BringParams(trigger_distance=0.10))
    far.before_step(0.0)
    assert far.brought_at is None
    busy = person("translation", BringParams(trigger_distance=0.30))
    busy.before_step(0.2)  # the scripted move (0.5-1.5 s) is still under way
    assert busy.brought_at is None
    assert person("still", None).bring is None


def test_asked_to_bring_the_object_closer_a_cooperative_person_does_once_per_request():
    bring = BringParams(trigger_distance=0.01, answer_fraction=0.5, duration=0.6)
    p = person("still", bring)  # too far for the bring of its own accord
    tcp = p.robot.data.site_xpos[p._tcp_site].copy()
    start, _ = p.motion.pose(0.0)
    grasp = start @ p.object.grasp_in_palm()
    p.ask("", 0.0)
    p.ask("bring_closer", 0.1)
    p.ask("bring_closer", 0.2)  # the same request, still shown: no second move
    assert p.answered == [0.1]
    end, _ = p.motion.pose(1.0)
    assert np.allclose(end[:3, 3] - start[:3, 3], 0.5 * (tcp - grasp[:3, 3]), atol=0.002)
    p.ask("", 1.0)
    p.ask("bring_closer", 1.1)  # asked again after the first request ended
    assert p.answered == [0.1, 1.1]


def test_the_authoritative_person_holds_still_whatever_is_asked():
    p = person("still", None)
    start, _ = p.motion.pose(0.0)
    p.ask("bring_closer", 0.1)
    end, _ = p.motion.pose(1.0)
    assert p.answered == [] and np.allclose(end[:3, 3], start[:3, 3], atol=0.002)

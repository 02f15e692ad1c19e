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
    bring = BringParams(trigger_distance=0.30, fraction=0.3, duration=0.6, wait_speed=0.0,
                        align=False)  # at once, 30% of the way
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
    far = person("still", BringParams(trigger_distance=0.10, wait_speed=0.0))
    far.before_step(0.0)
    assert far.brought_at is None
    busy = person("translation", BringParams(trigger_distance=0.30, wait_speed=0.0))
    busy.before_step(0.2)  # the scripted move (0.5-1.5 s) is still under way
    assert busy.brought_at is None
    assert person("still", None).bring is None


def test_the_default_person_waits_for_the_gripper_then_puts_the_object_onto_it():
    p = person("still", BringParams())
    data, site = p.robot.data, p._tcp_site
    site_xpos = data.site_xpos  # the TCP as the simulator has it: move it by hand below
    start = site_xpos[site].copy()
    p.before_step(0.0)  # it needs two looks to see the TCP at rest
    assert p.brought_at is None
    p.before_step(0.001)
    assert p.brought_at == 0.001
    end, _ = p.motion.pose(1.0)
    grasp = end @ p.object.grasp_in_palm()
    # The grasp point lands on the TCP and the grasp's axes on the gripper's (tremor:
    # a few tenths of a mm).
    assert np.allclose(grasp[:3, 3], start, atol=0.002)
    tcp_axes = data.site_xmat[site].reshape(3, 3)
    assert np.allclose(grasp[:3, :3], tcp_axes, atol=1e-6)


def test_the_default_person_does_not_bring_while_the_gripper_still_moves():
    p = person("still", BringParams())
    site = p._tcp_site
    for k in range(50):  # the TCP moving at 10 cm/s for 50 ms
        p.robot.data.site_xpos[site] += np.array([0.0001, 0.0, 0.0])
        p.before_step(k * 0.001)
    assert p.brought_at is None

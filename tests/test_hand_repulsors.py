"""The hand repulsors in whole simulated handovers (issue 13): in the rotations of seed 8
the person's fingers swing up into the approaching gripper; with the spheres around the
skeleton's joints the gripper keeps clear and the handover succeeds, without them a
finger strikes it."""

from __future__ import annotations

import pytest

from handover.episode import run_episode

SWINGS = [("spoon", "rotation", 8), ("banana", "rotation", 8)]


@pytest.mark.parametrize("obj, motion, seed", SWINGS)
def test_a_finger_that_swings_at_the_gripper_is_kept_clear(obj, motion, seed):
    guarded = run_episode(obj, motion, seed, "authoritative")
    assert guarded.success, (guarded.failure, guarded.failure_reason)
    assert guarded.safety["min_hand_clearance"] > 0.01  # m, nothing came within 1 cm
    # The spheres alone: the approach funnel (docs/safety.md 4e), which also keeps the
    # gripper off these swings, turned off, and the fingers fully open (the spoon's
    # pre-shaped fingers are narrower: the swing passes them 1 mm off).
    no_funnel = {"controller.funnel.enabled": False, "gripper.preshape_margin": 0.0}
    spheres = run_episode(obj, motion, seed, "authoritative", no_funnel)
    assert spheres.success, (spheres.failure, spheres.failure_reason)
    assert spheres.safety["min_hand_clearance"] > 0.01
    bare = run_episode(obj, motion, seed, "authoritative",
                       {**no_funnel, "controller.hand_repulsors.enabled": False})
    assert bare.failure == "contact"  # what the spheres are there for

"""The fingers pre-shaped to the held object (gripper.preshape_margin), through the cell's
own nodes: the gripper service finds the object the hand target names in the catalog,
and the re-planning baseline opens to the same width."""

from __future__ import annotations

import pytest

from handover.episode import run_episode

OFF = {"gripper.preshape_margin": 0.0}


@pytest.mark.parametrize("controller", ["vmc", "replan"])
def test_the_spoons_grasp_closes_sooner_with_the_fingers_preshaped(controller):
    # The spoon is 8 mm wide: from 8 cm the fingers close for 0.72 s, from 5.8 cm 0.5 s.
    shaped = run_episode("spoon", "translation", 3, controller=controller)
    full = run_episode("spoon", "translation", 3, overrides=OFF, controller=controller)
    assert shaped.success and full.success
    assert full.t_a_s - shaped.t_a_s == pytest.approx(0.22, abs=0.05)


def test_an_object_wider_than_the_opening_less_the_margin_is_not_preshaped():
    # The box's 5 cm plus 5 cm is more than the hand's 8 cm: the same handover to the tick.
    assert run_episode("cardboard_box", "translation", 3).t_a_s \
        == run_episode("cardboard_box", "translation", 3, overrides=OFF).t_a_s

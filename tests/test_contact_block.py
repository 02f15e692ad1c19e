"""A finger on top told by what presses on the arm (gripper.contact_torque), through the
cell's own nodes: simbot's JointState carries the arm's external torque, the controller
passes it on in ControlStatus, and the gripper module backs off only when it is felt."""

from __future__ import annotations

import re

from handover.episode import run_episode

OFF = {"gripper.contact_torque": 0.0}


def _blocks(result) -> list[str]:
    return [t[2] for t in result.transitions if "approach blocked" in t[2]]


def test_springs_at_rest_short_of_the_banana_close_at_once_instead_of_backing_off():
    # Banana rotation seed 8: turned to the grasp within a degree, resting 2 cm short,
    # nothing touching. Without the external torque it looked like a finger on top.
    felt = run_episode("banana", "rotation", 8)
    guessed = run_episode("banana", "rotation", 8, overrides=OFF)
    assert felt.success and guessed.success
    assert not _blocks(felt) and len(_blocks(guessed)) == 2
    assert guessed.t_a_s - felt.t_a_s > 2.0


def test_a_finger_on_the_box_top_is_felt_and_still_backs_off():
    # The box moved after activation, seed 16: a finger rests on its top 3.3 cm short,
    # within closing distance (3.5 cm); the arm is pressed hard, so it backs off.
    result = run_episode("cardboard_box", "after_activation", 16)
    assert result.success
    first = _blocks(result)[0]
    distance = float(re.search(r"max pair distance ([0-9.]+) cm", first).group(1))
    pressed = float(re.search(r"pressed with ([0-9.]+) Nm", first).group(1))
    assert distance < 3.5 and pressed > 10.0

"""A whole simulated handover in one process: the person offers the box and holds still;
the robot takes it (HandoverSim's rules), faster than the paper's mean, without touching
the hand."""

from __future__ import annotations

from handover.episode import run_episode


def test_a_still_hand_hands_over_the_box():
    r = run_episode("cardboard_box", "still", seed=0)
    assert r.success and r.failure is None, r.transitions
    assert [phase for _, phase, _ in r.transitions] == ["active", "closing", "grasped"]
    assert r.t_a_s is not None and r.t_a_s < 3.38  # the paper's box, rotation: 3.38 s
    assert r.e_d_cm < 5.0


def test_the_episode_reports_table_one_up_to_the_fingers_closing():
    r = run_episode("banana", "rotation", seed=2)
    assert r.success
    m = r.metrics
    # Table I's trial ends when the fingers touch the object: after the gripper module
    # commands the close, within the fingers' travel (a few tenths of a second). The last
    # close before t_a: after a miss the module opens and closes again.
    closes = [t for t, phase, _ in r.transitions if phase == "closing" and t < m["t_a"]]
    assert closes, r.transitions
    assert m["t_a"] < max(closes) + 1.0
    assert m["theta_i"] > 60.0  # the banana lies across the palm: the gripper must turn
    assert m["theta_o"] > 10.0  # the person turned it 10-50 degrees
    assert m["L_r"] > 0.0 and m["d_i"] > m["e_d"]


def test_the_replanning_baseline_takes_the_box_on_the_same_terms():
    r = run_episode("cardboard_box", "still", seed=0, controller="replan")
    assert r.success and r.controller == "replan", r.transitions
    assert [stage for _, stage, _ in r.transitions] == ["approach", "closing", "hold"]
    assert r.metrics["e_d"] < 2.0  # it closes only at the grasp pose

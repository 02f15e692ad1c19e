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

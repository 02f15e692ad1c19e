"""Complete handovers end to end over Zenoh, in lockstep: simbot with the simulated person
and headset, the headset bridge, the controller and the gripper module, each its own
process. Each of the paper's four objects, after a translation and after a rotation, is
handed over with no contact with the hand (box translation, spoon translation and cup
rotation run in tests/test_episode_matches_services.py, which also checks them against
the episode); a pull-away as the fingers close (Experiment II style) still ends in
success."""

from __future__ import annotations

import pytest

from handover.demo import run_handover

pytestmark = pytest.mark.e2e


@pytest.mark.parametrize("obj, motion", [
    ("cardboard_box", "rotation"), ("banana", "translation"), ("banana", "rotation"),
    ("spoon", "rotation"), ("plastic_cup", "translation")])
def test_every_object_is_handed_over_after_a_move(obj, motion, tmp_path):
    r = run_handover(obj, motion, seed=1, profile="authoritative", out=tmp_path,
                     timeout_s=180.0, record=False)  # recording: tests/test_recording_e2e.py
    assert r["success"], r
    assert r["failure"] is None and r["t_a_s"] is not None and r["t_a_s"] < 13.0
    assert r["e_d_cm"] is not None and r["e_d_cm"] <= 5.0 + 1e-6


def test_a_pull_away_while_the_fingers_close_still_ends_in_success(tmp_path):
    r = run_handover("cardboard_box", "pull_away", seed=2, profile="authoritative",
                     out=tmp_path, timeout_s=180.0, record=False)
    assert r["success"], r
    log = next(tmp_path.glob("*/gripper.log")).read_text()
    assert "hand moved while closing" in log  # the module reset, and tried again
    assert log.count("-> closing") >= 2

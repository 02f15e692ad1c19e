"""Realtime handovers with the controller hosted in simbot's loop, as a real robot's loop
hosts it: simbot (with the person and the headset), the bridge and the gripper module as
processes over Zenoh, on the wall clock. The standalone controller service still works.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from handover.demo import run_handover

OBJECTS = [("cardboard_box", "translation"), ("banana", "rotation"),
           ("spoon", "translation"), ("plastic_cup", "rotation")]


@pytest.mark.e2e
@pytest.mark.parametrize("obj, motion", OBJECTS)
def test_a_hosted_realtime_handover_succeeds(tmp_path, obj, motion):
    r = run_handover(obj, motion, 1, "authoritative", tmp_path, 120.0, "realtime",
                     record=False, controller="hosted")
    assert r["success"], r
    assert 0.5 < r["t_a_s"] < 8.0
    assert r["e_d_cm"] is not None and r["e_d_cm"] < 2.0  # the status reached the tools


@pytest.mark.e2e
def test_a_standalone_realtime_handover_still_succeeds(tmp_path):
    r = run_handover("cardboard_box", "translation", 1, "authoritative", tmp_path, 120.0,
                     "realtime", record=False, controller="standalone")
    assert r["success"], r
    assert "controller up" in (Path(r["logs"]) / "controller.log").read_text()

"""Realtime handovers with the controller hosted in simbot's loop, as a real robot's loop
hosts it: simbot (with the person and the headset), the bridge and the gripper module as
processes over Zenoh, on the wall clock. The standalone controller service still works.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from handover.demo import run_handover
from handover.procs import REPO_ROOT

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
    """The standalone controller service still drives a handover. Without the reflexes:
    its commands, a Zenoh hop and a process away, come late when the two cores are busy,
    and the arm, on a stale torque, turns its wrist past 2.5 rad/s in about one run in
    eight here (docs/safety.md); a real arm needs the hosted controller."""
    r = run_handover("cardboard_box", "translation", 1, "authoritative", tmp_path, 120.0,
                     "realtime", record=False, controller="standalone", reflexes=False)
    assert r["success"], (r["failure"], r)
    assert "controller up" in (Path(r["logs"]) / "controller.log").read_text()


@pytest.mark.e2e
def test_the_hosted_loop_applies_torques_within_the_franka_rate_limit_every_tick():
    """On the wall clock the hosted stack's limiter is the last step before the motors:
    what simbot applied never changes by more than 1 Nm in a 1 ms tick (standalone, a late
    command can land two limiter steps in one tick)."""
    out = subprocess.run([sys.executable, "-m", "handover", "reach", "--json", "--timing",
                          "realtime", "--controller", "hosted", "--static-s", "2.5",
                          "--move-distance", "0.1", "--settle-s", "0.5"],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["finished"] and r["controller"] == "hosted" and r["ticks"] > 2500
    assert r["max_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)
    assert r["max_torque_ratio"] <= 1.0
    assert max(r["final_pair_distances_m"]) < 0.02
    assert not [e for e in r["events"] if "watchdog" in e]

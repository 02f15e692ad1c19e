"""`handover reach` end to end: simbot and the controller as separate processes over Zenoh."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from handover.procs import REPO_ROOT

pytestmark = pytest.mark.e2e


def reach(*args: str, timeout: float = 240.0) -> dict:
    out = subprocess.run([sys.executable, "-m", "handover", "reach", "--json", *args],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# The reach's "hand" (its palm 8 cm under the target) would cap the arm at the near-hand
# bound, 0.2 m/s (tests/test_near_hand.py measures that): these tests measure the VMC
# tracking itself, the paper's controller.
PAPER = ("--set", "controller.near_hand.enabled=false")


@pytest.fixture(scope="module")
def default_reach() -> dict:
    return reach(*PAPER)


def test_pairs_come_within_1cm_of_a_target_40cm_away_within_4s(default_reach):
    r = default_reach
    assert r["finished"]
    assert max(r["initial_pair_distances_m"]) >= 0.40
    assert r["converged"] and r["convergence_s"] <= 4.0
    assert max(r["static_final_pair_distances_m"]) < 0.01


def test_what_reaches_the_arm_stays_within_the_franka_joint_torque_and_rate_limits(
        default_reach):
    """Judged at the robot, not after the controller's limiter: simbot clips a torque
    beyond the limits and says so (an event), and the rate is measured on the torque it
    applied. Requests past the limits: the next test, and the limiter alone
    tests/test_controller_core.py."""
    r = default_reach
    assert r["joint_limit_violations"] == 0
    assert "simbot:torque_clipped" not in r["events"]
    assert r["max_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)
    # And so did what the controller sent: the robot had nothing to hold back.
    assert r["max_commanded_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)
    assert r["max_commanded_torque_ratio"] <= 1.0 + 1e-9


def test_requests_past_the_limits_reach_the_arm_at_the_limits_and_no_further():
    """A spring far too stiff for the arm (and the start-up energy bound lifted): the
    controller asks for more torque, and faster, than a Franka takes. What reaches the
    robot rises at 1000 Nm/s to some joint's torque limit, and simbot never has to clip:
    the running controller's limiter held it there."""
    r = reach("--set", "controller.spring_main.fmax=400", "--set", "controller.spring_main.k=4000",
              "--set", "controller.max_initial_energy=100000",
              "--static-s", "0.6", "--move-distance", "0", "--settle-s", "0")
    assert r["max_torque_ratio"] == pytest.approx(1.0)
    assert 990.0 < r["max_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)
    assert "simbot:torque_clipped" not in r["events"]
    # The limiter's work, seen on the commands themselves (a robot that clamped what it
    # was sent would hide a controller without one).
    assert r["max_commanded_torque_ratio"] == pytest.approx(1.0)
    assert 990.0 < r["max_commanded_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)


def test_a_realtime_controller_on_its_own_sends_torques_within_the_limits():
    """Realtime, the controller one Zenoh hop away: simbot holds each command it gets to
    the rate limit (a lost command must not become a jump), so what reaches the arm
    cannot show whether the controller limited its own; its commands can."""
    r = reach("--timing", "realtime", "--controller", "standalone", "--static-s", "1.5",
              "--move-distance", "0", "--settle-s", "0", *PAPER)
    assert r["finished"] and r["max_commanded_torque_rate_nm_s"] > 0.0
    assert r["max_commanded_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)
    assert r["max_commanded_torque_ratio"] <= 1.0 + 1e-9


def test_the_gripper_tracks_a_target_moving_30cm_at_0_3m_per_s(default_reach):
    r = default_reach
    assert r["tracking_max_pair_distance_m"] < 0.06  # lag while it moves
    assert r["reconvergence_s"] is not None and r["reconvergence_s"] < 1.5
    assert max(r["final_pair_distances_m"]) < 0.01
    assert not [e for e in r["events"] if "watchdog" in e or "refused" in e]


def test_two_lockstep_runs_give_identical_joint_trajectories(tmp_path):
    short = ["--static-s", "0.8", "--move-distance", "0.1", "--settle-s", "0.3"]
    runs = []
    for i in range(2):
        path = tmp_path / f"run{i}.npz"
        reach(*short, "--record-q", str(path))
        runs.append(np.load(path))
    # Both runs covered the whole script (0.8 s + 0.1 m at 0.3 m/s + 0.3 s); each stops
    # recording a few ticks after that, whenever its monitor notices.
    n = min(len(runs[0]["q"]), len(runs[1]["q"]))
    assert n >= 1433
    assert np.array_equal(runs[0]["t"][:n], runs[1]["t"][:n])
    assert np.array_equal(runs[0]["q"][:n], runs[1]["q"][:n])
    assert np.ptp(runs[0]["q"][:n], axis=0).max() > 0.1  # and the arm did move


def test_the_gripper_module_drives_alpha_and_the_fingers_over_zenoh():
    """With no object at the target the module activates, ramps alpha to 0, closes,
    finds nothing between the fingers and reopens (Section III-C, end to end)."""
    r = reach("--gripper", "--static-s", "2.6", "--move-distance", "0", "--settle-s", "0",
              *PAPER)
    assert {"gripper:to_active", "gripper:to_closing", "gripper:to_approach"} \
        <= set(r["events"])
    assert r["max_torque_rate_nm_s"] <= 1000.0 * (1 + 1e-9)

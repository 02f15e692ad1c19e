"""Shared fixtures: the Panda model, profiles, and helpers for end-to-end runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from handover.procs import REPO_ROOT
from shared.geometry import axis_angle_to_matrix
from shared.kinematics import FrankaKinematics
from shared.params import load_profile
from shared.robot import READY_Q
from tests.cell import HANG_GUARD_S

# Property tests: locally, failing examples are kept in .hypothesis/ and tried first next
# time; under CI=true the examples are the same every run (derandomised), so a red run
# is red again when repeated. Both print the blob that reproduces a failure.
settings.register_profile("local", print_blob=True)
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI", "").lower() == "true" else "local")


@pytest.fixture(scope="session", autouse=True)
def private_config_home(tmp_path_factory):
    """Every process of the tests keeps its stores (pairing keys, calibrations, the
    page's certificate) in a folder of the test run, never in the user's."""
    before = os.environ.get("XDG_CONFIG_HOME")
    os.environ["XDG_CONFIG_HOME"] = str(tmp_path_factory.mktemp("config"))
    yield
    if before is None:
        os.environ.pop("XDG_CONFIG_HOME", None)
    else:
        os.environ["XDG_CONFIG_HOME"] = before


# The quick bench's 36 trials on the local process pool, run once per test process: the
# quick bench's own test reads them, and the Ray test compares its cluster's run with them.
# Both are in the xdist group "quick_bench", so one worker runs it once (about 50 s on the
# 2-core VM).


@pytest.fixture(scope="session")
def quick_bench(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """(the output folder of `handover bench --quick --jobs 2`, its process)."""
    out = tmp_path_factory.mktemp("quick-bench")
    done = subprocess.run([sys.executable, "-m", "handover", "bench", "--quick", "--jobs", "2",
                           "--out", str(out)], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    return out, done


@pytest.fixture(scope="session")
def kinematics() -> FrankaKinematics:
    return FrankaKinematics()


@pytest.fixture(scope="session")
def profile():
    return load_profile("authoritative")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def offset_goal(kin: FrankaKinematics, shift=(0.15, 0.3, -0.2), yaw: float = 0.4) -> np.ndarray:
    """A TCP pose displaced and turned from the ready pose's TCP."""
    goal = kin.tcp_pose(READY_Q)
    goal[:3, 3] += np.asarray(shift)
    goal[:3, :3] = axis_angle_to_matrix([0, 0, 1], yaw) @ goal[:3, :3]
    return goal


# The end-to-end tests the default ./scripts/test runs: one or two of each path a user
# takes, about 2 minutes on the 2-core VM (the rest, the soak, the faults across
# machines and the other cases of each, run with --full). Marked `smoke` at collection.
SMOKE = (
    # a lockstep handover over Zenoh, the same as the in-process episode's
    "test_episode_matches_services.py::test_the_episode_and_the_lockstep_services_give_the_"
    "same_handover_to_the_tick[cooperative-plastic_cup-rotation-7]",
    # realtime, the controller hosted in simbot's loop
    "test_hosted_e2e.py::test_a_hosted_realtime_handover_succeeds[plastic_cup-rotation]",
    # the arm's limits, the watchdog, bad input
    "test_reach_e2e.py::test_requests_past_the_limits_reach_the_arm_at_the_limits_and_no_"
    "further",
    "test_watchdog_e2e.py::test_killing_the_controller_holds_the_arm_within_20_robot_ticks_of_"
    "the_last_command",
    "test_bad_input_e2e.py::test_bad_messages_are_counted_and_never_reach_the_torques",
    # the headset clients, the page in Chromium (its certificates, every client's bad input
    # and a whole handover fed through the page: --full)
    "test_headset_clients_e2e.py::test_the_same_hand_through_the_page_hts_and_udp_gives_the_"
    "same_palm",
    # the recording, the replay, the viewer
    "test_recording_e2e.py::test_a_recorded_handover_holds_every_stream_at_full_rate",
    "test_replay_e2e.py::test_a_damaged_capture_stops_the_session_with_simbots_reason",
    "test_view_web_e2e.py::test_the_web_viewer_listens_on_loopback_unless_bind_opens_it",
    # a real Franka's driver against franky-sim; another arm's controller
    "test_franka_e2e.py::test_a_stalled_stream_is_reported_with_the_robots_reason_and_"
    "recovered_on_request",
    "test_robot_models.py::test_a_controller_built_for_another_arm_sends_no_torque",
    # the secure two-machine cell (what it refuses: --full)
    "test_secure_cell_e2e.py::test_the_robot_side_runs_normally_over_tls",
    # starting and stopping a deployment
    "test_run_e2e.py::test_ctrl_c_stops_every_service_of_the_robot_deployment[hosted-names0]",
    "test_ports_e2e.py::test_a_service_on_a_port_in_use_exits_with_one_line_naming_port_and_"
    "holder[bridge-udp]",
    "test_parent_death_e2e.py::test_a_service_that_ignores_sigterm_and_its_child_are_killed_"
    "after_its_grace",
)


def pytest_collection_modifyitems(config, items):
    smoke = {f"tests/{name}" for name in SMOKE}
    for item in items:
        if item.nodeid in smoke:
            item.add_marker(pytest.mark.smoke)


# --- the suite's own checks (scripts/test) ------------------------------------------------


def pytest_addoption(parser):
    group = parser.getgroup("handover suite")
    group.addoption("--skips-fail", action="store_true",
                    default=os.environ.get("CI", "").lower() == "true",
                    help="a skipped test (a real part missing: root, libfaketime, Chromium, "
                         "franky-sim) fails with its reason (default under CI=true)")
    group.addoption("--min-selected", type=int, default=0, metavar="N",
                    help="fail unless at least N tests are selected (a suite that stopped "
                         "being collected is not a pass)")


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def _fail_skip(report, config) -> None:
    """A skip becomes a failure that names what was missing."""
    if config.getoption("--skips-fail") and report.skipped \
            and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        report.longrepr = f"skipped, and skips fail in this suite: {_skip_reason(report)}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_skip(outcome.get_result(), item.config)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield  # a module-level importorskip skips the whole file here
    _fail_skip(outcome.get_result(), collector.config)


def pytest_collection_finish(session):
    wanted = session.config.getoption("--min-selected")
    if len(session.items) < wanted:
        pytest.exit(f"{len(session.items)} tests selected, the suite declares at least "
                    f"{wanted}: tests are no longer collected", pytest.ExitCode.USAGE_ERROR)

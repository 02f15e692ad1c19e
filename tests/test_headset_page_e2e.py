"""The WebXR page end to end: the bridge serves it, headless Chromium runs it with Meta's
WebXR emulator as a Quest 3, and nothing is mocked between the page and the bridge.

The operator calibrates by pinching at the touch marks, the calibration and its checks
started from the XR panel with the free hand; the emulated right hand moved along a known
path then arrives on Zenoh in the robot frame; a preview published on Zenoh is drawn by
the page (it reports what it drew; a screenshot is kept); ending the session from the
panel puts the bridge into tracking lost at once.
"""

from __future__ import annotations

import json
import threading
import time
import uuid

import numpy as np
import pytest

from handover.procs import ServiceGroup, free_port, free_udp_port, wait_until
from services.headset_bridge.calibration import TouchMarks
from services.headset_bridge.webxr import robot_axes_to_webxr, webxr_point
from shared import headset as hs
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.capture import read_capture
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose, pose_to_matrix
from tests.headset_page import (
    CHROMIUM_FLAGS,
    EmulatedQuest,
    HandPlacer,
    chromium,
    pinch_until,
    press,
    save_screenshot,
    summon,
)

pytestmark = pytest.mark.e2e
# A pinch the page missed is tried again (pinch_until); more than this many retries in
# one calibration is a page or bridge that misses pinches, not a stalled frame.
MISSED_PINCHES = 1

# The robot base in the page's space (robot axes: x forward, y left, z up): on a table
# 0.75 m high, 1 m in front of where the headset starts, facing the person.
TRUE_ANCHOR = make_pose(np.array([1.0, 0.1, 0.75]), axis_angle_to_matrix([0, 0, 1], np.pi))
# Where the free hand calls the XR panel: to the left, clear of the right hand's path.
PANEL_AT = np.array([-0.35, 1.45, -0.5])


class Recorder:
    """What the bridge publishes on Zenoh, kept by type."""

    def __init__(self, session, topics) -> None:
        self.lock = threading.Lock()
        self.targets: list[m.HandTarget] = []
        self.skeletons: list[m.HandSkeleton] = []
        self.events: list[m.Event] = []
        self.health: dict = {}
        self.subs = [
            session.declare_subscriber(topics.hand_target, self._add(self.targets, m.HandTarget)),
            session.declare_subscriber(topics.hand_skeleton,
                                       self._add(self.skeletons, m.HandSkeleton)),
            session.declare_subscriber(topics.events("*"), self._add(self.events, m.Event)),
            session.declare_subscriber(topics.health("*"), self._on_health),
        ]

    def _add(self, into: list, kind):
        def on_sample(sample):
            with self.lock:
                into.append(kind.decode(sample.payload.to_bytes()))
        return on_sample

    def _on_health(self, sample) -> None:
        h = m.ServiceHealth.decode(sample.payload.to_bytes())
        with self.lock:
            self.health[h.service] = h.counters

    def last(self, kind: str, hand: str | None = None):
        with self.lock:
            items = [x for x in getattr(self, kind) if hand is None or x.hand == hand]
            return items[-1] if items else None

    def codes(self) -> list[str]:
        with self.lock:
            return [e.code for e in self.events]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def start_bridge(group: ServiceGroup, bus: BusConfig, endpoint: str, web_port: int, log_dir,
                 calibration, extra=()) -> str:
    group.start("bridge", "services.headset_bridge.service",
                ["--mode", "client", "--connect", endpoint, "--prefix", bus.prefix,
                 "--udp", f"127.0.0.1:{free_udp_port()}", "--object", "cardboard_box",
                 "--web", f"127.0.0.1:{web_port}", "--calibration", str(calibration),
                 *extra], log_dir)
    return f"http://127.0.0.1:{web_port}/"


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium(), args=CHROMIUM_FLAGS)
        yield b
        b.close()


def test_page_calibrates_streams_the_hand_draws_the_preview_and_ends(tmp_path, browser):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    calibration = tmp_path / "calibration.json"
    with open_session(bus) as session, ServiceGroup() as group:
        seen = Recorder(session, bus.topics)
        url = start_bridge(group, bus, endpoint, free_port(), tmp_path, calibration,
                           ["--capture", str(tmp_path / "page.hcap")])
        quest = wait_for_page(browser, url, group)
        quest.start()
        assert wait_until(lambda: quest.text().startswith("Not calibrated"), 5.0), quest.text()

        # Calibration, started from the XR panel (the free left hand calls it and presses
        # "Calibrate: touch"): pinch at the three marks, where the true anchor puts them.
        free = HandPlacer(quest, pinch=1.0, hand="left", origin=(-0.3, 1.2, -0.4))
        quest.set_pinch(0.0, "left")
        summon(quest, free, PANEL_AT)
        placer = HandPlacer(quest, pinch=1.0)
        assert placer.pinch_gap < 0.015, "the emulator's pinch must close the fingers"
        quest.set_pinch(0.0)
        assert press(quest, free, "calibrate-touch") is not None
        marks = TouchMarks()
        pinches = []  # how many each step took: a missed pinch is retried, and counted
        for k, mark in enumerate((marks.base_front, marks.ahead, marks.left)):
            pinches.append(pinch_until(
                quest, placer, webxr_point(TRUE_ANCHOR[:3, :3] @ mark + TRUE_ANCHOR[:3, 3]),
                lambda k=k: steps_taken(quest) > k))
        assert wait_until(lambda: (quest.calibration() or {}).get("done"), 3.0), quest.text()
        assert quest.calibration()["residual_mm"] < 2.0
        stored = json.loads(calibration.read_text())["calibrations"]["panda/webxr"]
        assert stored["max_m"] < 0.002, stored  # the emulator has no tracking noise
        assert "calibrated" in seen.codes()

        # The hand along a known path: its palm on Zenoh, in the robot frame, within 5 mm.
        quest.set_pinch(0.0)
        placer = HandPlacer(quest, pinch=0.0)
        path = [placer.origin + np.array([0.05 * k, 0.02 * k, -0.03 * k]) for k in range(6)]
        inverse = np.linalg.inv(TRUE_ANCHOR)
        errors_skeleton, errors_target = [], []
        for position in path:
            quest.set_hand(position)
            quest.settle(0.6)  # the target's low-pass filter settles (5 Hz cut-off)
            expected = inverse[:3, :3] @ placer.palm_robot_axes(position) + inverse[:3, 3]
            skeleton, target = seen.last("skeletons", "right"), seen.last("targets")
            errors_skeleton.append(np.linalg.norm(skeleton.joints[0, :3] - expected))
            errors_target.append(np.linalg.norm(target.palm_pose[:3] - expected))
            assert target.tracking
        assert max(errors_skeleton) < 0.005, errors_skeleton
        assert max(errors_target) < 0.005, errors_target

        # A later check of the stored calibration: one pinch at the base-front mark. Then
        # the same with the headset's frame moved by 5 cm: told to recalibrate.
        placer = HandPlacer(quest, pinch=1.0)
        quest.set_pinch(0.0)
        mark = TRUE_ANCHOR[:3, :3] @ marks.base_front + TRUE_ANCHOR[:3, 3]
        for shift, verdict in ((0.0, "good"), (0.05, "recalibrate")):
            assert press(quest, free, "check") is not None
            assert wait_until(lambda: quest.text().startswith("Check"), 3.0), quest.text()
            pinches.append(pinch_until(quest, placer, webxr_point(mark + [0.0, shift, 0.0]),
                                       lambda: quest.text().startswith("Calibration check")))
            assert quest.text().endswith(verdict), quest.text()
            assert abs(quest.calibration()["check_mm"] - 1000 * shift) < 2.0
        quest.set_pinch(0.0)
        # Each step and check taken at the first pinch, but MISSED_PINCHES retried ones.
        assert sum(pinches) <= len(pinches) + MISSED_PINCHES, pinches

        # A preview published on Zenoh is drawn where the robot will grasp.
        grasp = make_pose(np.array([0.55, 0.05, 0.3]), axis_angle_to_matrix([1, 0, 0], np.pi))
        heading = grasp.copy()
        heading[2, 3] += 0.1
        publisher = session.declare_publisher(bus.topics.grasp_preview)
        for _ in range(20):
            publisher.put(m.GraspPreview(stamp=time.time(), grasp_pose=matrix_to_pose(grasp),
                                         heading_pose=matrix_to_pose(heading), alpha=0.1,
                                         tracking=True).encode())
            quest.settle(0.05)
        drawn = quest.view()
        assert drawn["ghost"] and drawn["heading"], drawn
        assert drawn["state"] == "approaching", drawn
        expected_ghost = robot_axes_to_webxr(TRUE_ANCHOR @ grasp)[:3, 3]
        assert np.linalg.norm(np.array(drawn["ghost_position"]) - expected_ghost) < 1e-3
        save_screenshot(quest, "headset-page-preview.png")

        # Closing the session: tracking lost at once, not after the silence timeout.
        assert seen.last("targets").tracking
        assert press(quest, free, "end") is not None  # the panel's End session
        ended = time.monotonic()
        assert wait_until(lambda: not seen.last("targets").tracking, 2.0)
        lost_after = time.monotonic() - ended
        assert wait_until(lambda: "headset_left" in seen.codes(), 2.0), seen.codes()
        time.sleep(1.2)  # a health report
        group.check_alive()
        seen.close()
    assert lost_after < 1.0, lost_after
    assert not quest.errors, quest.errors
    # The session's capture holds the page's hand as our protocol, for `handover replay`.
    capture = read_capture(tmp_path / "page.hcap")
    frames = [hs.decode_hand(d) for _, d in capture.records]
    assert len(frames) > 100 and {f.hand for f in frames} == {"right"}
    palm = hs.relative_to_anchor(frames[-1].anchor, frames[-1].joints[hs.PALM])
    assert np.linalg.norm(palm[:3, 3] - seen.last("skeletons", "right").joints[0, :3]) < 0.01
    counters = seen.health["headset_bridge"]
    assert counters.get("received.web", 0) > 100
    assert counters.get("page.drawn", 0) > 5


def steps_taken(quest: EmulatedQuest) -> int:
    """How many calibration points the bridge has taken, as the page was told."""
    c = quest.calibration() or {}
    if c.get("done") and c.get("residual_mm") is not None:
        return c["total"]
    return len(c.get("points", []))


def wait_for_page(browser, url: str, group: ServiceGroup, token: str | None = None
                  ) -> EmulatedQuest:
    """The page, once the bridge serves it."""
    import urllib.request

    def serving() -> bool:
        group.check_alive()
        try:
            with urllib.request.urlopen(url, timeout=1.0) as response:
                return response.status == 200
        except OSError:
            return False

    assert wait_until(serving, 30.0, 0.2), "the bridge does not serve its page"
    return EmulatedQuest(browser, url, token)


def test_robot_assisted_calibration_moves_the_arm_and_fits_the_anchor(tmp_path, browser):
    """Started from the XR panel, the arm (simbot, the controller hosted in its loop)
    holds its hand at each pose of the robot-assisted procedure; the operator pinches
    between its fingertips; the fit recovers the anchor, and the gripper module never
    closes on the fingers."""
    from handover.demo import WAIT
    from handover.procs import wait_for_listener
    from services.headset_bridge.calibration import RobotAssistedPoses
    from shared.kinematics import FrankaKinematics

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    common = ["--prefix", bus.prefix, "--log-level", "INFO", "--timing", "realtime"]
    client = common + ["--mode", "client", "--connect", endpoint]
    calibration = tmp_path / "calibration.json"
    web_port = free_port()
    kinematics = FrankaKinematics()
    with ServiceGroup() as group:
        group.start("simbot", "handover.hosted",
                    common + ["--mode", "router", "--listen", endpoint, "--controller",
                              "hosted", "--profile", "authoritative"], tmp_path)
        group.start("bridge", "services.headset_bridge.service",
                    client + ["--udp", f"127.0.0.1:{free_udp_port()}", "--wait", WAIT,
                              "--web", f"127.0.0.1:{web_port}", "--calibration",
                              str(calibration)], tmp_path)
        group.start("gripper", "services.gripper.service",
                    client + ["--profile", "authoritative", "--wait", WAIT], tmp_path)
        wait_for_listener(group, endpoint)
        quest = wait_for_page(browser, f"http://127.0.0.1:{web_port}/", group)
        with open_session(bus) as session:
            arm = ArmWatch(session, bus.topics)
            quest.start()
            free = HandPlacer(quest, pinch=1.0, hand="left", origin=(-0.3, 1.2, -0.4))
            quest.set_pinch(0.0, "left")
            summon(quest, free, PANEL_AT)
            placer = HandPlacer(quest, pinch=1.0)
            quest.set_pinch(0.0)
            assert press(quest, free, "calibrate-robot") is not None  # from the XR panel
            arrivals, pinches = [], []
            for position in RobotAssistedPoses().positions:
                assert wait_until(lambda p=position: arm.still_at(kinematics, p), 20.0), \
                    f"the arm did not hold its hand at {position}: {arm.tcp(kinematics)}"
                tcp = arm.tcp(kinematics)
                arrivals.append(np.linalg.norm(tcp - position))
                quest.set_hand([0.0, 1.0, 0.3])  # out of the way first: one pinch each
                quest.settle(0.1)
                k = len(arrivals) - 1
                pinches.append(pinch_until(
                    quest, placer, webxr_point(TRUE_ANCHOR[:3, :3] @ tcp + TRUE_ANCHOR[:3, 3]),
                    lambda k=k: steps_taken(quest) > k))
            assert wait_until(lambda: (quest.calibration() or {}).get("done"), 3.0), quest.text()
            assert sum(pinches) <= len(pinches) + MISSED_PINCHES, pinches
            phases = set(arm.phases)
            commands = set(arm.commands)
            arm.close()
        group.check_alive()
    stored = json.loads(calibration.read_text())["calibrations"]["panda/webxr"]
    assert stored["method"] == "robot_assisted" and stored["max_m"] < 0.003, stored
    # Where it matters, among the poses (the handover volume), the anchor is within 3 mm;
    # at the base, half a metre away, the lever arm leaves a few millimetres more.
    fitted = pose_to_matrix(np.array(stored["anchor"]))
    centroid = np.mean(RobotAssistedPoses().positions, axis=0)
    at_centroid = (fitted[:3, :3] - TRUE_ANCHOR[:3, :3]) @ centroid \
        + fitted[:3, 3] - TRUE_ANCHOR[:3, 3]
    assert np.linalg.norm(at_centroid) < 0.003, (at_centroid, arrivals)
    assert np.linalg.norm(fitted[:3, 3] - TRUE_ANCHOR[:3, 3]) < 0.008, fitted
    assert "closing" not in phases and "grasped" not in phases, phases
    assert commands <= {"move"}, commands  # the fingers only ever opened


class ArmWatch:
    """The arm's joint states (the newest), the gripper module's phases and commands."""

    def __init__(self, session, topics) -> None:
        self.lock = threading.Lock()
        self.state: m.JointState | None = None
        self.history: list[tuple[float, np.ndarray]] = []
        self.phases: list[str] = []
        self.commands: list[str] = []
        self.subs = [
            session.declare_subscriber(topics.joint_state, self._on_state),
            session.declare_subscriber(topics.gripper_module_state, lambda s: self.phases
                                       .append(m.GripperModuleState.decode(
                                           s.payload.to_bytes()).phase)),
            session.declare_subscriber(topics.gripper_command, lambda s: self.commands
                                       .append(m.GripperCommand.decode(
                                           s.payload.to_bytes()).action)),
        ]

    def _on_state(self, sample) -> None:
        state = m.JointState.decode(sample.payload.to_bytes())
        with self.lock:
            self.state = state
            if state.seq % 20 == 0:
                self.history = self.history[-50:] + [(state.stamp, state.q.copy())]

    def tcp(self, kinematics) -> np.ndarray:
        with self.lock:
            state = self.state
        return kinematics.tcp_pose(state.q, state.gripper_width)[:3, 3]

    def still_at(self, kinematics, position, tol: float = 0.015) -> bool:
        with self.lock:
            history = list(self.history)
        if self.state is None or len(history) < 10:
            return False
        recent = [kinematics.tcp_pose(q)[:3, 3] for t, q in history[-10:]]
        moved = max(np.linalg.norm(p - recent[-1]) for p in recent)
        return moved < 0.0005 and np.linalg.norm(recent[-1] - np.asarray(position)) < tol

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()

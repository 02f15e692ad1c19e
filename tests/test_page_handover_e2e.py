"""A handover in simulation fed through the page: the simulated person's hand drives the
emulated Quest 3's hand (iwer in headless Chromium), the page streams it to the bridge,
and the robot (simbot, the controller hosted in its loop, the gripper module) takes the
object. The simulated headset's frames reach only this test, which places the emulated
hand where they say the palm is; the bridge hears the page alone. The person resumes the
stream from the XR panel with the free hand, then holds the object pinched through the
handover: the holding hand's pinch presses nothing.
"""

from __future__ import annotations

import socket
import time
import uuid

import numpy as np
import pytest

from handover.demo import WAIT, Watcher
from handover.procs import ServiceGroup, free_port, free_udp_port, wait_for_listener
from services.headset_bridge.webxr import (
    openxr_skeleton,
    robot_axes_to_webxr,
    webxr_to_robot_axes,
)
from shared import headset as hs
from shared.bus import BusConfig, open_session
from shared.geometry import make_pose, matrix_to_quat
from tests.headset_page import HandPlacer, press, summon
from tests.test_headset_clients_e2e import write_store
from tests.test_headset_page_e2e import (
    PANEL_AT,
    TRUE_ANCHOR,
    browser,  # noqa: F401  (the fixture)
    wait_for_page,
)

pytestmark = pytest.mark.e2e


class HandDriver:
    """Puts the emulated hand's palm at a robot-frame pose, through the true anchor: the
    palm's offset from the emulator's hand transform is measured once."""

    def __init__(self, quest) -> None:
        self.quest = quest
        origin = make_pose(np.array([0.0, 1.2, -0.4]), np.eye(3))
        quest.set_hand(origin[:3, 3])
        quest.settle(0.3)
        palm = openxr_skeleton(quest.joints().transpose(0, 2, 1).reshape(25, 16))[0]
        self.palm_in_hand = np.linalg.inv(webxr_to_robot_axes(origin)) @ palm

    def place(self, palm_robot: np.ndarray) -> None:
        hand = TRUE_ANCHOR @ palm_robot @ np.linalg.inv(self.palm_in_hand)
        webxr = robot_axes_to_webxr(hand)
        self.quest.set_hand(webxr[:3, 3], matrix_to_quat(webxr[:3, :3]))

    def palm_now(self) -> np.ndarray:
        """The palm the page streams now, robot frame (for the check of the placement)."""
        palm = openxr_skeleton(self.quest.joints().transpose(0, 2, 1).reshape(25, 16))[0]
        return np.linalg.inv(TRUE_ANCHOR) @ palm


def latest_palm(sock: socket.socket) -> np.ndarray | None:
    """The palm (robot frame) of the newest simulated-headset frame waiting, if any."""
    palm = None
    while True:
        try:
            data, _ = sock.recvfrom(65536)
        except BlockingIOError:
            return palm
        frame = hs.decode_hand(data)
        if frame.tracked and frame.valid[hs.PALM]:
            palm = hs.relative_to_anchor(frame.anchor, frame.joints[hs.PALM])


def test_a_handover_fed_through_the_page_succeeds(tmp_path, browser):  # noqa: F811
    endpoint, harness = f"tcp/127.0.0.1:{free_port()}", free_udp_port()
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    common = ["--prefix", bus.prefix, "--log-level", "INFO", "--timing", "realtime"]
    client = common + ["--mode", "client", "--connect", endpoint]
    calibration = tmp_path / "calibration.json"
    write_store(calibration, keys=("panda/webxr",))
    web_port = free_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", harness))
    sock.setblocking(False)
    with ServiceGroup() as group:
        group.start("simbot", "handover.hosted",
                    common + ["--mode", "router", "--listen", endpoint, "--human",
                              "cardboard_box", "--motion", "still", "--seed", "1",
                              "--headset-udp", f"127.0.0.1:{harness}", "--controller",
                              "hosted", "--profile", "authoritative"], tmp_path)
        group.start("bridge", "services.headset_bridge.service",
                    client + ["--udp", f"127.0.0.1:{free_udp_port()}", "--object",
                              "cardboard_box", "--wait", WAIT, "--web",
                              f"127.0.0.1:{web_port}", "--calibration", str(calibration)],
                    tmp_path)
        group.start("gripper", "services.gripper.service",
                    client + ["--profile", "authoritative", "--wait", WAIT], tmp_path)
        wait_for_listener(group, endpoint)
        quest = wait_for_page(browser, f"http://127.0.0.1:{web_port}/", group)
        # Paused (the 2D page's button, before the session) until the emulated hand is
        # where the person's is: its default place must not steer the arm. Resumed from
        # the XR panel, which the free left hand calls.
        quest.page.click("#pause")
        quest.start()
        free = HandPlacer(quest, pinch=1.0, hand="left", origin=(-0.3, 1.2, -0.4))
        quest.set_pinch(0.0, "left")
        summon(quest, free, PANEL_AT)
        driver = HandDriver(quest)
        with open_session(bus) as session:
            watcher = Watcher(session, bus.topics)
            placed = placement_error = None
            deadline = time.monotonic() + 90.0
            while watcher.outcome is None and time.monotonic() < deadline:
                group.check_alive()
                palm = latest_palm(sock)
                if palm is not None:
                    driver.place(palm)
                    if placed is None:
                        placed = palm
                        quest.settle(0.2)
                        placement_error = np.linalg.norm(driver.palm_now()[:3, 3]
                                                         - placed[:3, 3])
                        resumed = press(quest, free, "pause")
                        # The person holds the object pinched from here on: a long pinch
                        # of the holding hand, which must neither press nor summon.
                        quest.set_pinch(1.0)
                quest.settle(0.01)
            outcome = watcher.outcome
            shown = quest.view()["state"]
            controls = quest.controls()
            watcher.close()
    assert placement_error is not None and placement_error < 0.002, placement_error
    assert outcome is not None, "no verdict from the simulated person"
    assert outcome.success, outcome.failure
    assert 0.5 < outcome.t_a < 20.0
    assert shown in ("grasping", "done"), shown  # what the person saw at the end
    assert resumed is not None  # the one press: resume, from the free hand
    assert [p["id"] for p in controls["presses"]] == ["pause"], controls["presses"]
    assert controls["shown"], "the holding hand's long pinch dismissed the panel"
    assert not quest.errors

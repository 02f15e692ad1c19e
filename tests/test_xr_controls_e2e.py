"""The controls inside the headset (issue 28), end to end: the bridge serves the page,
headless Chromium runs it with Meta's WebXR emulator as a Quest 3, and every control is
reached as a person reaches it, by moving the emulated free hand and pinching (no
`window.handoverPage` hook is called after the Start click; the page's drawn state is
only read, to know where its buttons are).
"""

from __future__ import annotations

import uuid
from datetime import datetime, timezone

import numpy as np
import pytest

from handover.procs import ServiceGroup, free_port, wait_until
from services.headset_bridge.calibration import AnchorFit
from services.headset_bridge.calibration_store import save_calibration
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.catalog import load_catalog
from tests.headset_page import HandPlacer, press, presses, save_screenshot, summon
from tests.test_headset_page_e2e import (  # noqa: F401 (browser: a fixture)
    TRUE_ANCHOR,
    Recorder,
    browser,
    start_bridge,
    wait_for_page,
)

pytestmark = pytest.mark.e2e
# Where the person calls the panel: in front, left of the holding hand, chest high
# (WebXR axes: x right, y up, -z ahead).
SUMMON_AT = np.array([-0.2, 1.4, -0.45])


def test_every_control_is_reached_by_a_pinch_of_the_free_hand(tmp_path, browser):  # noqa: F811
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    calibration = tmp_path / "calibration.json"  # calibrated before: no marks to pinch
    save_calibration(calibration, "panda/webxr", AnchorFit(TRUE_ANCHOR, np.zeros(3), 0.0, 0.0),
                     "touch_points", datetime.now(timezone.utc))
    objects = list(load_catalog())
    with open_session(bus) as session, ServiceGroup() as group:
        seen = Recorder(session, bus.topics)
        selections: list[str] = []  # the ObjectSelections on Zenoh
        selection_sub = session.declare_subscriber(
            bus.topics.object_selection,
            lambda s: selections.append(m.ObjectSelection.decode(s.payload.to_bytes()).object))
        url = start_bridge(group, bus, endpoint, free_port(), tmp_path, calibration)
        quest = wait_for_page(browser, url, group)
        quest.start()  # the 2D page's one click: immersive from here on
        holding = HandPlacer(quest, pinch=1.0)  # the right hand holds the object
        quest.set_pinch(0.0)
        free = HandPlacer(quest, pinch=1.0, hand="left", origin=(-0.3, 1.2, -0.4))
        assert free.pinch_gap < 0.015, "the emulator's pinch must close the fingers"
        quest.set_pinch(0.0, "left")
        assert wait_until(lambda: seen.last("targets") is not None
                          and seen.last("targets").tracking, 5.0), quest.text()
        held_palm = seen.last("targets").palm_pose.copy()
        assert quest.menu() == {"objects": objects, "object": "cardboard_box",
                                "hand": "right"}

        # Summoned by a long pinch of the free hand; nothing pressed by it.
        buttons = summon(quest, free, SUMMON_AT)
        assert set(buttons) == {"pause", "hide", "object", "hand", "calibrate-touch",
                                "calibrate-robot", "check", "end"}
        assert np.linalg.norm(np.mean(list(buttons.values()), axis=0) - SUMMON_AT) < 0.02
        assert presses(quest) == []

        # Pause: the bridge sees the hand lost; resume: tracked again. One pinch, one press.
        latencies = [press(quest, free, "pause")]
        assert presses(quest) == ["pause"]
        assert wait_until(lambda: not seen.last("targets").tracking, 2.0)
        latencies.append(press(quest, free, "pause"))
        assert presses(quest) == ["pause", "pause"]
        assert wait_until(lambda: seen.last("targets").tracking, 2.0)
        save_screenshot(quest, "xr-controls.png")

        # Which object: the next in the catalog, and the bridge's target names it.
        latencies.append(press(quest, free, "object"))
        assert wait_until(lambda: seen.last("targets").object == objects[1], 2.0), \
            seen.last("targets").object
        assert wait_until(lambda: quest.menu()["object"] == objects[1], 2.0)
        assert "object" in seen.codes()
        assert wait_until(lambda: selections == [objects[1]], 2.0), selections  # announced

        # The free hand pressed four times and never moved the target: the held hand's
        # palm is where it was.
        assert np.linalg.norm(seen.last("targets").palm_pose[:3] - held_palm[:3]) < 0.003

        # The holding hand pinching on a button presses nothing.
        before = presses(quest)
        assert press(quest, holding, "end", tries=1) is None
        assert presses(quest) == before and quest.page.evaluate(
            "window.handoverPage.inSession")

        # The object in the other hand: the left now holds it and the right presses.
        latencies.append(press(quest, free, "hand"))
        assert wait_until(lambda: quest.menu()["hand"] == "left", 2.0), quest.menu()
        assert "holding_hand" in seen.codes()
        before = presses(quest)
        assert press(quest, free, "end", tries=1) is None  # the left hand holds now
        assert presses(quest) == before
        quest.set_hand((0.3, 1.0, -0.2))  # off the panel before its first pinch
        quest.settle(0.1)
        holding = HandPlacer(quest, pinch=1.0, origin=(0.3, 1.0, -0.2))  # now the free one
        quest.set_pinch(0.0)

        # End the session from XR: the bridge hears the headset leave.
        latencies.append(press(quest, holding, "end"))
        assert presses(quest)[-1] == "end"
        assert wait_until(lambda: "headset_left" in seen.codes(), 3.0), seen.codes()
        assert not quest.page.evaluate("window.handoverPage.inSession")
        group.check_alive()
        seen.close()
        selection_sub.undeclare()
    assert not quest.errors, quest.errors
    # Every press acted while its pinch was held (the figure itself: docs/headset.md).
    print(f"pinch to press (ms): {sorted(round(x) for x in latencies)}")
    assert len(latencies) == 5 and max(latencies) < 500.0, latencies

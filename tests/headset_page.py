"""The headset page in a real browser with Meta's WebXR emulator as a Quest 3.

Headless Chromium (Debian's chromium-headless-shell, which scripts/setup installs) driven
by playwright opens the page the bridge serves with ?emulate=quest3: the page loads iwer
(from the bridge, like every library it uses), which stands in for the headset's WebXR
runtime. A test moves the emulated hands and pinches; everything from the page to the
bridge is the real thing.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from services.headset_bridge.webxr import webxr_point_to_robot_axes
from shared.pairing import PairingStore, default_store_dir

CHROMIUM_FLAGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
                  "--disable-background-networking", "--disable-component-update",
                  "--no-first-run", "--disable-sync"]
MIDDLE_METACARPAL, MIDDLE_PROXIMAL, INDEX_TIP = 10, 11, 9  # WebXR joint indices


def chromium() -> str:
    path = shutil.which("chromium-headless-shell") or shutil.which("chromium")
    if path is None:
        raise RuntimeError("no chromium-headless-shell: run scripts/setup (it installs it)")
    return path


def page_token() -> str:
    """The token of the page link of a bridge started here without --pairing (its store is
    the user's: in the tests, the test run's own, see conftest.py)."""
    return PairingStore(default_store_dir() / "pairing.json").page_token


class EmulatedQuest:
    """One browser page with the emulated Quest 3; hand positions in the emulator's
    global space (m, WebXR axes), joints read back in the page's reference space."""

    def __init__(self, browser, url: str, token: str | None = None) -> None:
        """browser: a playwright Browser, or a BrowserContext (e.g. one trusting a
        certificate). token: the page link's (default: that of the user's store)."""
        self.page = browser.new_page()
        self.page.set_viewport_size({"width": 800, "height": 600})
        self.errors: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(f"{url}?token={token or page_token()}&emulate=quest3")
        self.page.wait_for_function("window.handoverPage && window.handoverPage.connected",
                                    timeout=20000)

    def start(self) -> None:
        """A click on the page's Start button, as the person gives it: the immersive
        session needs that user gesture. (Once immersive, the XR view covers the page:
        the controls are the XR panel's, reached by `summon` and `press`.)"""
        self.page.click("#start")
        self.page.wait_for_function("window.handoverPage.view.lastJoints.right",
                                    timeout=10000)

    def end(self) -> None:
        self.page.evaluate("window.handoverPage.end()")

    def set_hand(self, position, quaternion=(0.0, 0.0, 0.0, 1.0), hand: str = "right") -> None:
        x, y, z = (float(v) for v in position)
        qx, qy, qz, qw = (float(v) for v in quaternion)
        self.page.evaluate(f"""() => {{
            const h = window.handoverPage.emulator.hands.{hand};
            h.position.set({x}, {y}, {z});
            h.quaternion.set({qx}, {qy}, {qz}, {qw});
        }}""")

    def set_pinch(self, value: float, hand: str = "right") -> None:
        self.page.evaluate(
            f"window.handoverPage.emulator.hands.{hand}.updatePinchValue({float(value)})")

    def joints(self, hand: str = "right") -> np.ndarray:
        """(25, 4, 4) the page's last joints of `hand`, WebXR axes, reference space."""
        flat = self.page.evaluate(f"window.handoverPage.view.lastJoints.{hand}")
        return np.array(flat, dtype=float).reshape(25, 4, 4).transpose(0, 2, 1)

    def settle(self, seconds: float = 0.15) -> None:
        """Let the page render (and send) a few frames."""
        self.page.wait_for_timeout(seconds * 1000)

    def view(self) -> dict:
        return self.page.evaluate("window.handoverPage.view.lastDrawn")

    def calibration(self) -> dict | None:
        """The bridge's last calibration message, as the page holds it."""
        return self.page.evaluate("window.handoverPage.view.calibration")

    def text(self) -> str:
        return self.page.evaluate("window.handoverPage.view.text")

    def controls(self) -> dict:
        """The XR controls as the page drew them: shown, button centres, presses."""
        return self.page.evaluate("window.handoverPage.view.controls")

    def menu(self) -> dict:
        """The bridge's last menu, as the page holds it."""
        return self.page.evaluate("window.handoverPage.view.menu")


def palm_of(joints: np.ndarray) -> np.ndarray:
    """The OpenXR palm's position (WebXR axes): the middle metacarpal bone's centre."""
    return 0.5 * (joints[MIDDLE_METACARPAL, :3, 3] + joints[MIDDLE_PROXIMAL, :3, 3])


class HandPlacer:
    """Where to put the emulated hand so that one of its points lands somewhere: the
    offset between the emulator's hand position and that point, measured once (the hand
    keeps its orientation and pose)."""

    def __init__(self, quest: EmulatedQuest, pinch: float, quaternion=(0, 0, 0, 1.0),
                 hand: str = "right", origin=(0.0, 1.2, -0.4)) -> None:
        self.quest, self.quaternion, self.hand = quest, quaternion, hand
        quest.set_pinch(pinch, hand)
        self.origin = np.array(origin, dtype=float)
        quest.set_hand(self.origin, quaternion, hand)
        quest.settle(0.3)
        joints = quest.joints(hand)
        self.tip = joints[INDEX_TIP, :3, 3] - self.origin
        self.palm = palm_of(joints) - self.origin
        self.pinch_gap = float(np.linalg.norm(joints[INDEX_TIP, :3, 3] - joints[4, :3, 3]))

    def hand_for_tip(self, target_webxr) -> np.ndarray:
        return np.asarray(target_webxr) - self.tip

    def palm_robot_axes(self, hand_position) -> np.ndarray:
        """The palm (page space, robot axes) with the hand at `hand_position`."""
        return webxr_point_to_robot_axes(np.asarray(hand_position) + self.palm)


def pinch_at(quest: EmulatedQuest, placer: HandPlacer, target_webxr, hold_s: float = 0.4
             ) -> None:
    """Bring the index fingertip of the placer's hand to a point and pinch there, then
    open the hand."""
    quest.set_hand(placer.hand_for_tip(target_webxr), placer.quaternion, placer.hand)
    quest.settle(0.1)
    quest.set_pinch(1.0, placer.hand)
    quest.settle(hold_s)
    quest.set_pinch(0.0, placer.hand)
    quest.settle(0.25)


def pinch_until(quest: EmulatedQuest, placer: HandPlacer, target_webxr, taken,
                tries: int = 3) -> int:
    """Pinch at a point until the bridge has taken it (`taken()`), as an operator pinches
    again when the headset missed it: on two busy cores the emulated page can stall for
    longer than a pinch is held. Returns how many pinches it took: a test bounds the
    retries, so that a page or bridge that misses pinches fails instead of being retried."""
    for attempt in range(1, tries + 1):
        pinch_at(quest, placer, target_webxr)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            if taken():
                return attempt
            quest.settle(0.05)
    raise AssertionError(f"no pinch taken at {target_webxr} after {tries} tries: "
                         f"{quest.text()}")


def presses(quest: EmulatedQuest) -> list[str]:
    """The XR panel's buttons pressed so far, in order."""
    return [p["id"] for p in quest.controls()["presses"]]


def summon(quest: EmulatedQuest, free: HandPlacer, at, tries: int = 2) -> dict:
    """A long pinch of the free hand where nothing is: the XR panel appears there. Its
    buttons' centres (page space, WebXR axes). A pinch the page did not see (two busy
    cores can stall the emulated page for longer than a pinch) is made again, `tries`
    times at most."""
    for _ in range(tries):
        pinch_at(quest, free, at, hold_s=1.2)
        wait_for_frames(quest)
        if quest.controls()["shown"]:
            return quest.controls()["buttons"]
    raise AssertionError(f"no panel after {tries} long pinches: {quest.controls()}")


def press(quest: EmulatedQuest, hand: HandPlacer, button: str, tries: int = 2
          ) -> float | None:
    """A pinch of `hand` on the XR panel's `button`, held for half a second, as a person
    presses it; made again (at most `tries` times) when the page drew its frames and no
    press came (a stalled page saw no pinch). The time (ms, the page's clock) from the
    pinch to the press, or None: no press from any."""
    for _ in range(tries):
        quest.set_hand(hand.hand_for_tip(quest.controls()["buttons"][button]),
                       hand.quaternion, hand.hand)
        quest.settle(0.1)
        before = len(quest.controls()["presses"])
        pinched = quest.page.evaluate(f"""() => {{
            const t = performance.now();
            window.handoverPage.emulator.hands.{hand.hand}.updatePinchValue(1.0);
            return t; }}""")
        quest.settle(0.5)
        quest.set_pinch(0.0, hand.hand)
        quest.settle(0.25)
        wait_for_frames(quest)  # every frame since the pinch judged
        made = quest.controls()["presses"][before:]
        if made:
            return made[0]["at"] - pinched
    return None


def wait_for_frames(quest: EmulatedQuest, frames: int = 3, timeout_s: float = 5.0) -> None:
    """Until the page has drawn `frames` more frames (an ended session draws none)."""
    start = quest.page.evaluate("window.handoverPage.view.drawnFrames")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and quest.page.evaluate(
            "window.handoverPage.inSession") and quest.page.evaluate(
            "window.handoverPage.view.drawnFrames") < start + frames:
        quest.settle(0.05)


def save_screenshot(quest: EmulatedQuest, name: str) -> Path:
    """A screenshot kept as a test artifact (out/test-artifacts/)."""
    out = Path(__file__).resolve().parents[1] / "out" / "test-artifacts"
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    quest.page.screenshot(path=str(path))
    return path

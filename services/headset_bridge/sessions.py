"""The page and Hand Tracking Streamer as headsets: their sessions with the bridge.

Beside our UDP protocol the bridge speaks to headsets that exist today (realtime only):
the WebXR page it serves itself and HTS (clients.py: transports and codecs). Over the
page's WebSocket only a page opened with the token of the link the bridge prints is
heard (web.py); of the paired, one headset at a time (admission.py). These clients have
no spatial anchor: each hand, in robot axes in the headset's frame (webxr.py, hts.py),
goes to the robot base frame through the client's calibrated anchor (headsets.py), and
pinches of the holding hand drive a calibration. The page is told the handover's state
(status.py) and shown the robot's grasp preview; its controls in XR say which object is
held and in which hand.
"""

from __future__ import annotations

import itertools
import logging
import time
from typing import Protocol

import numpy as np

from services.headset_bridge import hts, webxr
from services.headset_bridge.admission import Admission, Listening
from services.headset_bridge.clients import Arrival, HtsClient, WebClient
from services.headset_bridge.hand import Hand, HeadsetHand, untracked
from services.headset_bridge.headsets import ClientOptions, HeadsetCalibration
from services.headset_bridge.status import STATE_TEXT, handover_state
from services.headset_bridge.webxr import (
    CalibrateMessage,
    DrawnMessage,
    HandsMessage,
    HoldingHandMessage,
    MenuRequest,
    ObjectMessage,
    SessionMessage,
    encode_to_page,
    matrix_to_pose7,
    robot_axes_to_webxr,
)
from shared import messages as m
from shared.bus import Inbox
from shared.geometry import pose_to_matrix
from shared.headset import encode_hand
from shared.topics import Topics

PAGE_PREVIEW_HZ = 60.0


class Bridge(Protocol):
    """What the sessions need of the bridge they feed."""

    def on_hand(self, hand: Hand, now: float) -> None:
        """A good hand of the paired headset, robot base frame."""

    def headset_left(self, peer: str, now: float) -> None:
        """The paired headset closed its session or its connection."""

    def tracking(self) -> bool | None:
        """Whether the hand is tracked (None: never seen)."""

    holding_hand: str  # which hand holds the object (left, right): the one followed
    object_name: str  # the catalog name of the object it holds
    object_names: tuple[str, ...]  # the catalog's, for the page's object button

    def select_object(self, name: str, announce: bool = False) -> str | None:
        """The person holds `name` now (`announce`: as an ObjectSelection on Zenoh too);
        None, or why not (not in the catalog)."""

    def set_holding_hand(self, hand: str, now: float) -> None:
        """The object is in `hand` now; the other one presses the page's controls."""


def open_clients(options: ClientOptions, log: logging.Logger) -> list:
    """The page's server and HTS's ports the options ask for, open."""
    clients = []
    if options.web is not None:
        clients.append(WebClient(options.web, log))
    if options.hts_udp is not None or options.hts_tcp is not None:
        clients.append(HtsClient(options.hts_udp, options.hts_tcp, log, options.hts_from))
        if options.hts_udp is not None:
            log.warning("HTS over UDP cannot be authenticated (the app does not sign "
                        "its frames): %s", f"only {options.hts_from} is heard" if
                        options.hts_from else "pin the headset with --hts-from ADDRESS, "
                        "or use USB (TCP)")
    for client in clients:
        log.info("%s client on %s", client.kind, client.address)
    return clients


class ClientSessions:
    """The clients polled each turn: every arrival refused (counted), admitted, or turned
    into the bridge's hands, calibration requests and page messages."""

    def __init__(self, session, topics: Topics, clients: list, options: ClientOptions,
                 calibration: HeadsetCalibration, admission: Admission,
                 listening: Listening, preview_seq: itertools.count, bridge: Bridge) -> None:
        self.clients = clients
        self.options = options
        self.calibration = calibration
        self.admission = admission
        self.listening = listening
        self.preview_seq = preview_seq  # shared with our protocol's previews
        self.bridge = bridge
        self.gripper_phase: str | None = None
        self.gripper_request = ""  # what the gripper module asks of the person
        self.last_preview: m.GraspPreview | None = None
        self._shown = (listening.generation, "")  # the page's state, for that headset
        self._page_preview_t = 0.0
        self._client_seq = 0
        self.inbox_module = Inbox(session, topics, "gripper_module_state",
                                  admission.counters, admission.log) if clients else None

    def poll(self) -> bool:
        """Take in what every client received; True if anything came."""
        busy = False
        for client in self.clients:
            for arrival in client.poll():
                busy = True
                self.on_arrival(client, arrival, time.monotonic())
        if self.inbox_module is not None:
            for state in self.inbox_module.drain():
                self.gripper_phase, self.gripper_request = state.phase, state.request
        return busy

    def on_arrival(self, client, a: Arrival, now: float) -> None:
        admission = self.admission
        if a.closed:
            if a.error:
                admission.refuse("second_client", a.peer, a.error)
            elif admission.pairing.release(a.peer):
                self.bridge.headset_left(a.peer, now)
            return
        if not admission.flood.allow(a.peer, now):
            admission.refuse("flood", a.peer, "more messages than a headset sends")
            return
        if a.error:
            admission.refuse(a.reason or client.kind, a.peer, a.error)
            return
        if not self.listening.admit(client, a.peer):
            return
        msg = a.message
        if isinstance(msg, DrawnMessage):
            admission.counters.add("page.drawn")
            return
        admission.counters.add(f"received.{client.kind}")
        if isinstance(msg, HandsMessage):
            self._on_page_hands(client, msg, now)
        elif isinstance(msg, hts.HtsHand):
            self._on_hts_hand(client, msg, now)
        elif isinstance(msg, SessionMessage):
            admission.emit("headset_session", "info",
                           f"{a.peer}: immersive session {msg.state}")
            if msg.state == "ended":
                self.bridge.headset_left(a.peer, now)
        elif isinstance(msg, CalibrateMessage):
            self.send_page(self.calibration.request(client.kind, msg.action, msg.method))
        elif isinstance(msg, MenuRequest | ObjectMessage | HoldingHandMessage):
            self._on_control(msg, now)

    def _on_control(self, msg, now: float) -> None:
        """The page's controls: what they offer, which object, which hand; each answered
        with the menu as the bridge now has it (the panel shows what the robot will act
        on)."""
        if isinstance(msg, ObjectMessage):
            refused = self.bridge.select_object(msg.name, announce=True)
            if refused is not None:
                self.send_page(encode_to_page("refused", reason=refused))
        elif isinstance(msg, HoldingHandMessage):
            self.bridge.set_holding_hand(msg.hand, now)
        self.send_page(encode_to_page("menu", objects=list(self.bridge.object_names),
                                      object=self.bridge.object_name,
                                      hand=self.bridge.holding_hand))

    def _on_page_hands(self, client, msg: HandsMessage, now: float) -> None:
        for hand in msg.hands:
            if hand.hand == self.bridge.holding_hand and hand.tracked:
                self.send_page(self.calibration.on_fingertips(client.kind, now,
                                                              *hand.fingertips()))
        anchor = self.calibration.anchor(client.kind)
        if anchor is None:
            self.admission.counters.add("uncalibrated.web")
            return
        for hand in msg.hands:
            self._on_client_hand(webxr.to_headset_hand(hand, msg.seq, msg.t), anchor, now)
        if not msg.hands and self.bridge.tracking() is not None:
            # The page sees no hand at all: the holding hand is not tracked.
            self.bridge.on_hand(untracked(self.bridge.holding_hand, msg.seq, msg.t), now)

    def _on_hts_hand(self, client, hand: hts.HtsHand, now: float) -> None:
        anchor = self.calibration.anchor(client.kind)
        t = now if hand.send_time_ns is None else hand.send_time_ns * 1e-9
        seen = hts.to_headset_hand(hand, self._client_seq, t)
        self._client_seq += 1
        tips = seen.fingertips() if hand.hand == self.bridge.holding_hand else None
        if tips is not None:
            self.calibration.on_fingertips(client.kind, now, *tips)
        if anchor is None:
            self.admission.counters.add("uncalibrated.hts")
            return
        self._on_client_hand(seen, anchor, now)

    def _on_client_hand(self, seen: HeadsetHand, anchor: np.ndarray, now: float) -> None:
        """A page's or HTS's hand: into a capture as our protocol's datagram (the holding
        hand's, calibrated), so that `handover replay` plays a real headset's session
        back like a simulated one; then, in the robot base frame, as any hand."""
        capture = self.admission.capture
        if capture is not None and seen.hand == self.bridge.holding_hand:
            capture.write(now, encode_hand(seen.unity_frame(anchor)))
        self.bridge.on_hand(seen.relative_to(anchor), now)

    # --- to the page -------------------------------------------------------------------------

    def send_page(self, message: bytes | None) -> None:
        """To the paired page, if the paired headset is one."""
        client, peer = self.listening.client, self.admission.pairing.peer
        if message is not None and client is not None and client.can_preview \
                and peer is not None:
            client.send(peer, message)

    def on_preview(self, p: m.GraspPreview) -> bool:
        """The controller's grasp preview: to the paired client if there is one (True),
        else it is our protocol's to send (False)."""
        self.last_preview = p
        if self.listening.client is None:
            return False
        self._send_page_preview(p)
        return True

    def _send_page_preview(self, p: m.GraspPreview) -> None:
        """The preview in the page's space, at most PAGE_PREVIEW_HZ (the page draws at
        the headset's rate and keeps the last one)."""
        anchor = self.calibration.anchor(self.listening.client.kind)
        now = time.monotonic()
        if anchor is None or now - self._page_preview_t < 1.0 / PAGE_PREVIEW_HZ:
            return
        self._page_preview_t = now
        state = self._handover_state()
        self._shown = (self.listening.generation, state)
        self.send_page(encode_to_page(
            "preview", seq=next(self.preview_seq), t=p.stamp, alpha=float(p.alpha),
            tracking=bool(p.tracking), state=state, text=STATE_TEXT[state],
            grasp_pose=matrix_to_pose7(robot_axes_to_webxr(anchor @ pose_to_matrix(
                p.grasp_pose))),
            heading_pose=matrix_to_pose7(robot_axes_to_webxr(anchor @ pose_to_matrix(
                p.heading_pose)))))

    def _handover_state(self) -> str:
        client = self.listening.client
        kind = client.kind if client is not None else "web"
        return handover_state(self.calibration.anchor(kind) is not None,
                              self.calibration.calibrating, self.bridge.tracking(),
                              self.last_preview is not None, self.gripper_phase,
                              self.gripper_request)

    def update_page(self) -> None:
        """Tell the page when the state changes without a preview to carry it (lost
        tracking, calibration, no robot yet)."""
        client = self.listening.client
        if client is None or not client.can_preview:
            return
        state = self._handover_state()
        if (self.listening.generation, state) != self._shown:
            self._shown = (self.listening.generation, state)
            self.send_page(encode_to_page("status", state=state, text=STATE_TEXT[state],
                                          keep_preview=state in ("grasping", "done",
                                                                 "bring closer")))

    def close(self) -> None:
        if self.inbox_module is not None:
            self.inbox_module.close()
        for client in self.clients:
            client.close()

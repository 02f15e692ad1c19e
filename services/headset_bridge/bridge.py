"""The headset bridge's loop: hands in from the headset, the hand target out.

`BridgeService` puts the parts together (service.py describes the whole service and
starts it): our UDP protocol's endpoint (udp.py), the page and HTS (sessions.py), the
lockstep accounting (lockstep.py) and the arm during a robot-assisted calibration
(calibration_drive.py). A good frame of the paired headset becomes a Hand (hand.py) once;
from it go out the calibrated 26-joint skeleton (HandSkeleton) and the core's target
(HandTarget). The controller's grasp preview goes back to the paired headset.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from dataclasses import replace

import numpy as np

from services.headset_bridge.admission import (
    Admission,
    FloodGuard,
    HeadsetPairing,
    Listening,
    Refusals,
)
from services.headset_bridge.calibration_drive import CalibrationDrive
from services.headset_bridge.core import BridgeCore, BridgeOutput, TargetMessages
from services.headset_bridge.hand import IDENTITY_POSE, Hand, hand_from_unity
from services.headset_bridge.headsets import ClientOptions, HeadsetCalibration
from services.headset_bridge.lockstep import LockstepSync
from services.headset_bridge.sessions import ClientSessions, open_clients
from services.headset_bridge.udp import UdpEndpoint
from shared import clock
from shared import messages as m
from shared.bus import Idle
from shared.capture import CaptureWriter
from shared.catalog import load_catalog, lookup
from shared.node import Node
from shared.params import ConfigError
from shared.topics import Topics

SERVICE = "headset_bridge"
# While the headset is silent (the hand lost) the last target goes out again at this
# period: on the robot side a stale target then means the bridge or its link is gone.
TARGET_HEARTBEAT_S = 0.02


class BridgeService(Node):
    NAME = SERVICE

    def __init__(self, session, topics: Topics, object_name: str, udp: tuple[str, int],
                 timing: str = "realtime", logger: logging.Logger | None = None,
                 capture: str | None = None, options: ClientOptions | None = None) -> None:
        # The events first: the calibration may start at once (--calibrate) and say so.
        super().__init__(session, topics, logger, idle=Idle.for_timing(timing)
                         if timing == "lockstep" else Idle("sleep", 0.0005))
        self.timing = timing
        self.options = options or ClientOptions()
        # The raw stream, as it arrives (bad datagrams included), for `handover replay`.
        self.capture = CaptureWriter(capture, object_name,
                                     "sim" if timing == "lockstep" else "wall") \
            if capture else None
        self.catalog = load_catalog()
        self.core = BridgeCore(lookup(object_name, self.catalog))
        self.object_name = object_name
        self.object_names = tuple(self.catalog)
        self.holding_hand = self.options.hand  # the page's XR panel may change it
        self.admission = Admission(self.counters, self.log, Refusals(self.counters, self.log),
                                   FloodGuard(), HeadsetPairing(), self.capture, self._event)
        self.udp = UdpEndpoint(udp, self.options.pairing_file, self.admission)
        if self.options.web is not None:
            self.options = replace(self.options, web=replace(self.options.web,
                                                             token=self.udp.pairs.page_token))
        clients = open_clients(self.options, self.log)
        self.calibration = HeadsetCalibration(self.options, self.log, self._event)
        self.listening = Listening(self.admission)
        self.preview_seq = itertools.count(1)
        self.sessions = ClientSessions(session, topics, clients, self.options,
                                       self.calibration, self.admission, self.listening,
                                       self.preview_seq, self)
        self.pub_target = self.publisher("hand_target")
        self.pub_object = self.publisher("object_selection")  # a choice made in the headset
        self.drive = CalibrationDrive(session, topics, self.counters, self.log,
                                      self.calibration, self.pub_target)
        self.pub_skeleton = self.outlet("hand_skeleton")
        self.inbox_preview = self.inbox("grasp_preview")
        self.inbox_object = self.inbox("object_selection")
        self.lockstep = LockstepSync(session, topics, self.counters, self.log, self.idle,
                                     self.udp) if timing == "lockstep" else None
        self._last_out: BridgeOutput | None = None
        self._published_t = 0.0  # monotonic time of the last hand target published
        self.targets = TargetMessages()
        self.udp.announce_pairing(self.options.pair)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            busy = self._tick_lockstep() if self.timing == "lockstep" else self._tick_realtime()
            for sel in self.inbox_object.drain():
                self.select_object(sel.object)
            for preview in self.inbox_preview.drain():
                self._send_preview(preview)
            self.health.maybe_publish(clock.now())
            if not busy:
                self.idle()
        self.health.publish(clock.now())

    def _tick_realtime(self) -> bool:
        busy = self._receive(time.monotonic())
        busy = self.sessions.poll() or busy
        lost = self.core.check(time.monotonic())
        if lost is not None:
            self._lost(lost)
        if self.drive.step():
            pass  # the arm holds calibration poses: the hand's targets wait
        elif self._last_out is not None and (
                busy or lost is not None
                or time.monotonic() - self._published_t >= TARGET_HEARTBEAT_S):
            self._publish(self._last_out, clock.now())
        if self.sessions.clients:
            self.sessions.update_page()
        return busy

    def _tick_lockstep(self) -> bool:
        """At each robot tick: the datagrams due by it, then a target stamped with it."""
        states, came = self.lockstep.new_states()
        for state in states:
            self._receive(state.stamp, self.lockstep.due(state.stamp))
            lost = self.core.check(state.stamp)
            if lost is not None:
                self._lost(lost)
            if self._last_out is not None:
                self._publish(self._last_out, state.stamp)
            else:  # nothing seen yet: still answer the tick, so nobody waits for us
                self.pub_target.put(self.targets.make(None, state.stamp, self.object_name))
        return came

    def _receive(self, now: float, count: int | None = None) -> bool:
        """Take in the datagrams waiting (the first `count` of them, if given)."""
        queued = self.udp.take(count)
        for data, addr in queued:
            opened = self.udp.open(data, addr, now)
            if opened is None:
                continue  # refused (counted) or a pairing, answered
            peer, frame = opened
            if frame is None:  # the headset says bye
                if self.admission.pairing.release(peer):
                    self.headset_left(peer, now)
                continue
            if not self.listening.admit(None, peer):
                continue
            self.counters.add("received.headset")
            self.udp.heard(addr, frame.anchor)
            self.on_hand(hand_from_unity(frame), now)
        return bool(queued)

    def _lost(self, out: BridgeOutput) -> None:
        self._last_out = out
        self._event("tracking_lost", "warning", "no hand frames: holding the target")

    # --- what the sessions and the endpoint feed -------------------------------------------

    def on_hand(self, hand: Hand, now: float) -> None:
        """A good hand of the paired headset: skeleton, core, tracking events."""
        if self.pub_skeleton.wanted:
            self._publish_skeleton(hand, now)
        if hand.hand != self.holding_hand:
            return  # the other hand is drawn, not followed
        was_tracking = self.core.last is not None and self.core.last.tracking
        out = self.core.on_hand(hand, now)
        if self.core.refused is not None:  # a hand no person has: not followed
            self.counters.error("rejected.implausible_hand", self.core.refused)
        if self.core.skeleton_refused is not None:  # followed, without its joints
            self.counters.error("rejected.implausible_skeleton", self.core.skeleton_refused)
        if out is not None:
            if out.tracking and not was_tracking:
                self._event("tracking", "info",
                            f"tracking the hand holding {self.object_name}")
            self._last_out = out

    def headset_left(self, peer: str, now: float) -> None:
        """The paired headset closed its session or its socket: tracking is lost now,
        not after the silence timeout."""
        self.admission.pairing.release(peer)
        if self.core.last is not None and self.core.last.tracking:
            lost = self.core.lose(now)
            self._lost(lost)
            self._publish(lost, clock.now())
        self._event("headset_left", "warning", f"{peer} left")

    def tracking(self) -> bool | None:
        return None if self.core.last is None else self.core.last.tracking

    def select_object(self, name: str, announce: bool = False) -> str | None:
        """The person names the object they hold (Zenoh's ObjectSelection, or the page's
        XR panel: `announce` then puts it on Zenoh as an ObjectSelection too, for the
        recording and any other node); why not, for a name the catalog lacks."""
        if name == self.object_name:
            return None  # held already (our own announcement, heard back)
        try:
            obj = lookup(name, self.catalog)
        except ConfigError as exc:
            self.counters.error("rejected.object", str(exc))
            self._event("object_refused", "warning", str(exc))
            return str(exc)
        self.core.set_object(obj)
        self.object_name = name
        self._event("object", "info", f"the person holds {name}")
        if announce:
            self.pub_object.put(m.ObjectSelection(stamp=clock.now(), object=name))
        return None

    def set_holding_hand(self, hand: str, now: float) -> None:
        """The object is in the other hand now: the target follows it from its next frame
        (tracking is lost until then: the palm jumps from one hand to the other)."""
        if hand == self.holding_hand:
            return
        self.holding_hand = hand
        if self.core.last is not None and self.core.last.tracking:
            lost = self.core.lose(now)
            self._lost(lost)
            self._publish(lost, clock.now())
        self._event("holding_hand", "info", f"the {hand} hand holds {self.object_name}")

    # --- out -----------------------------------------------------------------------------

    def _publish_skeleton(self, hand: Hand, now: float) -> None:
        joints = np.where(hand.valid[:, None], hand.joints, IDENTITY_POSE)
        stamp = now if self.timing == "lockstep" else clock.now()
        self.pub_skeleton.put(m.HandSkeleton(
            stamp=stamp, joints=joints, valid=hand.valid.astype(float), radii=hand.radii,
            tracking=hand.tracked, hand=hand.hand))

    def _publish(self, out: BridgeOutput, stamp: float) -> None:
        self._published_t = time.monotonic()
        self.pub_target.put(self.targets.make(out, stamp, self.object_name))

    def _send_preview(self, p: m.GraspPreview) -> None:
        if self.sessions.on_preview(p):
            return  # the paired headset is the page's or HTS's
        if self.udp.headset_addr is None or self.udp.anchor is None:
            return
        self.udp.send_preview(p, next(self.preview_seq))

    def _event(self, code: str, severity: str, detail: str) -> None:
        self.events.emit(clock.now(), code, severity, detail)

    def close(self) -> None:
        if self.lockstep is not None:
            self.lockstep.close()
        self.drive.close()
        self.sessions.close()
        super().close()
        self.udp.close()
        if self.capture is not None:
            self.capture.close()
            self.log.info("captured %d headset datagrams to %s", self.capture.count,
                          self.capture.path)

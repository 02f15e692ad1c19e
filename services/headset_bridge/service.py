"""The headset bridge service: the headset protocol endpoint (UDP) and the hand target.

Hand frames arrive as UDP datagrams (docs/headset-protocol.md). Each is validated; a bad
one is dropped, counted as `rejected.headset` with its reason in the health report and
the log, and the stream goes on. Good frames go through the bridge core (calibration,
filters, catalog target, tracking state) and out as a HandTarget on Zenoh, with the
calibrated 26-joint skeleton as a HandSkeleton. The
controller's grasp preview goes back to the headset that sent the last good frame, in the
headset's own frame. The held object is named on the command line and can be changed at
run time by an ObjectSelection message. With --capture FILE it also writes every datagram
as it arrived to a capture file (shared/capture.py), which `handover replay` plays back
(from the page or HTS: the holding hand's frames, converted to our protocol).

In realtime the targets carry the bridge's clock (shared.clock.now: the wall clock at
start, then monotonic, so a clock step changes nothing; receivers map it into theirs).
In lockstep (simulation) the bridge follows the simulator's clock: at each joint state it
takes in every datagram already sent (simbot sends a tick's frames before it publishes
the tick's state, and loopback UDP delivers at once), then answers with a target stamped
with that state's time, so that the controller and the gripper module, synchronised on
it, see the same target at the same tick in every run.

Beside our UDP protocol it speaks to headsets that exist today (realtime only): the WebXR
page it serves itself (`--web HOST:PORT`), and Hand Tracking Streamer (`--client hts`).
Pairing (shared/pairing.py, docs/headset-protocol.md): over UDP the bridge takes only
frames sealed with the key of a paired headset (paired once with the one-time code it
logs); the page only over a WebSocket opened with the token of the link it prints. Of the
paired, one headset at a time is heard: the first, until it leaves; a silent one is
tracking lost, never a reason to listen to another. Anything else is dropped, counted by
reason and logged at most once a second; every peer is rate-limited.
Those clients have no spatial anchor: their anchor comes from a calibration (pinches at
known points, calibration.py), stored per robot and client in `--calibration FILE`.
"""

from __future__ import annotations

import argparse
import logging
import socket
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from services.headset_bridge import hts, webxr
from services.headset_bridge.clients import Arrival, HtsClient, WebClient
from services.headset_bridge.core import (
    BridgeCore,
    BridgeOutput,
    FloodGuard,
    HeadsetPairing,
    handover_state,
    joint_rows,
)
from services.headset_bridge.hand import (
    IDENTITY_POSE,
    Hand,
    HeadsetHand,
    hand_from_unity,
    untracked,
)
from services.headset_bridge.headsets import (
    ClientOptions,
    HeadsetCalibration,
    default_calibration_file,
)
from services.headset_bridge.web import WebConfig, ensure_certificate
from services.headset_bridge.webxr import (
    CalibrateMessage,
    DrawnMessage,
    HandsMessage,
    SessionMessage,
    encode_to_page,
    matrix_to_pose7,
    robot_axes_to_webxr,
)
from shared import clock
from shared import messages as m
from shared.bus import (
    Counters,
    Events,
    Health,
    Idle,
    Inbox,
    Outlet,
    add_bus_arguments,
    bus_from_args,
    run_service,
    setup_logging,
)
from shared.capture import CaptureWriter
from shared.catalog import load_catalog, lookup
from shared.geometry import matrix_to_pose, pose_to_matrix
from shared.headset import (
    HeadsetError,
    PreviewFrame,
    decode_hand,
    encode_hand,
    encode_preview,
    is_bye,
    robot_to_headset,
)
from shared.pairing import (
    PAIR_REQUEST_MAGIC,
    PREVIEW_MAGIC,
    CodeWindow,
    PairingError,
    PairingStore,
    Sealer,
    default_store_dir,
    show_code,
)
from shared.params import ConfigError
from shared.ports import bind as bind_port
from shared.ports import is_loopback
from shared.robot import add_robot_argument, robot_model
from shared.topics import Topics

SERVICE = "headset_bridge"
PAGE_PREVIEW_HZ = 60.0
CALIBRATION_TARGET_PERIOD_S = 0.01
STATE_TEXT = {
    "not calibrated": "Not calibrated: press a calibrate button",
    "calibrating": "Calibrating",
    "waiting": "Waiting for the robot",
    "approaching": "The robot is coming for the object",
    "grasping": "Grasping: hold still",
    "done": "Done: let go",
    "tracking lost": "Tracking lost: show your hand",
    "bring closer": "Out of the robot's reach: bring the object closer",
}
# Refusals counted by the pairing's reason: a stranger, a forgery, a datagram sent again,
# a bad pairing request.
PAIRING_COUNTERS = {"unpaired": "unpaired", "unknown_key": "unpaired", "bad_tag": "forged",
                    "replayed": "replayed", "malformed": "unpaired", "bad_code": "pairing",
                    "no_code": "pairing"}
REJECT_LOG_PERIOD_S = 1.0
MAX_BYE_BYTES = 32  # a "bye" is a few bytes: a hand frame is not unpacked twice
# While the headset is silent (the hand lost) the last target goes out again at this
# period: on the robot side a stale target then means the bridge or its link is gone.
TARGET_HEARTBEAT_S = 0.02
LOCKSTEP_WAIT_S = 0.5  # longest wait for simbot's headset report or its datagrams


class BridgeService:
    def __init__(self, session, topics: Topics, object_name: str, udp: tuple[str, int],
                 timing: str = "realtime", logger: logging.Logger | None = None,
                 capture: str | None = None, options: ClientOptions | None = None) -> None:
        self.timing = timing
        self.options = options or ClientOptions()
        # The raw stream, as it arrives (bad datagrams included), for `handover replay`.
        self.capture = CaptureWriter(capture, object_name,
                                     "sim" if timing == "lockstep" else "wall") \
            if capture else None
        self.log = logger or logging.getLogger(SERVICE)
        self.catalog = load_catalog()
        self.core = BridgeCore(lookup(object_name, self.catalog))
        self.object_name = object_name
        self.counters = Counters()
        self.idle = Idle.for_timing(timing) if timing == "lockstep" else Idle("sleep", 0.0005)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind_port(self.sock, udp, "the bridge's headset UDP port")
        self.sock.setblocking(False)
        self.headset_addr: tuple[str, int] | None = None
        self.anchor: np.ndarray | None = None
        self.preview_seq = 0
        self.pairing = HeadsetPairing()
        self.pairs = PairingStore(self.options.pairing_file or default_pairing_file())
        self.code: CodeWindow | None = None
        self._last_pair: tuple[bytes, bytes] = (b"", b"")  # (request, our answer)
        self._sealers: dict[str, Sealer] = {}  # previews back to keyed headsets
        self._logged_reject: dict[str, float] = {}
        self.flood = FloodGuard()
        if self.options.web is not None:
            self.options = replace(self.options, web=replace(self.options.web,
                                                             token=self.pairs.page_token))
        self.clients = self._open_clients()
        self.calibration = HeadsetCalibration(self.options, self.log, self._event)
        self.paired_client = None  # the client of the paired peer (None: our UDP protocol)
        self.gripper_phase: str | None = None
        self.gripper_request = ""  # what the gripper module asks of the person
        self.last_preview: m.GraspPreview | None = None
        self._page_state = ""
        self._page_preview_t = 0.0
        self._client_seq = 0
        self.inbox_module = Inbox(session, topics.gripper_module_state, m.GripperModuleState,
                                  self.counters, self.log) if self.clients else None
        self.session, self.topics = session, topics
        self.inbox_arm: Inbox | None = None  # joint states, during a robot calibration
        self._calibration_target_t = 0.0
        self._calibration_pose = IDENTITY_POSE
        self.pub_target = session.declare_publisher(topics.hand_target)
        self.pub_skeleton = Outlet(session, topics.hand_skeleton)
        self.events = Events(session, topics, SERVICE, self.log)
        self.inbox_preview = Inbox(session, topics.grasp_preview, m.GraspPreview,
                                   self.counters, self.log)
        self.inbox_object = Inbox(session, topics.object_selection, m.ObjectSelection,
                                  self.counters, self.log)
        self.inbox_state = Inbox(session, topics.joint_state, m.JointState, self.counters,
                                 self.log) if timing == "lockstep" else None
        # In lockstep with simbot's headset: how many datagrams it had sent by each state.
        self.inbox_sent = Inbox(session, topics.headset_sent, m.HeadsetSent, self.counters,
                                self.log) if timing == "lockstep" else None
        self._sent: list[m.HeadsetSent] = []
        self._sim_headset = False  # simbot reports what its headset sent
        self._sent_count = 0  # datagrams it had sent by the last state answered
        self._queued: list[tuple[bytes, tuple]] = []
        self.received_datagrams = 0
        self._last_out: BridgeOutput | None = None
        self._published_t = 0.0  # monotonic time of the last hand target published
        self._last_tick: tuple[int, float] | None = None  # lockstep: (seq, stamp) answered
        self.health = Health(session, topics, SERVICE, self.counters)
        self._announce_pairing()

    def _announce_pairing(self) -> None:
        """Log how to pair: a one-time code if asked or if no headset is paired yet."""
        names = sorted(c.name for c in self.pairs.clients.values())
        if names:
            self.log.info("paired headsets (UDP): %s (store %s)", ", ".join(names),
                          self.pairs.path)
        if self.options.pair or not names:
            self.code = CodeWindow(time.monotonic())
            self.log.warning("PAIRING CODE %s: pair a headset of our UDP protocol with it "
                             "within 10 minutes (`handover pair --code %s --bridge "
                             "HOST:PORT`); it works once", show_code(self.code.code),
                             show_code(self.code.code))

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            busy = self._tick_lockstep() if self.timing == "lockstep" else self._tick_realtime()
            for sel in self.inbox_object.drain():
                self._select(sel.object)
            for preview in self.inbox_preview.drain():
                self._send_preview(preview)
            self.health.maybe_publish(clock.now())
            if not busy:
                self.idle()
        self.health.publish(clock.now())

    def _tick_realtime(self) -> bool:
        busy = self._receive(time.monotonic())
        for client in self.clients:
            for arrival in client.poll():
                busy = True
                self._on_arrival(client, arrival, time.monotonic())
        if self.inbox_module is not None:
            for state in self.inbox_module.drain():
                self.gripper_phase, self.gripper_request = state.phase, state.request
        lost = self.core.check(time.monotonic())
        if lost is not None:
            self._lost(lost)
        if self._robot_calibration():
            pass  # the arm holds calibration poses: the hand's targets wait
        elif self._last_out is not None and (
                busy or lost is not None
                or time.monotonic() - self._published_t >= TARGET_HEARTBEAT_S):
            self._publish(self._last_out, clock.now())
        if self.clients:
            self._update_page()
        return busy

    def _robot_calibration(self) -> bool:
        """During a robot-assisted calibration: the arm's TCP is sent to each step's pose
        (a HandTarget the gripper module never grasps), and its joint states measure
        where the TCP is at each pinch. True while it runs."""
        pose = self.calibration.robot_pose()
        if pose is None:
            if self.inbox_arm is not None:  # just ended: the arm holds, the hand is next
                self.inbox_arm.close()
                self.inbox_arm = None
                self._publish_calibration_target(tracking=False)
            return False
        self._calibration_pose = matrix_to_pose(pose)
        if self.inbox_arm is None:
            self.inbox_arm = Inbox(self.session, self.topics.joint_state, m.JointState,
                                   self.counters, self.log)
        states = self.inbox_arm.drain()
        if states:
            self.calibration.on_joint_state(states[-1].q, states[-1].gripper_width)
        now = time.monotonic()
        if now - self._calibration_target_t >= CALIBRATION_TARGET_PERIOD_S:
            self._calibration_target_t = now
            self._publish_calibration_target(tracking=True)
        return True

    def _publish_calibration_target(self, tracking: bool) -> None:
        self.pub_target.put(m.HandTarget(
            stamp=clock.now(), grasp_pose=self._calibration_pose, twist=np.zeros(6),
            palm_pose=self._calibration_pose, tracking=tracking,
            object=m.CALIBRATION_TARGET).encode())

    def _tick_lockstep(self) -> bool:
        states = self.inbox_state.drain()
        for state in states:
            if (state.seq, state.stamp) == self._last_tick:
                # The robot asking again (start-up): one answer per robot tick.
                self.counters.add("repeated_states")
                continue
            self._last_tick = (state.seq, state.stamp)
            self._receive(state.stamp, self._await_datagrams(state.stamp))
            lost = self.core.check(state.stamp)
            if lost is not None:
                self._lost(lost)
            if self._last_out is not None:
                self._publish(self._last_out, state.stamp)
            else:  # nothing seen yet: still answer the tick, so nobody waits for us
                self.pub_target.put(m.HandTarget(
                    stamp=state.stamp, grasp_pose=IDENTITY_POSE, twist=np.zeros(6),
                    palm_pose=IDENTITY_POSE, tracking=False, object=self.object_name
                ).encode())
        return bool(states)

    def _await_datagrams(self, stamp: float) -> int | None:
        """Once simbot reports what its headset sent, wait until the datagrams sent before
        the state at `stamp` are all in (bounded: a lost one is not waited for twice), and
        say how many of the queued ones belong to that state (None: all there are)."""
        self._sent += self.inbox_sent.drain()
        if not self._sim_headset:
            if not self._sent:
                return None  # no simulated headset in this cell: take what is there
            self._sim_headset = True
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        while not any(s.stamp >= stamp for s in self._sent):
            if time.monotonic() > deadline:
                self.counters.add("sync_timeout.headset_sent")
                return None
            self.idle()
            self._sent += self.inbox_sent.drain()
        due = [s.count for s in self._sent if s.stamp <= stamp + 1e-9]
        if due:  # else a report was lost: the last count still stands
            self._sent_count = max(due)
        self._sent = [s for s in self._sent if s.stamp > stamp + 1e-9]
        expected = self._sent_count
        while self._take_in() + self.received_datagrams < expected:
            if time.monotonic() > deadline:
                self.counters.add("sync_timeout.headset_datagrams")
                self.received_datagrams = expected - len(self._queued)  # not twice
                break
            self.idle()
        return max(expected - self.received_datagrams, 0)

    def _take_in(self) -> int:
        """Move what the socket holds into the queue; the queue's length."""
        while True:
            try:
                self._queued.append(self.sock.recvfrom(65536))
            except BlockingIOError:
                return len(self._queued)

    def _lost(self, out: BridgeOutput) -> None:
        self._last_out = out
        self._event("tracking_lost", "warning", "no hand frames: holding the target")

    def _receive(self, now: float, count: int | None = None) -> bool:
        """Take in the datagrams waiting (the first `count` of them, if given)."""
        self._take_in()
        n = len(self._queued) if count is None else min(count, len(self._queued))
        queued, self._queued = self._queued[:n], self._queued[n:]
        self.received_datagrams += len(queued)
        for data, addr in queued:
            source = f"udp:{addr[0]}:{addr[1]}"
            if not self.flood.allow(source, now):
                self._capture(now, data)
                self._reject("flood", source, "more messages than a headset sends")
                continue
            try:
                peer, data = self._authenticate(data, addr, now)
            except PairingError as exc:
                # Not captured: not the headset's stream (a replay seals what it sends).
                self._reject(PAIRING_COUNTERS[exc.reason], source, str(exc))
                continue
            self._capture(now, data)  # what was sealed: a replay needs no key
            if peer is None:
                continue  # a pairing, answered
            if len(data) <= MAX_BYE_BYTES and is_bye(data):
                if self.pairing.release(peer):
                    self._headset_left(peer, now)
                continue
            try:
                frame = decode_hand(data)
            except HeadsetError as exc:
                self._reject("headset", peer, str(exc))
                continue
            if not self._admit(None, peer, now):
                continue
            self.counters.add("received.headset")
            self.headset_addr, self.anchor = addr, frame.anchor
            self._on_hand(hand_from_unity(frame), now)
        return bool(queued)

    def _capture(self, now: float, data: bytes) -> None:
        if self.capture is not None:
            self.capture.write(now, data)

    def _authenticate(self, data: bytes, addr: tuple, now: float) -> tuple[str | None, bytes]:
        """(the paired headset's name as a peer, the payload) of a sealed datagram; a
        pairing request is answered ((None, b"")); PairingError otherwise."""
        if data[:4] == PAIR_REQUEST_MAGIC:
            self._pair(data, addr, now)
            return None, b""
        client, payload = self.pairs.open(data)
        return f"udp:{client.name}", payload

    def _pair(self, data: bytes, addr: tuple, now: float) -> None:
        if data == self._last_pair[0]:  # our answer was lost: the same answer again
            self._send_udp(self._last_pair[1], addr, "pairing")
            return
        if self.code is None:
            raise PairingError("no_code", "a pairing request, but no pairing code is open "
                                          "(start the bridge with --pair to show one)")
        name, key, reply = self.code.accept(data, now)
        self.pairs.add(name, key)
        self._sealers.pop(f"udp:{name}", None)
        self._last_pair = (data, reply)
        self._send_udp(reply, addr, "pairing")
        # Pairing a headset is how a person hands the stream to it.
        self.pairing.release(self.pairing.peer or "")
        self.pairing.admit(f"udp:{name}")
        self.counters.add("paired")
        self._event("headset_paired", "info", f"paired headset {name!r} from {addr[0]}; "
                                              f"the code is used")

    def _reject(self, reason: str, peer: str, text: str) -> None:
        """Count a refused message by reason; log at most one per reason a second."""
        name = f"rejected.{reason}"
        self.counters.error(name, f"{peer}: {text}")
        now = time.monotonic()
        if now - self._logged_reject.get(reason, -float("inf")) >= REJECT_LOG_PERIOD_S:
            self._logged_reject[reason] = now
            self.log.warning("refused a message from %s (%s, %d so far): %s", peer, reason,
                             self.counters.get(name), text)

    def _admit(self, client, peer: str, now: float) -> bool:
        """Is `peer` the headset this bridge listens to? The first good one is paired."""
        before = self.pairing.peer
        if not self.pairing.admit(peer):
            self._reject("second_client", peer, f"{before} is the paired headset")
            if client is not None and client.can_preview:
                client.refuse(peer, encode_to_page(
                    "refused", reason=f"another headset ({before}) is connected"))
            return False
        if peer != before:
            self.paired_client = client
            self._event("headset_paired", "info", f"listening to {peer}")
            self._page_state = ""
        return True

    def _on_hand(self, hand: Hand, now: float) -> None:
        """A good hand of the paired headset (robot base frame): skeleton, core, tracking
        events."""
        if self.pub_skeleton.wanted:
            self._publish_skeleton(hand, now)
        if hand.hand != self.options.hand:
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

    # --- the page and the streamer apps --------------------------------------------------

    def _open_clients(self) -> list:
        o = self.options
        clients = []
        if o.web is not None:
            clients.append(WebClient(o.web, self.log))
        if o.hts_udp is not None or o.hts_tcp is not None:
            clients.append(HtsClient(o.hts_udp, o.hts_tcp, self.log, o.hts_from))
            if o.hts_udp is not None:
                self.log.warning("HTS over UDP cannot be authenticated (the app does not sign "
                                 "its frames): %s", f"only {o.hts_from} is heard" if
                                 o.hts_from else "pin the headset with --hts-from ADDRESS, "
                                 "or use USB (TCP)")
        for client in clients:
            self.log.info("%s client on %s", client.kind, client.address)
        return clients

    def _on_arrival(self, client, a: Arrival, now: float) -> None:
        if a.closed:
            if a.error:
                self._reject("second_client", a.peer, a.error)
            elif self.pairing.release(a.peer):
                self._headset_left(a.peer, now)
            return
        if not self.flood.allow(a.peer, now):
            self._reject("flood", a.peer, "more messages than a headset sends")
            return
        if a.error:
            self._reject(a.reason or client.kind, a.peer, a.error)
            return
        if not self._admit(client, a.peer, now):
            return
        msg = a.message
        if isinstance(msg, DrawnMessage):
            self.counters.add("page.drawn")
            return
        self.counters.add(f"received.{client.kind}")
        if isinstance(msg, HandsMessage):
            self._on_page_hands(client, msg, now)
        elif isinstance(msg, hts.HtsHand):
            self._on_hts_hand(client, msg, now)
        elif isinstance(msg, SessionMessage):
            self._event("headset_session", "info", f"{a.peer}: immersive session {msg.state}")
            if msg.state == "ended":
                self._headset_left(a.peer, now)
        elif isinstance(msg, CalibrateMessage):
            self._send_page(self.calibration.request(client.kind, msg.action, msg.method))

    def _headset_left(self, peer: str, now: float) -> None:
        """The paired headset closed its session or its socket: tracking is lost now,
        not after the silence timeout."""
        self.pairing.release(peer)
        if self.core.last is not None and self.core.last.tracking:
            lost = self.core.lose(now)
            self._lost(lost)
            self._publish(lost, clock.now())
        self._event("headset_left", "warning", f"{peer} left")

    def _on_page_hands(self, client, msg: HandsMessage, now: float) -> None:
        for hand in msg.hands:
            if hand.hand == self.options.hand and hand.tracked:
                self._send_page(self.calibration.on_fingertips(client.kind, now,
                                                               *hand.fingertips()))
        anchor = self.calibration.anchor(client.kind)
        if anchor is None:
            self.counters.add("uncalibrated.web")
            return
        for hand in msg.hands:
            self._on_client_hand(webxr.to_headset_hand(hand, msg.seq, msg.t), anchor, now)
        if not msg.hands and self.core.last is not None:
            # The page sees no hand at all: the holding hand is not tracked.
            self._on_hand(untracked(self.options.hand, msg.seq, msg.t), now)

    def _on_hts_hand(self, client, hand: hts.HtsHand, now: float) -> None:
        anchor = self.calibration.anchor(client.kind)
        t = now if hand.send_time_ns is None else hand.send_time_ns * 1e-9
        seen = hts.to_headset_hand(hand, self._client_seq, t)
        self._client_seq += 1
        tips = seen.fingertips() if hand.hand == self.options.hand else None
        if tips is not None:
            self.calibration.on_fingertips(client.kind, now, *tips)
        if anchor is None:
            self.counters.add("uncalibrated.hts")
            return
        self._on_client_hand(seen, anchor, now)

    def _on_client_hand(self, seen: HeadsetHand, anchor: np.ndarray, now: float) -> None:
        """A page's or HTS's hand: into a capture as our protocol's datagram (the holding
        hand's, calibrated), so that `handover replay` plays a real headset's session
        back like a simulated one; then, in the robot base frame, as any hand."""
        if self.capture is not None and seen.hand == self.options.hand:
            self.capture.write(now, encode_hand(seen.unity_frame(anchor)))
        self._on_hand(seen.relative_to(anchor), now)

    def _send_page(self, message: bytes | None) -> None:
        """To the paired page, if the paired headset is one."""
        client = self.paired_client
        if message is not None and client is not None and client.can_preview \
                and self.pairing.peer is not None:
            client.send(self.pairing.peer, message)

    def _publish_skeleton(self, hand: Hand, now: float) -> None:
        joints = np.where(hand.valid[:, None], hand.joints, IDENTITY_POSE)
        stamp = now if self.timing == "lockstep" else clock.now()
        self.pub_skeleton.put(m.HandSkeleton(
            stamp=stamp, joints=joints, valid=hand.valid.astype(float), radii=hand.radii,
            tracking=hand.tracked, hand=hand.hand).encode())

    def _publish(self, out: BridgeOutput, stamp: float) -> None:
        self._published_t = time.monotonic()
        self.pub_target.put(m.HandTarget(
            stamp=stamp, grasp_pose=matrix_to_pose(out.grasp), twist=out.grasp_twist,
            palm_pose=matrix_to_pose(out.palm), tracking=out.tracking,
            object=self.object_name, hand_joints=joint_rows(out),
            grasp_tilt=out.grasp_tilt).encode())

    def _select(self, name: str) -> None:
        try:
            self.core.set_object(lookup(name, self.catalog))
        except ConfigError as exc:
            self.counters.error("rejected.object", str(exc))
            self._event("object_refused", "warning", str(exc))
            return
        self.object_name = name
        self._event("object", "info", f"the person holds {name}")

    def _send_preview(self, p: m.GraspPreview) -> None:
        self.last_preview = p
        if self.paired_client is not None:
            self._send_page_preview(p)
            return
        if self.headset_addr is None or self.anchor is None:
            return
        self.preview_seq += 1
        frame = PreviewFrame(
            seq=self.preview_seq, t=p.stamp,
            grasp_pose=robot_to_headset(self.anchor, pose_to_matrix(p.grasp_pose)),
            heading_pose=robot_to_headset(self.anchor, pose_to_matrix(p.heading_pose)),
            alpha=p.alpha, tracking=p.tracking)
        data = encode_preview(frame)
        sealer = self._preview_sealer()
        self._send_udp(data if sealer is None else sealer.seal(data), self.headset_addr,
                       "preview")

    def _send_udp(self, data: bytes, addr: tuple, what: str) -> None:
        """A datagram to the headset. The network may be down (a cut link, Wi-Fi gone:
        ENETUNREACH, EHOSTUNREACH, a full buffer): counted by what was not sent, logged at
        most once a second, never the bridge's end; the headset sees the next one."""
        try:
            self.sock.sendto(data, addr)
        except OSError as exc:
            name = f"send_failed.{what}"
            self.counters.add(name)
            now = time.monotonic()
            if now - self._logged_reject.get(name, -float("inf")) >= REJECT_LOG_PERIOD_S:
                self._logged_reject[name] = now
                self.log.warning("could not send a %s to %s:%d (%s; %d so far)", what,
                                 addr[0], addr[1], exc.strerror or exc,
                                 self.counters.get(name))

    def _preview_sealer(self) -> Sealer | None:
        """Previews to a keyed headset are sealed with its key, so it can tell ours."""
        peer = self.pairing.peer
        if peer is None or not peer.startswith("udp:"):
            return None
        if peer not in self._sealers:
            name = peer[4:]
            key = next((c.key for c in self.pairs.clients.values() if c.name == name), None)
            if key is None:
                return None
            self._sealers[peer] = Sealer(key, magic=PREVIEW_MAGIC)
        return self._sealers[peer]

    def _send_page_preview(self, p: m.GraspPreview) -> None:
        """The preview in the page's space, at most PAGE_PREVIEW_HZ (the page draws at
        the headset's rate and keeps the last one)."""
        anchor = self.calibration.anchor(self.paired_client.kind)
        now = time.monotonic()
        if anchor is None or now - self._page_preview_t < 1.0 / PAGE_PREVIEW_HZ:
            return
        self._page_preview_t = now
        state = self._handover_state()
        self._page_state = state
        self.preview_seq += 1
        self._send_page(encode_to_page(
            "preview", seq=self.preview_seq, t=p.stamp, alpha=float(p.alpha),
            tracking=bool(p.tracking), state=state, text=STATE_TEXT[state],
            grasp_pose=matrix_to_pose7(robot_axes_to_webxr(anchor @ pose_to_matrix(
                p.grasp_pose))),
            heading_pose=matrix_to_pose7(robot_axes_to_webxr(anchor @ pose_to_matrix(
                p.heading_pose)))))

    def _handover_state(self) -> str:
        kind = self.paired_client.kind if self.paired_client is not None else "web"
        tracking = None if self.core.last is None else self.core.last.tracking
        return handover_state(self.calibration.anchor(kind) is not None,
                              self.calibration.calibrating, tracking,
                              self.last_preview is not None, self.gripper_phase,
                              self.gripper_request)

    def _update_page(self) -> None:
        """Tell the page when the state changes without a preview to carry it (lost
        tracking, calibration, no robot yet)."""
        if self.paired_client is None or not self.paired_client.can_preview:
            return
        state = self._handover_state()
        if state != self._page_state:
            self._page_state = state
            self._send_page(encode_to_page("status", state=state, text=STATE_TEXT[state],
                                           keep_preview=state in ("grasping", "done",
                                                                  "bring closer")))

    def _event(self, code: str, severity: str, detail: str) -> None:
        self.events.emit(clock.now(), code, severity, detail)

    def stats(self) -> dict:
        return {"counters": self.counters.snapshot()}

    def close(self) -> None:
        for inbox in (self.inbox_preview, self.inbox_object, self.inbox_state,
                      self.inbox_module, self.inbox_arm):
            if inbox is not None:
                inbox.close()
        for client in self.clients:
            client.close()
        self.health.close()
        self.sock.close()
        if self.capture is not None:
            self.capture.close()
            self.log.info("captured %d headset datagrams to %s", self.capture.count,
                          self.capture.path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--object", default="cardboard_box", help="catalog name of the object")
    p.add_argument("--udp", default="127.0.0.1:5005",
                   help="host:port for headset frames of our own protocol (always on)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--stats-json", help="write the counters here on exit")
    p.add_argument("--capture", metavar="FILE",
                   help="write the raw headset stream here (replay: handover replay FILE)")
    p.add_argument("--client", choices=("udp", "web", "hts"), default="udp",
                   help="the headset client besides our UDP protocol: web (the WebXR page "
                        "served on --web) or hts (Hand Tracking Streamer on --hts-udp and "
                        "--hts-tcp); realtime only (see docs/headset.md)")
    p.add_argument("--web", metavar="HOST:PORT",
                   help="serve the headset page here (with --client web the default is "
                        f"{DEFAULT_WEB}: USB with adb reverse; may go with --client hts)")
    p.add_argument("--tls", choices=("auto", "on", "off"), default="auto",
                   help="the page over HTTPS (auto: unless HOST is a loopback address)")
    p.add_argument("--cert", metavar="PEM", help="the page's certificate (chain), e.g. "
                   "issued by the lab CA; with --key. Default: a self-signed one made once")
    p.add_argument("--key", metavar="PEM", help="the private key of --cert")
    p.add_argument("--hts-udp", default="0.0.0.0:9000", metavar="HOST:PORT",
                   help="HTS datagrams (Wi-Fi; the app's default port); 'off' to not listen")
    p.add_argument("--hts-tcp", default="127.0.0.1:8000", metavar="HOST:PORT",
                   help="HTS over TCP (USB: adb reverse tcp:8000 tcp:8000); 'off' to not "
                        "listen")
    p.add_argument("--hand", choices=("right", "left"), default="right",
                   help="the hand that holds the object (both are drawn)")
    add_robot_argument(p)
    p.add_argument("--calibration", metavar="FILE",
                   help="the calibration store (default: "
                        "$XDG_CONFIG_HOME/vmc-handover/calibration.json)")
    p.add_argument("--pairing", metavar="FILE",
                   help="the pairing store: paired headsets' keys and the page's token "
                        "(default: $XDG_CONFIG_HOME/vmc-handover/pairing.json)")
    p.add_argument("--pair", action="store_true",
                   help="show a one-time pairing code for a headset of our UDP protocol "
                        "(shown anyway while none is paired)")
    p.add_argument("--hts-from", metavar="ADDRESS",
                   help="take HTS datagrams from this address only (HTS cannot sign them)")
    p.add_argument("--calibrate", choices=("touch",),
                   help="start a calibration at once (for HTS, which has no screen: the "
                        "steps are logged)")
    return p


DEFAULT_WEB = "127.0.0.1:8080"


def _address(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT") from None
    if not 0 <= number <= 65535:
        raise ConfigError(f"{what} {text!r}: port out of range")
    return host or "127.0.0.1", number


def client_options(args: argparse.Namespace, log: logging.Logger) -> ClientOptions:
    """The clients' options from the command line; ConfigError names a bad one. `--web`
    serves the page beside `--client hts`, so one bridge can take either app."""
    web = bool(args.web) or args.client == "web"
    if (web or args.client == "hts") and args.timing == "lockstep":
        raise ConfigError(f"--client {'web' if web else 'hts'}: a real headset runs on the "
                          "wall clock (--timing realtime)")
    robot_model(args.robot)
    options = ClientOptions(hand=args.hand, robot=args.robot, calibrate=args.calibrate,
                            calibration_file=Path(args.calibration) if args.calibration
                            else None, pair=args.pair, hts_from=args.hts_from,
                            pairing_file=Path(args.pairing) if args.pairing else None)
    if web:
        options = replace(options, web=_web_config(args, log))
    if args.client == "hts":
        udp = None if args.hts_udp == "off" else _address(args.hts_udp, "--hts-udp")
        tcp = None if args.hts_tcp == "off" else _address(args.hts_tcp, "--hts-tcp")
        if udp is None and tcp is None:
            raise ConfigError("--client hts with --hts-udp off and --hts-tcp off: "
                              "nothing to listen on")
        options = replace(options, hts_udp=udp, hts_tcp=tcp)
    return options


def _web_config(args: argparse.Namespace, log: logging.Logger) -> WebConfig:
    host, port = _address(args.web or DEFAULT_WEB, "--web")
    tls = args.tls == "on" or (args.tls == "auto" and not is_loopback(host))
    if bool(args.cert) != bool(args.key):
        raise ConfigError("--cert and --key go together")
    if not tls:
        return WebConfig(host, port)
    if args.cert:
        for name in (args.cert, args.key):
            if not Path(name).is_file():
                raise ConfigError(f"no such certificate file: {name}")
        return WebConfig(host, port, Path(args.cert), Path(args.key))
    cert, key = ensure_certificate(default_tls_dir(), host, log)
    return WebConfig(host, port, cert, key)


def default_pairing_file() -> Path:
    return default_store_dir() / "pairing.json"


def default_tls_dir() -> Path:
    return default_calibration_file().parent / "tls"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    try:
        lookup(args.object)
        udp = _address(args.udp, "--udp")
        options = client_options(args, log)
        PairingStore(options.pairing_file or default_pairing_file())  # readable?
    except (ConfigError, ValueError) as exc:  # PairingError is a ValueError
        raise SystemExit(f"{SERVICE}: {exc}") from None
    bus = bus_from_args(args)
    return run_service(
        SERVICE, bus,
        lambda session: BridgeService(session, bus.topics, args.object, udp, args.timing, log,
                                      args.capture, options),
        log, args.stats_json, f"udp {udp[0]}:{udp[1]}, object {args.object}")


if __name__ == "__main__":
    raise SystemExit(main())

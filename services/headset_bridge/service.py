"""The headset bridge service: the headset protocol endpoint (UDP) and the hand target.

Hand frames arrive as UDP datagrams (docs/headset-protocol.md). Each is validated; a bad
one is dropped, counted as `rejected.headset` with its reason in the health report and
the log, and the stream goes on. Good frames go through the bridge core (calibration,
filters, catalog target, tracking state) and out as a HandTarget on Zenoh, with the
calibrated 26-joint skeleton as a HandSkeleton. The
controller's grasp preview goes back to the headset that sent the last good frame, in the
headset's own frame. The held object is named on the command line and can be changed at
run time by an ObjectSelection message. With --capture FILE it also writes every datagram
as it arrived to a capture file (shared/capture.py), which `handover replay` plays back.

In realtime the targets carry wall-clock stamps. In lockstep (simulation) the bridge
follows the simulator's clock: at each joint state it takes in every datagram already
sent (simbot sends a tick's frames before it publishes the tick's state, and loopback
UDP delivers at once), then answers with a target stamped with that state's time, so
that the controller and the gripper module, synchronised on it, see the same target at
the same tick in every run.
"""

from __future__ import annotations

import argparse
import logging
import socket
import threading
import time

import numpy as np

from services.headset_bridge.core import BridgeCore, BridgeOutput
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
    encode_preview,
    relative_to_anchor,
    robot_to_headset,
)
from shared.params import ConfigError
from shared.topics import Topics

SERVICE = "headset_bridge"
LOCKSTEP_WAIT_S = 0.5  # longest wait for simbot's headset report or its datagrams
_IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


class BridgeService:
    def __init__(self, session, topics: Topics, object_name: str, udp: tuple[str, int],
                 timing: str = "realtime", logger: logging.Logger | None = None,
                 capture: str | None = None) -> None:
        self.timing = timing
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
        self.sock.bind(udp)
        self.sock.setblocking(False)
        self.headset_addr: tuple[str, int] | None = None
        self.anchor: np.ndarray | None = None
        self.preview_seq = 0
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
        self._last_tick: tuple[int, float] | None = None  # lockstep: (seq, stamp) answered
        self.health = Health(session, topics, SERVICE, self.counters)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            busy = self._tick_lockstep() if self.timing == "lockstep" else self._tick_realtime()
            for sel in self.inbox_object.drain():
                self._select(sel.object)
            for preview in self.inbox_preview.drain():
                self._send_preview(preview)
            self.health.maybe_publish(time.time())
            if not busy:
                self.idle()
        self.health.publish(time.time())

    def _tick_realtime(self) -> bool:
        busy = self._receive(time.monotonic())
        lost = self.core.check(time.monotonic())
        if lost is not None:
            self._lost(lost)
        if (busy or lost is not None) and self._last_out is not None:
            self._publish(self._last_out, time.time())
        return busy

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
                    stamp=state.stamp, grasp_pose=_IDENTITY_POSE, twist=np.zeros(6),
                    palm_pose=_IDENTITY_POSE, tracking=False, object=self.object_name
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
            if self.capture is not None:
                self.capture.write(now, data)
            try:
                frame = decode_hand(data)
            except HeadsetError as exc:
                self.counters.error("rejected.headset", f"{addr[0]}:{addr[1]}: {exc}")
                if self.counters.get("rejected.headset") % 100 == 1:
                    self.log.warning("rejected headset datagram from %s: %s", addr, exc)
                continue
            self.counters.add("received.headset")
            self.headset_addr, self.anchor = addr, frame.anchor
            if self.pub_skeleton.wanted:
                self._publish_skeleton(frame, now)
            was_tracking = self.core.last is not None and self.core.last.tracking
            out = self.core.on_frame(frame, now)
            if out is not None:
                if out.tracking and not was_tracking:
                    self._event("tracking", "info",
                                f"tracking the hand holding {self.object_name}")
                self._last_out = out
        return bool(queued)

    def _publish_skeleton(self, frame, now: float) -> None:
        joints = np.array([matrix_to_pose(relative_to_anchor(frame.anchor, j))
                           if ok else _IDENTITY_POSE for j, ok in zip(frame.joints,
                                                                      frame.valid)])
        stamp = now if self.timing == "lockstep" else time.time()
        self.pub_skeleton.put(m.HandSkeleton(
            stamp=stamp, joints=joints, valid=frame.valid.astype(float), radii=frame.radii,
            tracking=frame.tracked, hand=frame.hand).encode())

    def _publish(self, out: BridgeOutput, stamp: float) -> None:
        self.pub_target.put(m.HandTarget(
            stamp=stamp, grasp_pose=matrix_to_pose(out.grasp), twist=out.grasp_twist,
            palm_pose=matrix_to_pose(out.palm), tracking=out.tracking,
            object=self.object_name).encode())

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
        if self.headset_addr is None or self.anchor is None:
            return
        self.preview_seq += 1
        frame = PreviewFrame(
            seq=self.preview_seq, t=p.stamp,
            grasp_pose=robot_to_headset(self.anchor, pose_to_matrix(p.grasp_pose)),
            heading_pose=robot_to_headset(self.anchor, pose_to_matrix(p.heading_pose)),
            alpha=p.alpha, tracking=p.tracking)
        self.sock.sendto(encode_preview(frame), self.headset_addr)

    def _event(self, code: str, severity: str, detail: str) -> None:
        self.events.emit(time.time(), code, severity, detail)

    def stats(self) -> dict:
        return {"counters": self.counters.snapshot()}

    def close(self) -> None:
        for inbox in (self.inbox_preview, self.inbox_object, self.inbox_state):
            if inbox is not None:
                inbox.close()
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
    p.add_argument("--udp", default="127.0.0.1:5005", help="host:port for headset frames")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--stats-json", help="write the counters here on exit")
    p.add_argument("--capture", metavar="FILE",
                   help="write the raw headset stream here (replay: handover replay FILE)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    host, _, port = args.udp.rpartition(":")
    try:
        lookup(args.object)
        udp = (host or "127.0.0.1", int(port))
    except (ConfigError, ValueError) as exc:
        raise SystemExit(f"{SERVICE}: {exc}") from None
    bus = bus_from_args(args)
    return run_service(
        SERVICE, bus,
        lambda session: BridgeService(session, bus.topics, args.object, udp, args.timing, log,
                                      args.capture),
        log, args.stats_json, f"udp {udp[0]}:{udp[1]}, object {args.object}")


if __name__ == "__main__":
    raise SystemExit(main())

"""The headset bridge service: the headset protocol endpoint (UDP) and the hand target.

Hand frames arrive as UDP datagrams (docs/headset-protocol.md). Each is validated; a bad
one is dropped, counted as `rejected.headset` with its reason in the health report and
the log, and the stream goes on. Good frames go through the bridge core (calibration,
filters, catalog target, tracking state) and out as a HandTarget on Zenoh. The
controller's grasp preview goes back to the headset that sent the last good frame, in the
headset's own frame. The held object is named on the command line and can be changed at
run time by an ObjectSelection message.

This first version runs in realtime (wall-clock stamps); lockstep over the simulated
headset is the next step.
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
    Health,
    Idle,
    Inbox,
    add_bus_arguments,
    bus_from_args,
    run_service,
    setup_logging,
)
from shared.catalog import load_catalog, lookup
from shared.geometry import matrix_to_pose, pose_to_matrix
from shared.headset import (
    HeadsetError,
    PreviewFrame,
    decode_hand,
    encode_preview,
    robot_to_headset,
)
from shared.params import ConfigError
from shared.topics import Topics

SERVICE = "headset_bridge"


class BridgeService:
    def __init__(self, session, topics: Topics, object_name: str, udp: tuple[str, int],
                 logger: logging.Logger | None = None) -> None:
        self.log = logger or logging.getLogger(SERVICE)
        self.catalog = load_catalog()
        self.core = BridgeCore(lookup(object_name, self.catalog))
        self.object_name = object_name
        self.counters = Counters()
        self.idle = Idle("sleep", 0.0005)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(udp)
        self.sock.setblocking(False)
        self.udp_port = self.sock.getsockname()[1]
        self.headset_addr: tuple[str, int] | None = None
        self.anchor: np.ndarray | None = None
        self.preview_seq = 0
        self.pub_target = session.declare_publisher(topics.hand_target)
        self.pub_event = session.declare_publisher(topics.events(SERVICE))
        self.inbox_preview = Inbox(session, topics.grasp_preview, m.GraspPreview,
                                   self.counters, self.log)
        self.inbox_object = Inbox(session, topics.object_selection, m.ObjectSelection,
                                  self.counters, self.log)
        self.health = Health(session, topics, SERVICE, self.counters)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            busy = self._receive()
            lost = self.core.check(time.monotonic())
            if lost is not None:
                self._publish(lost)
                self._event("tracking_lost", "warning", "no hand frames: holding the target")
            for sel in self.inbox_object.drain():
                self._select(sel.object)
            for preview in self.inbox_preview.drain():
                self._send_preview(preview)
            self.health.maybe_publish(time.time())
            if not busy:
                self.idle()
        self.health.publish(time.time())

    def _receive(self) -> bool:
        got = False
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return got
            got = True
            try:
                frame = decode_hand(data)
            except HeadsetError as exc:
                self.counters.error("rejected.headset", f"{addr[0]}:{addr[1]}: {exc}")
                if self.counters.get("rejected.headset") % 100 == 1:
                    self.log.warning("rejected headset datagram from %s: %s", addr, exc)
                continue
            self.counters.add("received.headset")
            self.headset_addr, self.anchor = addr, frame.anchor
            was_tracking = self.core.last is not None and self.core.last.tracking
            out = self.core.on_frame(frame, time.monotonic())
            if out is not None:
                if out.tracking and not was_tracking:
                    self._event("tracking", "info", f"tracking the hand holding {self.object_name}")
                self._publish(out)

    def _publish(self, out: BridgeOutput) -> None:
        self.pub_target.put(m.HandTarget(
            stamp=time.time(), grasp_pose=matrix_to_pose(out.grasp), twist=out.grasp_twist,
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
        self.log.log(logging.WARNING if severity != "info" else logging.INFO, "%s: %s",
                     code, detail)
        self.pub_event.put(m.Event(stamp=time.time(), source=SERVICE, code=code,
                                   severity=severity, detail=detail[:512]).encode())

    def stats(self) -> dict:
        return {"counters": self.counters.snapshot()}

    def close(self) -> None:
        self.inbox_preview.close()
        self.inbox_object.close()
        self.health.close()
        self.sock.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--object", default="cardboard_box", help="catalog name of the object")
    p.add_argument("--udp", default="127.0.0.1:5005", help="host:port for headset frames")
    p.add_argument("--stats-json", help="write the counters here on exit")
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
        SERVICE, bus, lambda session: BridgeService(session, bus.topics, args.object, udp, log),
        log, args.stats_json, f"udp {udp[0]}:{udp[1]}, object {args.object}")


if __name__ == "__main__":
    raise SystemExit(main())

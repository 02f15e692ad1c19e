"""The latency each headset path adds, from the headset's send to the robot's side of the
bridge (its HandSkeleton on Zenoh, published as a frame is taken in), on this machine.

One bridge process serves every client; a hand moves between two places and each move
is timed until the bridge publishes it:
- udp: our protocol, sendto -> skeleton;
- hts-udp, hts-tcp: Hand Tracking Streamer's lines over UDP and over TCP;
- page: the emulated Quest 3's hand moved (iwer in headless Chromium) -> the page's next
  XR frame -> WebSocket -> skeleton. This includes waiting for the page's next frame
  (up to one frame period) and the emulator itself; a real Quest adds its own tracking
  delay (38-45 ms, DESIGN.md) on every path alike.

The bridge and its flags: configs/cells/bench-headset.toml.

Usage: .venv/bin/python -m scripts.bench_headset [--moves N] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import socket
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from handover.cell import Launch, load_cell, plan
from handover.procs import ServiceGroup, free_port, free_udp_port
from services.headset_bridge import hts
from services.headset_bridge.webxr import PageHand, page_hand_to_frame
from shared import headset as hs
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose
from shared.pairing import PairingStore, Sealer, preshared_pair

ANCHOR = make_pose(np.array([1.0, 0.1, 0.75]), axis_angle_to_matrix([0, 0, 1], np.pi))
STEP = np.array([0.0, 0.0, -0.05])  # WebXR: 5 cm further ahead


class SkeletonClock:
    """When the bridge published a right-hand palm near a given robot-frame point."""

    def __init__(self, session, topics) -> None:
        self.lock = threading.Lock()
        self.arrivals: list[tuple[float, np.ndarray]] = []
        self.sub = session.declare_subscriber(topics.hand_skeleton, self._on)

    def _on(self, sample) -> None:
        s = m.HandSkeleton.decode(sample.payload.to_bytes())
        if s.hand == "right":
            with self.lock:
                self.arrivals.append((time.perf_counter(), s.joints[hs.PALM, :3].copy()))

    def wait(self, since: float, near: np.ndarray, timeout_s: float = 1.0) -> float | None:
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            with self.lock:
                for t, palm in self.arrivals:
                    if t >= since and np.linalg.norm(palm - near) < 0.01:
                        return t - since
            time.sleep(0.0002)
        return None


def store(path: Path) -> None:
    entry = {"anchor": [float(x) for x in matrix_to_pose(ANCHOR)], "residuals_m": [0.0] * 3,
             "rms_m": 0.0, "max_m": 0.0, "method": "touch_points",
             "created": "2026-12-17T10:00:00+00:00"}
    path.write_text(json.dumps({"version": 1, "about": "bench", "calibrations": {
        "panda/webxr": entry, "panda/hts": entry}}))


def shifted(joints: np.ndarray, k: int) -> np.ndarray:
    """(25, 4, 4) WebXR joints moved by k steps."""
    out = joints.copy()
    out[:, :3, 3] += k * STEP
    return out


def frame_of(joints_webxr: np.ndarray) -> hs.HandFrame:
    hand = PageHand("right", True, joints_webxr.transpose(0, 2, 1).reshape(25, 16),
                    np.full(25, 0.01), np.ones(25, bool))
    return page_hand_to_frame(hand, 0, time.monotonic(), ANCHOR)


def expected_palm(frame: hs.HandFrame) -> np.ndarray:
    return hs.relative_to_anchor(frame.anchor, frame.joints[hs.PALM])[:3, 3]


def time_moves(moves: int, send, clock: SkeletonClock, joints: np.ndarray) -> list[float]:
    out = []
    for k in range(moves):
        frame = frame_of(shifted(joints, k % 2))
        target = expected_palm(frame)
        start = time.perf_counter()
        send(frame)
        dt = clock.wait(start, target)
        if dt is not None:
            out.append(dt * 1000)
        time.sleep(0.03)
    return out


def summary(ms: list[float], moves: int) -> dict:
    a = np.array(ms) if ms else np.array([np.nan])
    return {"moves": moves, "timed": len(ms), "p50_ms": round(float(np.median(a)), 2),
            "p95_ms": round(float(np.percentile(a, 95)), 2),
            "max_ms": round(float(a.max()), 2)}


def bridge_plan(endpoint: str, prefix: str, udp: int, web: int, hts_udp: int, hts_tcp: int,
                tmp: Path) -> tuple[Launch, ...]:
    """The bridge with every client on loopback (configs/cells/bench-headset.toml),
    connecting to this script's router at `endpoint`; its stores under `tmp`."""
    return plan(load_cell("bench-headset"), {
        "prefix": prefix, "endpoint": endpoint, "udp": udp, "web": web, "hts_udp": hts_udp,
        "hts_tcp": hts_tcp, "calibration": tmp / "calibration.json",
        "pairing": tmp / "pairing.json"})


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--moves", type=int, default=100)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    from playwright.sync_api import sync_playwright

    from tests.headset_page import CHROMIUM_FLAGS, EmulatedQuest, chromium

    tmp = Path(tempfile.mkdtemp(prefix="bench-headset-"))
    store(tmp / "calibration.json")
    sealer = Sealer(preshared_pair(tmp / "pairing.json", tmp / "headset.key", "bench"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/bench/{uuid.uuid4().hex[:10]}")
    udp, hts_udp, hts_tcp, web = free_udp_port(), free_udp_port(), free_port(), free_port()
    results = {}
    with sync_playwright() as pw, open_session(bus) as session, ServiceGroup() as group:
        clock = SkeletonClock(session, bus.topics)
        group.start_all(bridge_plan(endpoint, bus.prefix, udp, web, hts_udp, hts_tcp, tmp),
                        tmp)
        time.sleep(3.0)
        browser = pw.chromium.launch(executable_path=chromium(), args=CHROMIUM_FLAGS)
        quest = EmulatedQuest(browser, f"http://127.0.0.1:{web}/",
                              PairingStore(tmp / "pairing.json").page_token)
        quest.start()
        origin = np.array([0.0, 1.2, -0.4])
        quest.set_hand(origin)
        quest.settle(0.5)
        joints = quest.joints()
        page_times = []
        for k in range(args.moves):
            target = expected_palm(frame_of(shifted(joints, (k + 1) % 2)))
            start = time.perf_counter()
            quest.set_hand(origin + ((k + 1) % 2) * STEP)
            dt = clock.wait(start, target)
            if dt is not None:
                page_times.append(dt * 1000)
            quest.settle(0.03)
        results["page"] = summary(page_times, args.moves)
        quest.end()
        time.sleep(0.5)  # the page leaves

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        results["udp"] = summary(time_moves(
            args.moves, lambda f: sock.sendto(sealer.seal(hs.encode_hand(f)),
                                              ("127.0.0.1", udp)),
            clock, joints), args.moves)
        sock.sendto(sealer.seal(hs.encode_bye()), ("127.0.0.1", udp))  # it leaves
        time.sleep(0.5)
        tcp = socket.create_connection(("127.0.0.1", hts_tcp))
        tcp.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        results["hts-tcp"] = summary(time_moves(
            args.moves, lambda f: tcp.sendall(hts.encode_hts("right", f.joints[hs.WRIST],
                                                             f.joints[:, :3]) + b"\n"),
            clock, joints), args.moves)
        tcp.close()  # it leaves; HTS over UDP cannot say so: it comes last
        time.sleep(0.5)
        results["hts-udp"] = summary(time_moves(
            args.moves, lambda f: sock.sendto(hts.encode_hts("right", f.joints[hs.WRIST],
                                                             f.joints[:, :3]),
                                              ("127.0.0.1", hts_udp)),
            clock, joints), args.moves)
        browser.close()
    results["machine"] = f"{platform.processor() or platform.machine()}, " \
                         f"{len(__import__('os').sched_getaffinity(0))} cores"
    if args.json:
        print(json.dumps(results))
    else:
        for path, r in results.items():
            print(f"{path:8s} {r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

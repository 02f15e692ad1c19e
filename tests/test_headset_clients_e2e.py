"""Every headset client against one bridge process: the page (in headless Chromium with
iwer), Hand Tracking Streamer's lines (UDP and TCP) and our UDP protocol.

The same hand pose through the three gives the same robot-frame palm; bad input on every
path is refused and counted while the paired headset keeps streaming.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
import uuid

import msgpack
import numpy as np
import pytest

from handover.procs import ServiceGroup, free_port, free_udp_port, wait_until
from services.headset_bridge import hts
from services.headset_bridge.webxr import (
    PageHand,
    encode_page_hands,
    openxr_skeleton,
    page_hand_to_frame,
)
from shared import headset as hs
from shared.bus import BusConfig, open_session
from shared.geometry import (
    axis_angle_to_matrix,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    rotation_angle,
)
from shared.pairing import PairingStore, Sealer, preshared_pair
from tests.test_headset_page_e2e import (
    TRUE_ANCHOR,
    Recorder,
    browser,  # noqa: F401  (the fixture)
    wait_for_page,
)

pytestmark = pytest.mark.e2e
# The good page streams at least this many frames a second through the bad input (32 on
# the 2-core VM, the emulated Quest rendering in software; its 72 Hz on a real one).
FRAMES_PER_S = 15
FOLLOWED = "right"  # the hand the bridge follows (its --hand)


def write_store(path, keys=("panda/webxr", "panda/hts")) -> None:
    """A calibration store holding TRUE_ANCHOR for each client, as a calibration leaves."""
    entry = {"anchor": [float(x) for x in matrix_to_pose(TRUE_ANCHOR)], "residuals_m": [0.0] * 3,
             "rms_m": 0.0, "max_m": 0.0, "method": "touch_points",
             "created": "2026-12-17T10:00:00+00:00"}
    path.write_text(json.dumps({"version": 1, "about": "test",
                                "calibrations": {k: entry for k in keys}}))


def start_bridge(group, bus, endpoint, tmp_path, web_port, udp_port, hts_udp, hts_tcp):
    """The bridge with every client; two headsets of our UDP protocol paired beforehand
    (their sealers: the first, the second)."""
    calibration = tmp_path / "calibration.json"
    write_store(calibration)
    store = tmp_path / "pairing.json"
    sealers = [Sealer(preshared_pair(store, tmp_path / f"{name}.key", name))
               for name in ("test-headset", "second-headset")]
    group.start("bridge", "services.headset_bridge.service",
                ["--mode", "client", "--connect", endpoint, "--prefix", bus.prefix,
                 "--udp", f"127.0.0.1:{udp_port}", "--object", "cardboard_box",
                 "--web", f"127.0.0.1:{web_port}", "--calibration", str(calibration),
                 "--client", "hts", "--hts-udp", f"127.0.0.1:{hts_udp}",
                 "--hts-tcp", f"127.0.0.1:{hts_tcp}", "--pairing", str(store)], tmp_path)
    return f"http://127.0.0.1:{web_port}/", sealers, PairingStore(store).page_token


def new_bus():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    return endpoint, BusConfig(mode="router", listen=(endpoint,),
                               prefix=f"handover/test/{uuid.uuid4().hex[:10]}")


def palm_of(skeleton) -> np.ndarray:
    return pose_to_matrix(skeleton.joints[hs.PALM])


def settled_palm(seen: Recorder, after: float) -> np.ndarray:
    """The right hand's last skeleton palm received after `after` (time.time())."""
    assert wait_until(lambda: any(s.hand == "right" and s.stamp > after
                                for s in list(seen.skeletons)), 3.0), "no skeleton"
    return palm_of(seen.last("skeletons", "right"))


def hts_packet(joints_unity: np.ndarray) -> bytes:
    """The HTS app's packet for a hand whose 26 joints are these Unity poses."""
    return hts.encode_hts("right", joints_unity[hs.WRIST], joints_unity[:, :3])


def test_the_same_hand_through_the_page_hts_and_udp_gives_the_same_palm(tmp_path, browser):  # noqa: F811
    endpoint, bus = new_bus()
    udp_port, hts_udp = free_udp_port(), free_udp_port()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with open_session(bus) as session, ServiceGroup() as group:
        seen = Recorder(session, bus.topics)
        url, (sealer, _), token = start_bridge(group, bus, endpoint, tmp_path, free_port(),
                                               udp_port, hts_udp, free_port())
        quest = wait_for_page(browser, url, group, token)
        quest.start()
        # A turned hand, so that the axes are tested too.
        turn = matrix_to_quat(axis_angle_to_matrix([0.3, 1.0, 0.2], 0.7))
        quest.set_hand([0.05, 1.15, -0.45], turn)
        quest.settle(0.4)
        through_page = settled_palm(seen, time.time() - 0.1)
        joints = quest.joints()
        quest.end()
        assert wait_until(lambda: "headset_left" in seen.codes(), 3.0)

        # The same joints as a Unity app would send them in our protocol (the palm as the
        # runtime gives it), then as HTS's lines.
        page_hand = PageHand("right", True, joints.transpose(0, 2, 1).reshape(25, 16),
                             np.full(25, 0.01), np.ones(25, bool))
        frame = page_hand_to_frame(page_hand, 0, 0.0, TRUE_ANCHOR)
        start = time.time()
        for k in range(30):
            sender.sendto(sealer.seal(hs.encode_hand(hs.HandFrame(
                seq=k, t=k / 72, hand="right", tracked=True, anchor=frame.anchor,
                joints=frame.joints, radii=frame.radii, valid=frame.valid))),
                ("127.0.0.1", udp_port))
            time.sleep(1 / 72)
        through_udp = settled_palm(seen, start)
        sender.sendto(sealer.seal(hs.encode_bye()), ("127.0.0.1", udp_port))  # it leaves
        start = time.time()
        for _ in range(30):
            sender.sendto(hts_packet(frame.joints), ("127.0.0.1", hts_udp))
            time.sleep(1 / 72)
        through_hts = settled_palm(seen, start)
        group.check_alive()
        seen.close()
    truth = np.linalg.inv(TRUE_ANCHOR) @ openxr_skeleton(page_hand.poses)[0]

    def gap(a, b):
        return (np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1000,
                np.degrees(rotation_angle(a[:3, :3].T @ b[:3, :3])))

    page_mm, page_deg = gap(through_page, truth)
    udp_mm, udp_deg = gap(through_udp, through_page)
    hts_mm, hts_deg = gap(through_hts, through_page)
    print(f"palm vs page: udp {udp_mm:.2f} mm {udp_deg:.2f} deg, hts {hts_mm:.2f} mm "
          f"{hts_deg:.2f} deg")
    assert page_mm < 0.5 and page_deg < 0.1
    assert udp_mm < 0.5 and udp_deg < 0.1  # float32 on the wire
    assert hts_mm < 2.0 and hts_deg < 2.0  # the palm rebuilt from landmarks


class RawPage:
    """A WebSocket client that is not the page: sends whatever it is told."""

    def __init__(self, url: str, token: str) -> None:
        self.url = url.replace("http", "ws") + f"ws?token={token}"
        self.closed_code = None

    def send_all(self, messages: list) -> None:
        # On its own thread: playwright's sync API holds an event loop on this one.
        worker = threading.Thread(target=lambda: asyncio.run(self._send(messages)))
        worker.start()
        worker.join(30.0)

    async def _send(self, messages) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as client:
            try:
                ws = await client.ws_connect(self.url, max_msg_size=0)
            except aiohttp.WSServerHandshakeError as exc:
                self.closed_code = exc.status  # refused before the WebSocket opened
                return
            async with ws:
                for msg in messages:
                    if isinstance(msg, str):
                        await ws.send_str(msg)
                    else:
                        await ws.send_bytes(msg)
                await asyncio.sleep(0.3)
                self.closed_code = ws.close_code


def test_bad_input_on_every_client_path_is_refused_and_the_good_headset_keeps_streaming(
        tmp_path, browser):  # noqa: F811
    endpoint, bus = new_bus()
    udp_port, hts_udp, hts_tcp = free_udp_port(), free_udp_port(), free_port()
    with open_session(bus) as session, ServiceGroup() as group:
        seen = Recorder(session, bus.topics)
        url, (sealer, second_headset), token = start_bridge(
            group, bus, endpoint, tmp_path, free_port(), udp_port, hts_udp, hts_tcp)
        quest = wait_for_page(browser, url, group, token)
        quest.start()
        quest.set_hand([0.0, 1.2, -0.4])
        assert wait_until(lambda: (seen.last("targets") or False) and seen.last("targets")
                        .tracking, 5.0), "the good page is not followed"
        good = quest.joints().transpose(0, 2, 1).reshape(25, 16)
        frame = page_hand_to_frame(PageHand("right", True, good, np.full(25, 0.01),
                                            np.ones(25, bool)), 0, 0.0, TRUE_ANCHOR)
        watch = TrackingWatch(seen)

        # Our UDP protocol: garbage, NaN, a wrong joint count, an oversized datagram, a
        # flood, and a good frame from a second headset.
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        nan = frame.joints.copy()
        nan[3, 0] = np.nan
        short = msgpack.unpackb(hs.encode_hand(frame))
        short["joints"] = short["joints"][:-28]
        bad_udp = [b"\xffgarbage", hs.encode_hand(_replace(frame, joints=nan)),
                   msgpack.packb(short), b"x" * 5000]
        for datagram in bad_udp:  # from the paired headset: authentic, but bad
            udp.sendto(sealer.seal(datagram), ("127.0.0.1", udp_port))
        for _ in range(400):  # a flood: far beyond a headset's rate
            udp.sendto(b"\x00", ("127.0.0.1", udp_port))
        time.sleep(0.3)
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for _ in range(5):  # a second paired headset while the page is heard
            other.sendto(second_headset.seal(hs.encode_hand(frame)), ("127.0.0.1", udp_port))
        time.sleep(0.05)
        for _ in range(5):  # someone not paired at all
            other.sendto(hs.encode_hand(frame), ("127.0.0.1", udp_port))

        # HTS over UDP and TCP: garbage, wrong counts, NaN, oversized, and good lines from a
        # second headset.
        packet = hts_packet(frame.joints)
        wrist, landmarks = packet.split(b"\n")
        bad_hts = [b"\xff\xfe not utf-8", b"Right wrist:, 1, 2, 3\n" + landmarks,
                   wrist + b"\n" + landmarks.replace(b"0.", b"nan", 1),
                   wrist + b"\n" + landmarks + b", 0.1, 0.2, 0.3", b"9" * 5000]
        for datagram in bad_hts:
            udp.sendto(datagram, ("127.0.0.1", hts_udp))
        udp.sendto(packet, ("127.0.0.1", hts_udp))
        tcp = socket.create_connection(("127.0.0.1", hts_tcp))
        tcp.sendall(b"garbage line\n" + b"7" * 3000 + b"\n" + packet + b"\n")
        second_tcp = socket.create_connection(("127.0.0.1", hts_tcp))

        # The page's WebSocket: a raw client sending garbage, text, a wrong joint count,
        # NaN, an oversized message and a flood; and a second real page.
        RawPage(url, "").send_all([b"\x00"])  # no token: refused before it opens
        RawPage(url, token[::-1]).send_all([b"\x00"])  # a wrong one
        raw = RawPage(url, token)
        nan_poses = good.copy()
        nan_poses[0, 12] = np.nan
        hands = msgpack.unpackb(encode_page_hands(1, 0.0, [PageHand(
            "right", True, good, np.full(25, 0.01), np.ones(25, bool))]))
        hands["hands"][0]["poses"] = hands["hands"][0]["poses"][:-64]
        raw.send_all([b"\x00\x01garbage", "a text message", msgpack.packb(hands),
                      encode_page_hands(2, 0.0, [PageHand("right", True, nan_poses,
                                                          np.full(25, 0.01),
                                                          np.ones(25, bool))]),
                      b"\x00" * 20000] + [b"\x01"] * 400)
        flood_closed = raw.closed_code
        raw.send_all([b"y" * 100000])  # beyond the server's own limit: that socket is closed
        second = wait_for_page(browser, url, group, token)
        second.start()
        assert wait_until(lambda: second.text().startswith("refused"), 5.0), second.text()

        time.sleep(1.5)  # a health report
        group.check_alive()
        tcp.close()
        second_tcp.close()
        watch.stop()
        seen.close()
    counters = seen.health["headset_bridge"]
    print(json.dumps(counters, indent=1))
    assert counters.get("rejected.headset", 0) >= len(bad_udp)
    assert counters.get("rejected.hts", 0) >= len(bad_hts) + 2
    assert counters.get("rejected.web", 0) >= 5
    assert counters.get("rejected.flood", 0) >= 300
    assert counters.get("rejected.unpaired", 0) >= 5 + 2  # UDP, two pages without token
    assert counters.get("rejected.second_client", 0) >= 5 + 1 + 1 + 1 + 1
    assert flood_closed is None or flood_closed == 1000
    # The good page was followed throughout: it stayed the paired headset, its frames
    # kept coming and it was tracked at the end. (Software rendering of two emulated
    # Quests on two cores can pause the page's frame loop past the 0.2 s lost timeout,
    # so a short loss is reported, not failed.)
    paired = [e.detail for e in seen.events if e.code == "headset_paired"]
    assert paired == ["listening to web:1"], paired
    assert watch.received > 15 * watch.seconds, (watch.received, watch.seconds)
    assert watch.frames > FRAMES_PER_S * watch.seconds, (watch.frames, watch.seconds)
    assert watch.last_tracking
    print(f"good page during the bad input: {watch.frames / watch.seconds:.0f} frames/s, "
          f"{watch.received / watch.seconds:.0f} targets/s, "
          f"{watch.lost} untracked, longest gap {watch.longest_gap_s * 1000:.0f} ms")
    assert not quest.errors


def _replace(frame: hs.HandFrame, **changes) -> hs.HandFrame:
    from dataclasses import replace
    return replace(frame, **changes)


class TrackingWatch:
    """Watches the bridge's targets on a thread: lost tracking, the longest silence."""

    def __init__(self, seen: Recorder) -> None:
        self.seen, self.lost, self.longest_gap_s = seen, 0, 0.0
        self.received, self.last_tracking, self.started = 0, False, time.monotonic()
        self.frames, self.seconds = 0, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        count, last_new = len(self.seen.targets), time.monotonic()
        skeletons = len(self.seen.skeletons)
        while not self._stop.is_set():
            time.sleep(0.01)
            with self.seen.lock:
                new = self.seen.targets[count:]
                count = len(self.seen.targets)
                # A skeleton of the followed hand per frame the bridge took from the page
                # (a target may be the bridge's own heartbeat of the last one).
                self.frames += sum(k.hand == FOLLOWED for k in self.seen.skeletons[skeletons:])
                skeletons = len(self.seen.skeletons)
            now = time.monotonic()
            if new:
                self.longest_gap_s = max(self.longest_gap_s, now - last_new)
                last_new = now
                self.lost += sum(not t.tracking for t in new)
                self.received += len(new)
                self.last_tracking = new[-1].tracking

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.seconds = time.monotonic() - self.started

"""The headset bridge as a process: UDP hand frames from a (simulated) headset in, hand
targets out on Zenoh; bad datagrams refused and counted while good ones keep flowing;
the object renamed at run time; the grasp preview sent back to the headset."""

from __future__ import annotations

import socket
import threading
import time
import uuid

import numpy as np
import pytest

from handover.procs import ServiceGroup, free_port, free_udp_port, wait_until
from services.simbot.headset import SimulatedHeadset
from shared import headset as hs
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose

pytestmark = pytest.mark.e2e

ANCHOR = make_pose(np.array([1.6, 0.1, -1.3]), axis_angle_to_matrix([0, 0, 1], np.pi))
PALM = make_pose(np.array([0.55, 0.0, 0.30]),
                 np.column_stack([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]))


def test_the_bridge_turns_headset_frames_into_targets_and_refuses_bad_ones(tmp_path):
    endpoint, udp_port = f"tcp/127.0.0.1:{free_port()}", free_udp_port()
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    targets: list[m.HandTarget] = []
    skeletons: list[m.HandSkeleton] = []
    health: dict = {}
    lock = threading.Lock()

    def on_target(sample):
        with lock:
            targets.append(m.HandTarget.decode(sample.payload.to_bytes()))

    def on_skeleton(sample):
        with lock:
            skeletons.append(m.HandSkeleton.decode(sample.payload.to_bytes()))

    def on_health(sample):
        h = m.ServiceHealth.decode(sample.payload.to_bytes())
        with lock:
            health[h.service] = h.counters

    headset = SimulatedHeadset(ANCHOR, seed=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    bad = [b"", b"\x00garbage", hs.encode_hand(hs.HandFrame(
        seq=1, t=0.0, hand="right", tracked=True, anchor=np.array([0, 0, 0, 0, 0, 0, 1.0]),
        joints=np.full((26, 7), np.nan), radii=np.zeros(26), valid=np.ones(26, bool)))]
    with open_session(bus) as session, ServiceGroup() as group:
        subs = [session.declare_subscriber(bus.topics.hand_target, on_target),
                session.declare_subscriber(bus.topics.hand_skeleton, on_skeleton),
                session.declare_subscriber(bus.topics.health("*"), on_health)]
        group.start("bridge", "services.headset_bridge.service",
                    ["--mode", "client", "--connect", endpoint, "--prefix", bus.prefix,
                     "--udp", f"127.0.0.1:{udp_port}", "--object", "cardboard_box"], tmp_path)
        sent_good = sent_bad = 0

        def stream(seconds: float, start: float) -> None:
            nonlocal sent_good, sent_bad
            for k in range(int(seconds * 1000)):
                t = start + k / 1000
                for datagram in headset.frames_due(t, PALM):
                    sock.sendto(datagram, ("127.0.0.1", udp_port))
                    sent_good += 1
                    if sent_good % 10 == 0:
                        sock.sendto(bad[sent_good // 10 % len(bad)], ("127.0.0.1", udp_port))
                        sent_bad += 1
                time.sleep(0.001)

        time.sleep(1.5)  # the bridge process starts
        group.check_alive()
        stream(1.5, 0.0)
        assert wait_until(lambda: len(targets) > 50, 5.0), "no targets from the bridge"
        session.declare_publisher(bus.topics.object_selection).put(
            m.ObjectSelection(stamp=1.0, object="banana").encode())
        session.declare_publisher(bus.topics.object_selection).put(
            m.ObjectSelection(stamp=1.0, object="mug").encode())
        time.sleep(0.3)
        stream(0.5, 1.5)
        # The controller's preview goes back to the headset, in the headset's frame.
        preview = m.GraspPreview(stamp=2.0, grasp_pose=matrix_to_pose(PALM),
                                 heading_pose=matrix_to_pose(PALM), alpha=0.1, tracking=True)
        session.declare_publisher(bus.topics.grasp_preview).put(preview.encode())
        back = None
        deadline = time.monotonic() + 3.0
        while back is None and time.monotonic() < deadline:
            try:
                data, _ = sock.recvfrom(65536)
                back = hs.decode_preview(data)
            except (TimeoutError, hs.HeadsetError):
                continue
        time.sleep(1.5)  # one more health report
        group.check_alive()
        for sub in subs:
            sub.undeclare()
    assert back is not None and np.allclose(
        hs.relative_to_anchor(hs.matrix_to_unity_pose(ANCHOR), back.grasp_pose), PALM,
        atol=1e-5)
    counters = health["headset_bridge"]
    assert counters["rejected.headset"] >= sent_bad - 1
    assert counters["received.headset"] >= sent_good - 2
    assert counters.get("rejected.object") == 1  # the mug
    # The skeleton, calibrated into the robot frame: the palm within tracking noise.
    assert len(skeletons) >= sent_good - 2
    palm = np.array([s.joints[hs.PALM, :3] for s in skeletons])
    assert np.linalg.norm(palm.mean(axis=0) - PALM[:3, 3]) < 0.02
    with lock:
        grasp = np.array([t.grasp_pose[:3] for t in targets[10:60]])
        objects = [t.object for t in targets]
        tracking = [t.tracking for t in targets]
    assert np.linalg.norm(grasp.mean(axis=0) - PALM[:3, 3]) < 0.12  # the box, above the palm
    assert objects[0] == "cardboard_box" and objects[-1] == "banana"
    # Tracked while frames flow; lost in the pauses (> 0.2 s without a frame); back again.
    changes = [a for a, b in zip(tracking, tracking[1:]) if a != b]
    assert tracking[0] and changes[:3] == [True, False, True]

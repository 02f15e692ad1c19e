"""The headset bridge as a process: a headset paired with the one-time code the bridge
logs (`handover pair`); its sealed UDP hand frames in, hand targets out on Zenoh; bad,
unsealed, forged and replayed datagrams refused and counted by reason while good ones
keep flowing; the object renamed at run time; the grasp preview sent back sealed."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
import pytest

from handover.procs import REPO_ROOT, ServiceGroup, free_port, free_udp_port, wait_until
from services.simbot.headset import SimulatedHeadset
from shared import headset as hs
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose
from shared.pairing import PREVIEW_MAGIC, Sealer, load_client_key, unseal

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
        bridge = group.start("bridge", "services.headset_bridge.service",
                             ["--mode", "client", "--connect", endpoint, "--prefix",
                              bus.prefix, "--udp", f"127.0.0.1:{udp_port}", "--object",
                              "cardboard_box", "--pairing", str(tmp_path / "pairing.json")],
                             tmp_path)
        key = pair_with_logged_code(bridge, udp_port, tmp_path)
        sealer = Sealer(key)
        # Someone else on the network, with well-formed frames: never heard.
        stranger = SimulatedHeadset(ANCHOR, seed=2)
        forged = Sealer(bytes(32))
        sent_good = sent_bad = sent_stranger = 0

        def stream(seconds: float, start: float) -> None:
            nonlocal sent_good, sent_bad, sent_stranger
            for k in range(int(seconds * 1000)):
                t = start + k / 1000
                for datagram in headset.frames_due(t, PALM):
                    sealed = sealer.seal(datagram)
                    sock.sendto(sealed, ("127.0.0.1", udp_port))
                    sent_good += 1
                    if sent_good % 10 == 0:
                        sock.sendto(sealer.seal(bad[sent_good // 10 % len(bad)]),
                                    ("127.0.0.1", udp_port))
                        sock.sendto(sealed, ("127.0.0.1", udp_port))  # sent again
                        sent_bad += 1
                far = make_pose(PALM[:3, 3] + [0.0, 0.4, 0.0], PALM[:3, :3])
                for datagram in stranger.frames_due(t, far):
                    plain, fake = (datagram, forged.seal(datagram))
                    sock.sendto(plain if sent_stranger % 2 else fake, ("127.0.0.1", udp_port))
                    sent_stranger += 1
                time.sleep(0.001)

        time.sleep(1.5)  # the bridge process starts
        group.check_alive()
        stream(1.5, 0.0)
        assert wait_until(lambda: len(targets) > 50, 5.0), "no targets from the bridge"
        session.declare_publisher(bus.topics.object_selection).put(
            m.ObjectSelection(stamp=1.0, object="banana").encode())
        session.declare_publisher(bus.topics.object_selection).put(
            m.ObjectSelection(stamp=1.0, object="teapot").encode())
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
                back = hs.decode_preview(unseal(key, data, PREVIEW_MAGIC)[1])  # by the bridge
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
    assert counters["rejected.replayed"] >= sent_bad - 1
    # The stranger's frames: half unsealed, half sealed with a key never paired.
    assert counters["rejected.unpaired"] >= sent_stranger - 2
    # Its hand 40 cm away never became the target.
    with lock:
        assert all(abs(t.palm_pose[1]) < 0.2 for t in targets if t.tracking)
    log = bridge.tail(400)
    assert len(re.findall(r"refused a message .* \(unpaired", log)) <= 8  # once a second

    assert counters.get("rejected.object") == 1  # the teapot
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


def pair_with_logged_code(bridge, udp_port: int, tmp_path) -> bytes:
    """Pair as a person would: read the code in the bridge's log, run `handover pair`."""
    found = []

    def code_logged() -> bool:
        found[:] = re.findall(r"PAIRING CODE (\w{4}-\w{4})", bridge.tail(50))
        return bool(found)

    assert wait_until(code_logged, 30.0, 0.1), "the bridge logged no pairing code"
    key_file = tmp_path / "headset.key"
    done = subprocess.run([sys.executable, "-m", "handover", "pair", "--code", found[0],
                           "--bridge", f"127.0.0.1:{udp_port}", "--name", "test-headset",
                           "--key-out", str(key_file)], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    name, key = load_client_key(key_file)
    assert name == "test-headset"
    # The code is used: a second pairing with it is refused.
    again = subprocess.run([sys.executable, "-m", "handover", "pair", "--code", found[0],
                            "--bridge", f"127.0.0.1:{udp_port}", "--key-out",
                            str(tmp_path / "second.key")], cwd=REPO_ROOT,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "no answer" in again.stderr
    return key

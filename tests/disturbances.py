"""What fault and soak tests do to a live cell besides killing services: a byte-level
fuzzer on the bridge's port and the cell's topics, and a stranger with valid frames (the
relay that loses the headset and the slow subscriber are processes of their own)."""

from __future__ import annotations

import random
import socket
import threading
import time
from collections import Counter
from dataclasses import replace

from services.simbot.headset import SimulatedHeadset
from services.simbot.person import ANCHOR_IN_HEADSET, PALM_START
from shared import headset as hs
from shared.geometry import make_pose
from shared.pairing import Sealer

# Every key a service of the cell subscribes to (fuzzing them all).
FUZZED_TOPICS = ("joint_state", "torque_command", "gripper_command", "gripper_state",
                 "robot_request", "hand_target", "hand_skeleton", "object_selection", "alpha",
                 "gripper_module_state", "grasp_preview", "control_status", "diagnostics",
                 "handover_outcome")


class Sender(threading.Thread):
    """A thread that sends at `rate_hz` until stopped; `sent` counts by kind."""

    def __init__(self, rate_hz: float, name: str) -> None:
        super().__init__(daemon=True, name=name)
        self.period = 1.0 / rate_hz
        self.sent: Counter[str] = Counter()
        self._halt = threading.Event()

    def run(self) -> None:
        t_next = time.monotonic()
        while not self._halt.is_set():
            self.send_one()
            t_next += self.period
            self._halt.wait(max(0.0, t_next - time.monotonic()))

    def send_one(self) -> None:
        raise NotImplementedError

    def stop(self) -> dict:
        self._halt.set()
        self.join(2.0)
        return dict(self.sent)


class Fuzzer(Sender):
    """Byte-level fuzz: random datagrams and mangled hand frames to the bridge's port
    (unsealed, and sealed with a paired key so that they reach its decoder), and random
    or truncated payloads on every topic of the cell."""

    def __init__(self, session, topics, bridge_port: int, sealer: Sealer,
                 rate_hz: float = 200.0, seed: int = 0) -> None:
        super().__init__(rate_hz, "fuzzer")
        self.rng = random.Random(seed)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.bridge = ("127.0.0.1", bridge_port)
        self.sealer = sealer
        self.publishers = {name: session.declare_publisher(getattr(topics, name))
                           for name in FUZZED_TOPICS}
        headset = SimulatedHeadset(ANCHOR_IN_HEADSET, seed=seed)
        self.frames = [d for k in range(200) for d in headset.frames_due(k / 1000, PALM_START)]

    def _garbage(self) -> bytes:
        n = self.rng.choice((0, 1, 3, 17, 200, 1500, 5000))
        return self.rng.randbytes(n)

    def _mangled(self) -> bytes:
        frame = bytearray(self.rng.choice(self.frames))
        how = self.rng.randrange(3)
        if how == 0:
            return bytes(frame[:self.rng.randrange(len(frame))])
        if how == 1:
            for _ in range(self.rng.randint(1, 8)):
                frame[self.rng.randrange(len(frame))] = self.rng.randrange(256)
            return bytes(frame)
        # A valid frame's positions made huge (finite): the overflow that once killed it.
        decoded = hs.decode_hand(bytes(frame))
        joints = decoded.joints.copy()
        joints[self.rng.randrange(26), self.rng.randrange(3)] = self.rng.choice(
            (3e38, -3e38, 1e30, 1e6))
        return hs.encode_hand(replace(decoded, joints=joints))

    def send_one(self) -> None:
        kind = self.rng.randrange(4)
        if kind == 0:
            self.udp.sendto(self._garbage(), self.bridge)
            self.sent["udp_garbage"] += 1
        elif kind == 1:
            self.udp.sendto(self.sealer.seal(self._mangled()), self.bridge)
            self.sent["udp_sealed_mangled"] += 1
        else:
            name = self.rng.choice(FUZZED_TOPICS)
            self.publishers[name].put(self._garbage() if kind == 2 else
                                      self._garbage()[:self.rng.randrange(1, 8)])
            self.sent[f"topic.{name}"] += 1

    def stop(self) -> dict:
        sent = super().stop()
        for pub in self.publishers.values():
            pub.undeclare()
        self.udp.close()
        return sent


class Stranger(Sender):
    """Someone else on the network with a valid, unsealed stream of a hand 30 cm aside."""

    def __init__(self, bridge_port: int, rate_hz: float = 72.0) -> None:
        super().__init__(rate_hz, "stranger")
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.bridge = ("127.0.0.1", bridge_port)
        self.headset = SimulatedHeadset(ANCHOR_IN_HEADSET, seed=99)
        self.palm = make_pose(PALM_START[:3, 3] + [0.0, 0.3, 0.05], PALM_START[:3, :3])
        self.t = 0.0

    def send_one(self) -> None:
        self.t += self.period
        for datagram in self.headset.frames_due(self.t, self.palm):
            self.udp.sendto(datagram, self.bridge)
            self.sent["valid_unsealed_frames"] += 1

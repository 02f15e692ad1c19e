"""The simulated headset: the simulated hand as a Quest would report it.

From the palm pose (robot base frame) it builds the 26-joint OpenXR skeleton of an open
right hand, expresses it in the headset's own frame (Unity: left-handed, Y up) relative to
a calibration anchor, and degrades it as a Quest does: a per-session offset and per-frame
jitter (about 1 cm in all), a delivery delay (about 40 ms), a frame rate between 72 and
90 Hz, and occasional lost frames. Frames go out over the headset wire protocol
(shared.headset), the same path a real headset takes.

Pure: `frames_due(t, palm)` says which frames to send at simulation time t; the caller
sends them (UDP in simbot). Seeded: the same seed, the same frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared import headset as hs
from shared.geometry import matrix_to_quat
from shared.hand_model import FINGER_RADIUS, open_hand_offsets

_RADII = np.full(hs.N_JOINTS, FINGER_RADIUS)
_VALID = np.full(hs.N_JOINTS, True)


@dataclass(frozen=True)
class HeadsetModel:
    """Quest-like tracking. offset_std / jitter_std (m): per-session offset and per-frame
    noise of every joint; latency_s (+- latency_jitter_s): capture to delivery;
    rate_hz range; drop_prob: chance that a frame is lost."""

    offset_std: float = 0.006
    jitter_std: float = 0.002
    latency_s: float = 0.040
    latency_jitter_s: float = 0.003
    rate_hz: tuple[float, float] = (72.0, 90.0)
    drop_prob: float = 0.02


class SimulatedHeadset:
    """Samples the hand at the headset's rate and releases each frame after its delay."""

    def __init__(self, anchor_robot: np.ndarray, model: HeadsetModel = HeadsetModel(),
                 seed: int = 0) -> None:
        self.model = model
        self.rng = np.random.default_rng(seed)
        self.anchor_unity = hs.matrix_to_unity_pose(anchor_robot)
        # The anchor's pose in the headset frame (robot axes), as the bridge will read it.
        self._anchor = hs.unity_pose_to_matrix(self.anchor_unity)
        self.offsets = open_hand_offsets()
        self.session_offset = self.rng.normal(0.0, model.offset_std, 3)
        self.period = 1.0 / float(self.rng.uniform(*model.rate_hz))
        self.next_capture = 0.0
        self.seq = 0
        self._queue: list[tuple[float, bytes]] = []  # (delivery time, datagram)
        self._next_delivery = math.inf  # the earliest delivery time in the queue

    def skeleton(self, palm: np.ndarray) -> np.ndarray:
        """(26, 4, 4) joint poses in the robot frame; every joint has the palm's axes."""
        poses = np.repeat(palm[None], hs.N_JOINTS, axis=0)
        poses[:, :3, 3] = palm[:3, 3] + self.offsets @ palm[:3, :3].T
        return poses

    def _capture(self, t: float, palm: np.ndarray, tracked: bool) -> bytes:
        # Every joint has the palm's axes: one rotation for all 26, positions in a batch
        # (what hs.robot_to_headset does joint by joint).
        noise = self.session_offset + self.rng.normal(0.0, self.model.jitter_std, 3)
        positions = palm[:3, 3] + self.offsets @ palm[:3, :3].T + noise
        a = self._anchor
        in_headset = positions @ a[:3, :3].T + a[:3, 3]
        quat = hs.robot_to_unity_quat(matrix_to_quat(a[:3, :3] @ palm[:3, :3]))
        unity = np.empty((hs.N_JOINTS, 7))
        unity[:, :3] = hs.robot_to_unity_vector(in_headset)
        unity[:, 3:] = quat
        frame = hs.HandFrame(seq=self.seq, t=t, hand="right", tracked=tracked,
                             anchor=self.anchor_unity, joints=unity,
                             radii=_RADII, valid=_VALID if tracked else ~_VALID)
        self.seq += 1
        return hs.encode_hand(frame)

    def frames_due(self, t: float, palm: np.ndarray, tracked: bool = True) -> list[bytes]:
        """Capture what the headset would at time t (s), and return the datagrams whose
        delivery time has come."""
        if self.next_capture > t and self._next_delivery > t:
            return []  # most 1 ms ticks: nothing to capture, nothing to deliver
        while self.next_capture <= t:
            if self.rng.random() >= self.model.drop_prob:
                delay = self.model.latency_s + float(self.rng.uniform(
                    -self.model.latency_jitter_s, self.model.latency_jitter_s))
                self._queue.append((self.next_capture + delay,
                                    self._capture(self.next_capture, palm, tracked)))
            self.next_capture += self.period
        due = [d for when, d in self._queue if when <= t]
        self._queue = [(when, d) for when, d in self._queue if when > t]
        self._next_delivery = min((when for when, _ in self._queue), default=math.inf)
        return due

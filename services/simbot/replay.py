"""A captured headset session played back in simbot: the person's hand and the headset.

`CapturedHeadset` sends every captured datagram again at the time the bridge took it in
(so the bridge sees the same stream, bad datagrams included). `CapturedHand` moves the
simulated hand (and so the object it holds) where the headset saw the palm: the palm
joint of each good tracked frame, in the robot frame through the frame's own anchor,
smoothed over a few frames (the headset's jitter is not the hand's motion), placed at the
time it was seen (capture time on the headset clock, aligned to the bridge's clock by the
shortest delivery, minus the nominal tracking latency). Both are pure and deterministic:
the same capture, the same hand and the same datagrams, tick for tick.
"""

from __future__ import annotations

import numpy as np

from shared import headset as hs
from shared.capture import Capture
from shared.geometry import make_pose, matrix_to_quat, quat_normalize, quat_to_matrix

NOMINAL_LATENCY_S = 0.040  # Quest hand tracking, capture to delivery (DESIGN.md)
SMOOTHING_FRAMES = 5  # centred window, about 60 ms at 80 Hz


def palm_track(capture: Capture) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (n,), positions (n, 3), quaternions (n, 4)) of the palm in the robot frame,
    from the good tracked frames of the capture. Raises ValueError if there is none."""
    seen, received, poses = [], [], []
    for t_rx, datagram in capture.records:
        try:
            frame = hs.decode_hand(datagram)
        except hs.HeadsetError:
            continue  # the bridge refuses it too; the hand did not go anywhere
        if not (frame.tracked and frame.valid[hs.PALM]):
            continue
        palm = hs.relative_to_anchor(frame.anchor, frame.joints[hs.PALM])
        seen.append(frame.t)
        received.append(t_rx)
        poses.append(palm)
    if not poses:
        raise ValueError("the capture has no tracked palm: nothing to replay")
    seen, received = np.array(seen), np.array(received)
    times = seen + float(np.min(received - seen)) - NOMINAL_LATENCY_S
    positions = np.array([p[:3, 3] for p in poses])
    quats = np.array([matrix_to_quat(p[:3, :3]) for p in poses])
    return times, _smooth(positions), _smooth_quats(quats)


def _smooth(x: np.ndarray, k: int = SMOOTHING_FRAMES) -> np.ndarray:
    """Centred moving average; the ends average over what exists."""
    half = k // 2
    return np.array([x[max(0, i - half):i + half + 1].mean(axis=0) for i in range(len(x))])


def _smooth_quats(q: np.ndarray, k: int = SMOOTHING_FRAMES) -> np.ndarray:
    q = q.copy()
    for i in range(1, len(q)):  # one hemisphere, so that averaging means something
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return np.array([quat_normalize(v) for v in _smooth(q, k)])


class CapturedHand:
    """The palm pose over time, as the capture saw it (the HandMotion interface)."""

    kind = "replay"

    def __init__(self, capture: Capture) -> None:
        self.times, self.positions, self.quats = palm_track(capture)

    @property
    def start_pose(self) -> np.ndarray:
        return self._pose(0)

    def _pose(self, i: int) -> np.ndarray:
        return make_pose(self.positions[i], quat_to_matrix(self.quats[i]))

    def trigger(self, event: str, t: float) -> None:
        """A recorded person does not react: what they did is in the capture."""

    def palm(self, t: float) -> np.ndarray:
        """The palm pose at time t (pose(t)[0])."""
        return self.pose(t)[0]

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(palm pose 4x4, twist (6,), linear part only) at time t: linear between frames,
        held before the first and after the last."""
        i = int(np.searchsorted(self.times, t))
        if i == 0 or i == len(self.times):
            return self._pose(min(i, len(self.times) - 1)), np.zeros(6)
        t0, t1 = self.times[i - 1], self.times[i]
        s = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        position = (1 - s) * self.positions[i - 1] + s * self.positions[i]
        q = quat_normalize((1 - s) * self.quats[i - 1] + s * self.quats[i])
        twist = np.zeros(6)
        twist[:3] = (self.positions[i] - self.positions[i - 1]) / max(t1 - t0, 1e-6)
        return make_pose(position, quat_to_matrix(q)), twist


class CapturedHeadset:
    """Every captured datagram again, at its time (the SimulatedHeadset interface).

    The bridge stamps a datagram with the state it answers; the datagram was sent before
    the physics step that led to that state. So a datagram taken in at T goes out before
    the step from T - lead_s (one physics step) to T, and reaches the bridge at T again.
    """

    def __init__(self, capture: Capture, lead_s: float) -> None:
        self.records = capture.records
        self.lead_s = lead_s
        self.next = 0

    def frames_due(self, t: float, palm: np.ndarray | None = None,
                   tracked: bool = True) -> list[bytes]:
        due = []
        horizon = t + self.lead_s + 1e-9
        while self.next < len(self.records) and self.records[self.next][0] <= horizon:
            due.append(self.records[self.next][1])
            self.next += 1
        return due

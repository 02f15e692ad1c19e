"""Headset captures: written and read back exactly, damaged files refused with a reason,
and played back on time (the datagrams) and in place (the hand)."""

from __future__ import annotations

import gzip
import time

import msgpack
import numpy as np
import pytest

from services.simbot.headset import SimulatedHeadset
from services.simbot.person import ANCHOR_IN_HEADSET, PALM_START, SimulatedPerson
from services.simbot.replay import CapturedHand, CapturedHeadset
from shared import headset as hs
from shared.capture import CaptureError, CaptureWriter, read_capture
from shared.geometry import make_pose
from shared.params import SimbotParams

SHIPPED = ["captures/cardboard_box-translation.hcap", "captures/banana-rotation.hcap"]


def simulated_capture(path, seconds=1.0, sim_lead=0.001):
    """A capture of the simulated headset watching a palm that moves 10 cm along x."""
    headset = SimulatedHeadset(ANCHOR_IN_HEADSET, seed=3)
    writer = CaptureWriter(path, "banana", "sim")
    for k in range(int(seconds * 1000)):
        t = k * 0.001
        palm = make_pose(PALM_START[:3, 3] + [0.1 * t / seconds, 0, 0], PALM_START[:3, :3])
        for datagram in headset.frames_due(t, palm):
            writer.write(t + sim_lead, datagram)
    writer.write(t + sim_lead, b"\x00garbage")  # a bad datagram is captured as it came
    writer.close()
    return writer.count


def test_a_capture_reads_back_exactly(tmp_path):
    n = simulated_capture(tmp_path / "c.hcap")
    cap = read_capture(tmp_path / "c.hcap")
    assert cap.object == "banana" and cap.clock == "sim" and len(cap.records) == n
    assert cap.records[-1][1] == b"\x00garbage"
    assert all(b[0] >= a[0] for a, b in zip(cap.records, cap.records[1:]))


def test_a_wall_clock_capture_starts_at_zero_and_holds_when_that_was(tmp_path):
    w = CaptureWriter(tmp_path / "w.hcap", "spoon", "wall")
    before = time.time()
    w.write(1000.5, b"a")  # its own clock's origin: any
    w.write(1000.6, b"b")
    w.close()
    cap = read_capture(tmp_path / "w.hcap")
    assert [t for t, _ in cap.records] == pytest.approx([0, 0.1])
    assert before <= cap.started <= time.time()  # the wall time of t = 0, for a replay
    # A simulation-time capture has none, nor has a capture of before it was written.
    assert read_capture(_write(tmp_path / "old.hcap", _gz(HEADER, [0.0, b"a"]))).started is None
    simulated_capture(tmp_path / "sim.hcap", seconds=0.1)
    assert read_capture(tmp_path / "sim.hcap").started is None


def _write(path, content: bytes):
    path.write_bytes(content)
    return path


def _gz(*records) -> bytes:
    # mtime 0: the same bytes every time, so that every test worker collects the same ids
    return gzip.compress(b"".join(msgpack.packb(r) for r in records), mtime=0)


HEADER = {"format": "vmc-handover headset capture", "version": 1, "clock": "sim",
          "object": "x"}


@pytest.mark.parametrize("content, reason", [
    (b"not gzip at all", "damaged"),
    (_gz({"format": "something else"}), "not a headset capture"),
    (_gz({**HEADER, "version": 9}), "version 9"),
    (_gz({**HEADER, "started": "yesterday"}), "not a wall time"),
    (_gz(HEADER, [1, 2]), "record 0"),
    (_gz(HEADER)[:-6], "damaged"),
], ids=["not gzip", "another format", "version 9", "bad start", "bad record", "truncated"])
def test_a_damaged_capture_is_refused_with_its_reason(tmp_path, content, reason):
    path = tmp_path / "bad.hcap"
    path.write_bytes(content)
    with pytest.raises(CaptureError, match=reason):
        read_capture(path)


def test_replayed_datagrams_reach_the_bridge_at_their_captured_tick(tmp_path):
    simulated_capture(tmp_path / "c.hcap")
    cap = read_capture(tmp_path / "c.hcap")
    headset = CapturedHeadset(cap, lead_s=0.001)
    sent = []
    for k in range(1100):
        t = k * 0.001
        sent += [(t + 0.001, d) for d in headset.frames_due(t)]  # the state they answer
    assert [d for _, d in sent] == [d for _, d in cap.records]
    assert np.allclose([t for t, _ in sent], [t for t, _ in cap.records], atol=1e-9)


def test_the_replayed_hand_is_where_the_headset_saw_it(tmp_path):
    simulated_capture(tmp_path / "c.hcap", seconds=1.0)
    hand = CapturedHand(read_capture(tmp_path / "c.hcap"))
    # The true palm moved 10 cm along x in 1 s. The headset saw it with its per-session
    # offset (the same seed, the same offset) and 2 mm jitter per frame, which the replay
    # smooths: within 4 mm of what the headset saw, and on time (4 mm is 40 ms at 0.1 m/s).
    offset = SimulatedHeadset(ANCHOR_IN_HEADSET, seed=3).session_offset
    for t in (0.2, 0.5, 0.8):
        pose, twist = hand.pose(t)
        seen = PALM_START[:3, 3] + [0.1 * t, 0, 0] + offset
        assert np.linalg.norm(pose[:3, 3] - seen) < 0.004
        assert np.allclose(pose[:3, :3], PALM_START[:3, :3], atol=0.02)
    moved = hand.pose(0.8)[0][:3, 3] - hand.pose(0.2)[0][:3, 3]
    assert moved[0] == pytest.approx(0.06, abs=0.006)


@pytest.mark.parametrize("path", SHIPPED)
def test_the_shipped_captures_hold_a_tracked_hand(path):
    cap = read_capture(path)
    assert cap.object in ("cardboard_box", "banana") and cap.duration_s > 3.0
    assert len(CapturedHand(cap).times) > 200


def test_a_person_built_from_a_capture_holds_its_object_where_the_headset_saw_it():
    cap = read_capture(SHIPPED[0])
    person = SimulatedPerson.from_capture(SimbotParams(), cap)
    assert person.object.name == cap.object
    sent, t = 0, 0.0
    for k in range(1500):
        t = k * 0.001
        sent += len(person.before_step(t))
        person.robot.step(None)
        assert not person.after_step(t).done
    # The mocap hand is where the capture saw the palm: in the frames the headset delivered
    # around then (each seen about 40 ms before it arrived), their jitter averaged; the
    # frames 40 ms either side of those lie 1-2.5 mm away. And every datagram due by then
    # (one step ahead) has gone out.
    seen = captured_palms(cap, t + 0.040 - 0.030, t + 0.040 + 0.030)
    assert len(seen) >= 3
    hand = person.scene.data.mocap_pos[person.scene.mocap]
    assert np.linalg.norm(hand - seen.mean(axis=0)) < 0.001
    assert sent == sum(1 for rt, _ in cap.records if rt <= t + 0.001 + 1e-9)


def captured_palms(cap, received_from: float, received_to: float) -> np.ndarray:
    """The palm positions (robot frame, m) in the good tracked frames that the bridge took
    in between those times, read from the capture with the headset codec alone."""
    palms = []
    for t_rx, datagram in cap.records:
        if not received_from <= t_rx <= received_to:
            continue
        try:
            frame = hs.decode_hand(datagram)
        except hs.HeadsetError:
            continue
        if frame.tracked and frame.valid[hs.PALM]:
            palms.append(hs.relative_to_anchor(frame.anchor, frame.joints[hs.PALM])[:3, 3])
    return np.array(palms)

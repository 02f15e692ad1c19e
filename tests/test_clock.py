"""shared/clock.py: the process clock ignores wall-clock steps, and a RemoteClock removes
another machine's clock offset from its stamps while a message delayed in transit keeps
its age (scripted sequences: offsets of +-3 s and an hour, jitter, a delayed burst, a
sender restart)."""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import pytest

from shared import clock
from shared import messages as m
from shared.clock import RemoteClock

RATE_HZ = 90.0  # a headset's frames
BASE = 1.78e9  # this machine's clock around the script's start (s since the epoch)


def feed(rc: RemoteClock, offset: float, t0: float, t1: float, latency, rate_hz=RATE_HZ):
    """A source whose clock reads `offset` s ahead of ours sends at rate_hz from our t0
    to t1; message i takes latency(i) s. Returns the last (stamp, received)."""
    last = None
    for i, t in enumerate(np.arange(t0, t1, 1.0 / rate_hz)):
        stamp, received = t + offset, t + latency(i)
        rc.observe(stamp, received)
        last = stamp, received
    return last


def jitter(lo: float = 0.0003, hi: float = 0.005, seed: int = 3):
    rng = np.random.default_rng(seed)
    return lambda _i: float(rng.uniform(lo, hi))


@pytest.mark.parametrize("offset", [3.0, -3.0, 3600.0, -3600.0])
def test_a_constant_offset_of_any_size_is_removed_to_within_the_fastest_crossing(offset):
    rc = RemoteClock()
    stamp, received = feed(rc, offset, BASE, BASE + 2.0, jitter())
    # this clock minus the source's, plus the fastest crossing (>= 0.3 ms)
    assert -offset + 0.0003 <= rc.offset < -offset + 0.0006
    age = received - rc.to_local(stamp)  # how old the newest message looks on receipt
    assert 0.0 <= age < 0.005
    assert rc.to_remote(rc.to_local(stamp)) == pytest.approx(stamp, abs=1e-9)


def test_without_jitter_the_estimate_is_the_offset_plus_the_latency():
    rc = RemoteClock()
    feed(rc, 3.0, BASE, BASE + 1.0, lambda _i: 0.001)
    assert rc.offset == pytest.approx(-3.0 + 0.001, abs=1e-6)


def test_a_burst_delayed_in_transit_keeps_its_age():
    """A 2 s link cut: what the bridge sent meanwhile arrives at once when the link
    returns. Each such message looks as old as it is, so the robot does not take it for
    a fresh target."""
    rc = RemoteClock()
    feed(rc, 3.0, BASE, BASE + 3.0, jitter())
    cut_from, cut_to = BASE + 3.0, BASE + 5.0
    for t in np.arange(cut_from, cut_to, 1.0 / RATE_HZ):
        rc.observe(t + 3.0, cut_to)  # all delivered when the link comes back
        delay = cut_to - t
        looks = cut_to - rc.to_local(t + 3.0)
        assert looks == pytest.approx(delay, abs=0.001)
    assert rc.offset < -3.0 + 0.001  # the burst did not move the estimate


def test_a_delayed_burst_after_a_cut_longer_than_the_window_is_still_old():
    """The window holds the last buckets that had a message: a silence does not empty
    it, so a burst delayed by a 10 s cut is judged against the offset from before."""
    rc = RemoteClock()
    feed(rc, -3.0, BASE, BASE + 5.0, jitter())
    assert rc.window_s < 10.0
    cut_to = BASE + 15.0
    first = BASE + 5.0  # the oldest message of the burst, sent as the cut began
    rc.observe(first - 3.0, cut_to)
    assert cut_to - rc.to_local(first - 3.0) == pytest.approx(10.0, abs=0.001)


def test_a_sender_that_restarts_ahead_is_followed_at_once():
    rc = RemoteClock()
    feed(rc, 3.0, BASE, BASE + 5.0, jitter())
    # The bridge restarts; its process clock now reads 2 s further ahead.
    feed(rc, 5.0, BASE + 6.0, BASE + 6.05, jitter())
    assert rc.offset == pytest.approx(-5.0, abs=0.006)


def test_a_sender_that_restarts_behind_is_followed_within_the_window():
    """Its clock now reads 2 s less: its messages look 2 s older than they are (the
    robot holds, the safe side) until the old minimum has left the window, which takes
    window_s of the sender's messages, plus one bucket."""
    rc = RemoteClock()
    feed(rc, 3.0, BASE, BASE + 5.0, jitter())
    restart = BASE + 6.0
    stamp, received = feed(rc, 1.0, restart, restart + 1.0, jitter(seed=4))
    assert received - rc.to_local(stamp) > 1.9  # still the old offset
    stamp, received = feed(rc, 1.0, restart + 1.0, restart + rc.window_s + rc.bucket_s,
                           jitter(seed=5))
    assert rc.offset == pytest.approx(-1.0, abs=0.006)
    assert 0.0 <= received - rc.to_local(stamp) < 0.005


@pytest.mark.parametrize("drift", [50e-6, -50e-6])
def test_a_slow_drift_between_the_clocks_is_tracked(drift):
    """Two free-running crystals drift apart (50 ppm here, either way): the estimate
    stays within the drift over one window."""
    rc = RemoteClock()
    for t in np.arange(BASE, BASE + 60.0, 1.0 / RATE_HZ):
        rc.observe(t + 3.0 + drift * (t - BASE), t + 0.001)
        true = -(3.0 + drift * (t - BASE)) + 0.001
        assert abs(rc.offset - true) <= abs(drift) * (rc.window_s + rc.bucket_s) + 1e-6


def test_the_first_message_sets_the_estimate_and_none_before():
    rc = RemoteClock()
    assert rc.offset is None and rc.to_local(12.5) == 12.5
    rc.observe(10.0, 13.002)
    assert rc.offset == pytest.approx(3.002)
    rc.observe(float("nan"), 13.01)  # a stamp that is no time at all changes nothing
    assert rc.offset == pytest.approx(3.002) and rc.samples == 1


def _target(stamp: float) -> m.HandTarget:
    pose = np.array([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
    return m.HandTarget(stamp=stamp, grasp_pose=pose, twist=np.zeros(6), palm_pose=pose,
                        tracking=True, object="banana")


def test_restamp_gives_the_message_in_this_clock_or_in_the_robots():
    bridge, robot = RemoteClock(), RemoteClock()
    robot.observe(100.0, 200.0005)  # the robot's clock 100 s behind ours
    msg = m.HandTarget.decode(_target(50.0).encode())  # the bridge 150 s behind ours
    local = bridge.restamp(msg, 200.001)
    assert isinstance(local, m.HandTarget) and local.stamp == pytest.approx(200.001)
    assert local.object == "banana" and np.array_equal(local.grasp_pose, msg.grasp_pose)
    assert msg.stamp == 50.0  # the received message itself is left alone
    in_robot = bridge.restamp(msg, 200.001, into=robot)
    assert in_robot.stamp == pytest.approx(100.0005)  # as if stamped by the robot


def test_restamped_takes_dataclasses_and_named_tuples():
    class Stamped(NamedTuple):
        stamp: float
        value: int

    assert clock.restamped(Stamped(1.0, 7), 2.0) == Stamped(2.0, 7)
    from services.controller.stack import RobotState
    s = RobotState(1.0, 3, np.zeros(7), np.zeros(7), 0.08, True)
    assert clock.restamped(s, 4.0).stamp == 4.0 and clock.restamped(s, 4.0).seq == 3


def test_the_process_clock_ignores_a_wall_clock_step(monkeypatch):
    before = clock.now()
    assert abs(before - time.time()) < 0.05  # it starts from the wall clock
    real = time.time
    monkeypatch.setattr(time, "time", lambda: real() + 3600.0)  # the clock is set ahead
    after = clock.now()
    assert 0.0 <= after - before < 0.05

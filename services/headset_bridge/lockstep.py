"""The bridge in lockstep with the simulator: which datagrams belong to which robot tick.

In lockstep the bridge follows the simulator's clock: at each joint state it takes in
every datagram sent before that state, then answers with a target stamped with the
state's time, so that the controller and the gripper module, synchronised on it, see the
same target at the same tick in every run. simbot sends a tick's frames before it
publishes the tick's state, and reports (HeadsetSent) how many its headset had sent by
each state; loopback UDP delivers at once, but the bridge waits, bounded, for what is
still in flight.
"""

from __future__ import annotations

import logging
import time

from services.headset_bridge.udp import UdpEndpoint
from shared import messages as m
from shared.bus import Counters, Idle, Inbox
from shared.topics import Topics

LOCKSTEP_WAIT_S = 0.5  # longest wait for simbot's headset report or its datagrams


class LockstepSync:
    """The robot's ticks (joint states) and the count of datagrams due at each."""

    def __init__(self, session, topics: Topics, counters: Counters, log: logging.Logger,
                 idle: Idle, udp: UdpEndpoint) -> None:
        self.counters, self.idle, self.udp = counters, idle, udp
        self.inbox_state = Inbox(session, topics, "joint_state", counters, log)
        # With simbot's headset: how many datagrams it had sent by each state.
        self.inbox_sent = Inbox(session, topics, "headset_sent", counters, log)
        self._sent: list[m.HeadsetSent] = []
        self._sim_headset = False  # simbot reports what its headset sent
        self._sent_count = 0  # datagrams it had sent by the last state answered
        self._credited = 0  # datagrams given up on (timed out): counted as received
        self._last_tick: tuple[int, float] | None = None  # (seq, stamp) answered

    def new_states(self) -> tuple[list[m.JointState], bool]:
        """(the robot ticks to answer, whether any state came): one answer per tick, so
        a state sent again (the robot asking, at start-up) is counted, not answered."""
        states = self.inbox_state.drain()
        ticks = []
        for state in states:
            if (state.seq, state.stamp) == self._last_tick:
                self.counters.add("repeated_states")
                continue
            self._last_tick = (state.seq, state.stamp)
            ticks.append(state)
        return ticks, bool(states)

    def due(self, stamp: float) -> int | None:
        """Once simbot reports what its headset sent, wait until the datagrams sent before
        the state at `stamp` are all in (bounded: a lost one is not waited for twice), and
        say how many of the queued ones belong to that state (None: all there are)."""
        self._sent += self.inbox_sent.drain()
        if not self._sim_headset:
            if not self._sent:
                return None  # no simulated headset in this cell: take what is there
            self._sim_headset = True
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        while not any(s.stamp >= stamp for s in self._sent):
            if time.monotonic() > deadline:
                self.counters.add("sync_timeout.headset_sent")
                return None
            self.idle()
            self._sent += self.inbox_sent.drain()
        due = [s.count for s in self._sent if s.stamp <= stamp + 1e-9]
        if due:  # else a report was lost: the last count still stands
            self._sent_count = max(due)
        self._sent = [s for s in self._sent if s.stamp > stamp + 1e-9]
        expected = self._sent_count
        while self.udp.take_in() + self._received() < expected:
            if time.monotonic() > deadline:
                self.counters.add("sync_timeout.headset_datagrams")
                # Not twice: what is missing now counts as received.
                self._credited = expected - self.udp.queued - self.udp.taken
                break
            self.idle()
        return max(expected - self._received(), 0)

    def _received(self) -> int:
        return self.udp.taken + self._credited

    def close(self) -> None:
        self.inbox_state.close()
        self.inbox_sent.close()

"""Stamped input buffers that make lockstep runs deterministic.

In lockstep the simulator is the clock: every producer answers the joint state stamped t
with an output stamped t. A consumer computing the tick after t waits until it holds the
producer's output for t (its watermark) and then uses the newest output stamped <= t, so
what it computes never depends on which message happened to arrive first. A producer may
run ahead (stamp its outputs later than the state that triggered them): the consumer
then never waits at all, and the result is the same. In realtime it
simply uses the newest output.
"""

from __future__ import annotations

import collections
import logging
import time
from collections.abc import Callable, Iterable
from typing import Any

from shared import clock


class StampedInput:
    """The history of one input stream, ordered by stamp (seconds). Owned by one node's
    loop (a node polls its inboxes on its own thread), so it takes no lock."""

    def __init__(self, name: str, history: int = 256) -> None:
        self.name = name
        self._items: collections.deque[tuple[float, Any]] = collections.deque(maxlen=history)
        self.watermark = float("-inf")

    def push(self, stamp: float, value: Any) -> None:
        if stamp < self.watermark:
            # A producer restarted (or clocks jumped back): start the history anew.
            self._items.clear()
        self._items.append((stamp, value))
        self.watermark = stamp

    def latest(self) -> tuple[float, Any] | None:
        return self._items[-1] if self._items else None

    def at_or_before(self, stamp: float) -> tuple[float, Any] | None:
        """Newest (stamp, value) with stamp <= `stamp`, or None."""
        for item in reversed(self._items):
            if item[0] <= stamp:
                return item
        return None

    def clear(self) -> None:
        self._items.clear()
        self.watermark = float("-inf")


class StateJoin:
    """Joint states in; for each, the inputs its tick uses (see module docstring).

    lockstep: every state in order, each once every input in `sync` has answered the
        previous state (its watermark reached that stamp) or after `timeout_s` (counted
        `sync_timeout.<input>`); a synced input is the newest stamped at or before the
        previous state, any other the newest.
    realtime: only the newest state (older ones counted `skipped_states`) and the newest
        inputs. The inputs in `remote` (stamped by another machine's clock) are taken in
        re-stamped into this process's clock, or with `states_clock`, into the clock of
        the robot that stamps the states, as seen from here.
    """

    def __init__(self, inputs: Iterable[str], timing: str, count: Callable[..., None],
                 log: logging.Logger, sync: Iterable[str] = (), timeout_s: float = 2.0,
                 remote: Iterable[str] = (), states_clock: bool = False) -> None:
        self.realtime = timing == "realtime"
        self.tracks = {name: StampedInput(name) for name in inputs}
        self.sync = () if self.realtime else tuple(sync)
        self._synced = tuple(self.tracks[name] for name in self.sync)
        self.remote = frozenset(remote) if self.realtime else frozenset()
        self.timeout_s, self.count, self.log = timeout_s, count, log
        self.input_clock = clock.RemoteClock()  # the remote inputs' source, seen from here
        self.states_clock = clock.RemoteClock() if states_clock else None
        self.pending: collections.deque[tuple[float, Any]] = collections.deque()
        self.prev_stamp: float | None = None  # of the last state handled
        self.last: tuple[int, float] | None = None  # (seq, stamp) of the last handled

    def take(self, name: str, msgs: list) -> None:
        """Messages of input `name`, oldest first."""
        if not msgs:
            return
        if name in self.remote:
            now = clock.now()  # read after the drain: never before the message was here
            msgs = [self.input_clock.restamp(m, now, into=self.states_clock) for m in msgs]
        push = self.tracks[name].push
        for msg in msgs:
            push(msg.stamp, msg)

    def take_states(self, states: list) -> None:
        if not states:
            return
        if self.realtime:
            if self.states_clock is not None:
                now = clock.now()
                for state in states:
                    self.states_clock.observe(state.stamp, now)
            if len(states) > 1:
                self.count("skipped_states", len(states) - 1)
            states = states[-1:]
        waited = time.monotonic()
        for state in states:  # (a loop: most calls bring one state, a generator costs more)
            self.pending.append((waited, state))

    def next_state(self) -> Any:
        """The state to tick on now (its inputs are complete, or waited for too long), or
        None."""
        if not self.pending:
            return None
        if not self._ready():
            if time.monotonic() - self.pending[0][0] <= self.timeout_s:
                return None
            self._timed_out()
        return self.pending.popleft()[1]

    def _ready(self) -> bool:
        prev = self.prev_stamp
        if prev is None:
            return True
        for track in self._synced:
            if track.watermark < prev:
                return False
        return True

    def _timed_out(self) -> None:
        missing = [n for n in self.sync if self.tracks[n].watermark < (self.prev_stamp or 0.0)]
        for name in missing:
            self.count(f"sync_timeout.{name}")
        self.log.warning("lockstep: no %s for t=%.3f s within %.1f s: going on without",
                         ", ".join(missing), self.prev_stamp or 0.0, self.timeout_s)

    def repeat(self, state) -> bool:
        """The robot asking again for the state just answered (start-up): counted."""
        if self.last == (state.seq, state.stamp):
            self.count("repeated_states")
            return True
        return False

    def went_back(self, state) -> bool:
        """The state's seq is below the last one's: the robot restarted."""
        return self.last is not None and state.seq < self.last[0]

    def done(self, state) -> None:
        self.prev_stamp, self.last = state.stamp, (state.seq, state.stamp)

    def input(self, name: str) -> Any:
        """The message of input `name` for the tick of the state being handled."""
        track = self.tracks[name]
        if name in self.sync:
            item = None if self.prev_stamp is None else track.at_or_before(self.prev_stamp)
        else:
            item = track.latest()
        return None if item is None else item[1]

    def reset(self) -> None:
        """After a robot restart: no history, and maybe another clock."""
        self.prev_stamp = self.last = None
        if self.states_clock is not None:
            self.states_clock = clock.RemoteClock()
        for track in self.tracks.values():
            track.clear()

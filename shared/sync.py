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
import threading
from typing import Any


class StampedInput:
    """A thread-safe history of one input stream, ordered by stamp (seconds)."""

    def __init__(self, name: str, history: int = 256) -> None:
        self.name = name
        self._items: collections.deque[tuple[float, Any]] = collections.deque(maxlen=history)
        self._cond = threading.Condition()
        self.watermark = float("-inf")

    def push(self, stamp: float, value: Any) -> None:
        with self._cond:
            if stamp < self.watermark:
                # A producer restarted (or clocks jumped back): start the history anew.
                self._items.clear()
            self._items.append((stamp, value))
            self.watermark = stamp
            self._cond.notify_all()

    def latest(self) -> tuple[float, Any] | None:
        with self._cond:
            return self._items[-1] if self._items else None

    def at_or_before(self, stamp: float) -> tuple[float, Any] | None:
        """Newest (stamp, value) with stamp <= `stamp`, or None."""
        with self._cond:
            for item in reversed(self._items):
                if item[0] <= stamp:
                    return item
            return None

    def clear(self) -> None:
        with self._cond:
            self._items.clear()
            self.watermark = float("-inf")

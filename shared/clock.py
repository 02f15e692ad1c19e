"""Time across machines: this process's realtime clock, and other machines' clocks seen
from it.

In realtime every message's stamp is its sender's clock. Two things make raw wall-clock
stamps unusable for decisions (is this target fresh? how long since that state?):

- a wall-clock step (NTP correcting, a person setting the clock) moves `time.time()` by
  any amount at any moment; `now()` is immune to it: the wall clock read once when this
  process starts, plus `time.monotonic()` elapsed since. Stamps stay comparable with
  another process's on the same machine to within the steps between their starts.
- two machines' clocks differ (no NTP between a robot PC and a laptop: seconds, or an
  hour of time zone); `RemoteClock` estimates, per source, the offset of its clock from
  this one from the messages themselves, and maps its stamps into this clock.

The offset estimate is the minimum of (receive time - stamp) over a sliding window: the
message that crossed fastest bounds the offset best (a minimum latency filter). Its
error is that fastest crossing (a fraction of a millisecond on a LAN, plus how long the
receiver lets a message wait before taking it in), always on the side that makes a
message look older than it is. A message delayed in transit (queued during a link cut,
delivered late) therefore keeps its real age; a constant offset of any size is removed.

The window is the last `buckets` buckets of `bucket_s` seconds (receive time) that held
a message, each keeping its minimum: O(1) per message, and a silence (a link cut, a
bridge that stopped) does not empty it, so a delayed burst after a long cut is still
judged against the offset from before the cut. When the sender restarts with another
base (its process clock starts from a different wall time), the estimate follows:
- at once if the sender's clock is now ahead of where it was (the offset shrinks);
- else after the sender has sent for `window_s` = buckets * bucket_s seconds (the old
  minimum leaves the window); until then its messages look older than they are by the
  change, which is the safe side (a robot holds its last target, it does not act on one
  it should not).

Pure: no Zenoh; the only clock read is `now()`.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time

import msgspec

_WALL0 = time.time()
_MONO0 = time.monotonic()

BUCKET_S = 0.5  # seconds of receive time per bucket of the minimum latency filter
BUCKETS = 8  # buckets in the window: the estimate forgets an old offset after 4 s


def now() -> float:
    """This process's clock (s since the epoch, like time.time()), for every realtime
    stamp and every realtime staleness or rate decision: the wall clock at start-up plus
    the monotonic time elapsed since, so that a wall-clock step never shows in it."""
    return _WALL0 + (time.monotonic() - _MONO0)


def restamped(msg, stamp: float):
    """A copy of `msg` (a wire message, a dataclass or a NamedTuple with a `stamp`) with
    `stamp` instead of its own."""
    if isinstance(msg, msgspec.Struct):
        return msgspec.structs.replace(msg, stamp=stamp)
    if dataclasses.is_dataclass(msg):
        return dataclasses.replace(msg, stamp=stamp)
    return msg._replace(stamp=stamp)


class RemoteClock:
    """One source's clock as this process sees it (see module docstring).

    `offset` (s) is this clock minus the source's, plus the fastest crossing in the
    window (None before the first message); `to_local(stamp)` is the source's stamp in
    this clock, `to_remote(t)` a time of this clock in the source's."""

    def __init__(self, bucket_s: float = BUCKET_S, buckets: int = BUCKETS) -> None:
        if bucket_s <= 0 or buckets < 1:
            raise ValueError(f"bucket_s {bucket_s} must be > 0 and buckets {buckets} >= 1")
        self.bucket_s = bucket_s
        # (bucket index of receive time, minimum of receive - stamp in it), oldest first
        self._buckets: collections.deque[list] = collections.deque(maxlen=buckets)
        self.offset: float | None = None
        self.samples = 0

    @property
    def window_s(self) -> float:
        """How long the sender must send before a larger offset replaces a smaller one."""
        return self.bucket_s * self._buckets.maxlen

    def observe(self, stamp: float, received: float) -> None:
        """A message stamped `stamp` (the source's clock) taken in at `received` (this
        clock, non-decreasing). Read `received` once the message is in hand: a receive
        time read before it (then a pause, then the drain) would make the offset too
        small, and the minimum keeps it; one read late only adds its lateness."""
        d = received - stamp
        if not math.isfinite(d):
            return
        self.samples += 1
        index = math.floor(received / self.bucket_s)
        buckets = self._buckets
        if buckets and buckets[-1][0] == index:
            if d < buckets[-1][1]:
                buckets[-1][1] = d
                self.offset = min(self.offset, d)
            return
        dropped = buckets[0][1] if len(buckets) == buckets.maxlen else None
        buckets.append([index, d])
        if dropped is not None and dropped <= self.offset:
            self.offset = min(b[1] for b in buckets)  # the minimum left: look again
        else:
            self.offset = d if self.offset is None else min(self.offset, d)

    def to_local(self, stamp: float) -> float:
        return stamp if self.offset is None else stamp + self.offset

    def to_remote(self, t: float) -> float:
        return t if self.offset is None else t - self.offset

    def restamp(self, msg, received: float, into: RemoteClock | None = None):
        """Take in `msg` (from this source) at `received`: a copy stamped in this clock,
        or, with `into`, in the clock of the source `into` watches (say, the robot whose
        joint states the stamp will be compared with, seen from the same process)."""
        self.observe(msg.stamp, received)
        local = self.to_local(msg.stamp)
        return restamped(msg, local if into is None else into.to_remote(local))

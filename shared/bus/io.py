"""What a service reads and writes on the bus: inboxes, outlets, counters, events, health.

Every subscription decodes and validates each sample once (shared.messages); a sample
that fails is dropped, counted as `rejected.<topic>` with its reason, and logged at a
limited rate. Each topic's key and message type come from shared.topics.TOPICS.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from shared.bus.local import LocalBus, LocalPublisher
from shared.messages import Event, Message, MessageError, ServiceHealth
from shared.topics import Topics, topic

log = logging.getLogger(__name__)

class Publisher:
    """One key's Zenoh publisher: a message is encoded once on its way out; bytes (a
    tool's recorded or deliberately broken payload) go as they are."""

    def __init__(self, zenoh_publisher: zenoh.Publisher) -> None:
        self.zenoh = zenoh_publisher

    def put(self, message: Message | bytes) -> None:
        self.zenoh.put(message if isinstance(message, bytes) else message.encode())

    def undeclare(self) -> None:
        self.zenoh.undeclare()


def declare(session, key: str, control: bool = False) -> Publisher | LocalPublisher:
    """A publisher on `key`, on a Zenoh session or an in-process LocalBus (which passes
    the message objects themselves). A 1 kHz control-loop key gets no batching and top
    priority."""
    if isinstance(session, LocalBus):
        return session.declare_publisher(key)
    if control:
        return Publisher(session.declare_publisher(key, express=True,
                                                   priority=zenoh.Priority.REAL_TIME))
    return Publisher(session.declare_publisher(key))


def publisher(session, topics: Topics, name: str) -> Publisher | LocalPublisher:
    """A publisher of topic `name` (shared.topics)."""
    return declare(session, topics.key(name), topic(name).control)


class Outlet:
    """A publisher that knows whether anyone subscribes, so that a 1 kHz loop can skip
    building messages nobody will read (Zenoh matching status, kept by a listener)."""

    def __init__(self, session, topics: Topics, name: str) -> None:
        self.publisher = publisher(session, topics, name)
        raw = getattr(self.publisher, "zenoh", self.publisher)
        self.wanted = bool(raw.matching_status.matching)
        self._listener = raw.declare_matching_listener(self._on_matching)

    def _on_matching(self, status) -> None:
        self.wanted = bool(status.matching)

    def put(self, message: Message | bytes) -> None:
        self.publisher.put(message)


class Tally:
    """A counter with one writer (the loop of the node that owns it), which bumps `n`
    without a lock; its Counters read it."""

    __slots__ = ("n",)

    def __init__(self) -> None:
        self.n = 0


class Counters:
    """Thread-safe named counters (messages received, rejected by reason, ...)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._tallies: dict[str, Tally] = {}
        self.last_error = ""

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def tally(self, name: str) -> Tally:
        """The lock-free part of counter `name`, for a 1 kHz loop that counts every
        message it takes (add() may count the same name too: the two are summed)."""
        with self._lock:
            return self._tallies.setdefault(name, Tally())

    def error(self, name: str, text: str) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + 1
            self.last_error = text[:500]

    def get(self, name: str) -> int:
        with self._lock:
            tally = self._tallies.get(name)
            return self._counts.get(name, 0) + (tally.n if tally is not None else 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            out = dict(self._counts)
            for name, tally in self._tallies.items():
                if tally.n or name in out:
                    out[name] = out.get(name, 0) + tally.n
            return out


class _RateLimitedLog:
    """Logs the first few occurrences of a problem, then one line per `every` seconds."""

    def __init__(self, every: float = 2.0, burst: int = 5) -> None:
        self.every, self.burst = every, burst
        self._seen: dict[str, tuple[int, float]] = {}
        self._lock = threading.Lock()

    def warn(self, logger: logging.Logger, key: str, text: str) -> None:
        now = time.monotonic()
        with self._lock:
            n, last = self._seen.get(key, (0, 0.0))
            n += 1
            show = n <= self.burst or now - last >= self.every
            self._seen[key] = (n, now if show else last)
        if show:
            logger.warning("%s (occurrence %d)", text, n)


_limited = _RateLimitedLog()


def _decoder(key: str, name: str, msg_type: type[Message], counters: Counters,
             logger: logging.Logger) -> Callable[[Any], Any]:
    received, rejected = counters.tally(f"received.{name}"), f"rejected.{name}"

    def decode(sample) -> Any:
        if isinstance(sample, msg_type):  # on the in-process bus: checked when built
            received.n += 1
            return sample
        try:
            if isinstance(sample, Message):
                raise MessageError(f"a {type(sample).__name__}, not a {msg_type.__name__}")
            payload = sample if isinstance(sample, bytes) else sample.payload.to_bytes()
            msg = msg_type.decode(payload)
        except MessageError as exc:
            counters.error(rejected, f"{key}: {exc}")
            _limited.warn(logger, f"reject:{key}", f"rejected message on {key}: {exc}")
            return None
        received.n += 1
        return msg

    return decode


class Inbox:
    """A subscription to one topic that a service's own loop polls (no callback, no
    thread hand-off).

    Samples queue in order (up to `capacity`); every one is decoded when polled, so an
    invalid payload is always dropped, counted as `rejected.<topic>` and logged with its
    reason, even when a realtime loop only wants the newest valid message.
    """

    def __init__(self, session, topics: Topics, name: str,
                 counters: Counters, logger: logging.Logger = log,
                 capacity: int = 4096) -> None:
        key = topics.key(name)
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._type = topic(name).message
        self._decode = _decoder(key, name, self._type, counters, logger)
        # On the in-process bus a put hands its message to this inbox at once: an object
        # of the topic's type is taken as it is (checked when built), anything else
        # decoded (and refused) there, as drain would.
        self._local: list | None = None
        if hasattr(self._sub, "take_all"):
            self._local = []
            self._received = counters.tally(f"received.{name}")
            self._sub.deliver = self._deliver

    def _deliver(self, item: Any) -> None:
        if type(item) is self._type:
            self._received.n += 1
            self._local.append(item)
        elif (msg := self._decode(item)) is not None:
            self._local.append(msg)

    def poll(self) -> Any:
        """The next valid message, or None when nothing is waiting."""
        if self._local is not None:
            return self._local.pop(0) if self._local else None
        while True:
            sample = self._sub.try_recv()
            if sample is None:
                return None
            msg = self._decode(sample)
            if msg is not None:
                return msg

    def drain(self) -> list:
        """Every valid message waiting, oldest first."""
        items = self._local
        if items is not None:  # the in-process bus: what was delivered, at once
            if not items:
                return []
            self._local = []
            return items
        out = []
        while (msg := self.poll()) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        self._sub.undeclare()


class Idle:
    """How a polling loop waits for its next message.

    A thread that sleeps pays tens of microseconds to wake up, and then runs with cold
    caches (a controller tick after a sleep is several times slower). Spinning avoids both
    but costs a core, and a virtual machine whose host caps CPU time may then freeze the
    whole process for ~100 ms, which a realtime loop cannot afford (docs/performance.md).

    spin: always yield-and-look (the fastest: lockstep's choice).
    sleep: always give the CPU back for `sleep_s` between looks.
    hybrid: sleep, except in the windows the loop marks hot (when a message is due),
        where it spins. The realtime default: warm when it matters, idle otherwise.
    """

    MODES = ("auto", "spin", "sleep", "hybrid")

    @staticmethod
    def for_timing(timing: str, wait: str = "auto") -> Idle:
        """`auto` spins in lockstep and is hybrid in realtime."""
        if wait not in Idle.MODES:
            raise ValueError(f"wait = {wait!r}: choose one of {Idle.MODES}")
        if wait == "auto":
            wait = "spin" if timing == "lockstep" else "hybrid"
        return Idle(wait)

    def __init__(self, mode: str, sleep_s: float = 0.0001) -> None:
        self.mode, self.sleep_s = mode, sleep_s

    def __call__(self, hot: bool = False) -> None:
        if self.mode == "spin" or (hot and self.mode == "hybrid"):
            os.sched_yield()
        else:
            time.sleep(self.sleep_s)


class Events:
    """A service's events: logged, and published on its events key (shared.messages.Event).
    For what happens once (a hold, a refusal, a transition), not for every tick."""

    def __init__(self, session, topics: Topics, service: str,
                 logger: logging.Logger) -> None:
        self.service, self.log = service, logger
        self._pub = declare(session, topics.events(service))

    def emit(self, stamp: float, code: str, severity: str, detail: str) -> None:
        self.log.log(logging.INFO if severity == "info" else logging.WARNING, "%s: %s",
                     code, detail)
        self._pub.put(Event(stamp=max(stamp, 0.0), source=self.service, code=code,
                            severity=severity, detail=detail[:512]))


class Periodic:
    """Publishes the message `make()` returns on topic `name` about every `period_s` (a
    robot's RobotInfo): for what a late joiner must learn without asking."""

    def __init__(self, session, topics: Topics, name: str,
                 period_s: float = 1.0) -> None:
        self._pub = publisher(session, topics, name)
        self.period_s = period_s
        self._last = -math.inf

    def maybe_publish(self, make: Callable[[], Message]) -> None:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            self._pub.put(make())


class Health:
    """Publishes a service's counters on its health key about once a second, and its
    liveliness token (`alive/<service>`) from `announce()` or its first report on: a peer
    that waits for the token then finds the service built and subscribed, not half-way
    through its constructor."""

    def __init__(self, session, topics: Topics, service: str,
                 counters: Counters, period_s: float = 1.0) -> None:
        self.service, self.counters, self.period_s = service, counters, period_s
        self._session, self._alive_key = session, topics.alive(service)
        self._pub = declare(session, topics.health(service))
        self._token = None
        self._last = 0.0

    def announce(self) -> None:
        if self._token is None:
            self._token = self._session.liveliness().declare_token(self._alive_key)

    def maybe_publish(self, stamp: float, force: bool = False) -> None:
        self.announce()
        now = time.monotonic()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        self.publish(stamp)

    def publish(self, stamp: float) -> None:
        # Every counter that fits in a health message (thousands), the rest counted.
        self.announce()
        msg = ServiceHealth(stamp=max(stamp, 0.0), service=self.service,
                            counters=ServiceHealth.SCHEMA["counters"].fitting(
                                self.counters.snapshot()),
                            last_error=self.counters.last_error)
        self._pub.put(msg)

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None

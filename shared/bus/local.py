"""The in-process bus: nodes of the cell in one process, messages passed as objects.

A LocalBus stands where a zenoh.Session does, for the part of it the node runtime uses:
publishers, polled subscribers, matching status and liveliness tokens. A message put on a
key is handed to every subscriber of that key as the object itself, in the order it was
put, before `put` returns: no encoding, no copy (messages are frozen, their arrays
read-only) and no thread, so a cell on it runs in a deterministic order. Bytes put on it
(a tool's recorded or deliberately broken payload) are decoded by the inbox that takes
them, as over Zenoh, so a bad one is still refused and counted.

Keys are matched exactly, or by a subscription ending in `/**` (everything under it).
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import Any


class _Matching:
    def __init__(self, matching: bool) -> None:
        self.matching = matching


class LocalSubscriber:
    """A polled subscription: `try_recv()` gives the next object put on its key, or None."""

    def __init__(self, bus: LocalBus, key: str) -> None:
        self.key, self._bus = key, bus
        self._queue: collections.deque[Any] = collections.deque()
        self.deliver = self._queue.append

    def try_recv(self) -> Any:
        return self._queue.popleft() if self._queue else None

    def take_all(self) -> list:
        """Everything waiting, oldest first."""
        if not self._queue:
            return []
        items = list(self._queue)
        self._queue.clear()
        return items

    def undeclare(self) -> None:
        self._bus._remove(self)


class LocalPublisher:
    """Puts objects on one key; knows whether anyone subscribes to it."""

    def __init__(self, bus: LocalBus, key: str) -> None:
        self.key, self._bus = key, bus
        self._listeners: list[Callable[[_Matching], None]] = []
        self._seen: tuple[int, tuple[LocalSubscriber, ...]] = (-1, ())  # (bus version, subs)

    def put(self, message: Any) -> None:
        version, subscribers = self._seen
        if version != self._bus.version:  # a subscription came or went since the last put
            subscribers = self._bus._subscribers(self.key)
            self._seen = (self._bus.version, subscribers)
        for subscriber in subscribers:
            subscriber.deliver(message)

    @property
    def matching_status(self) -> _Matching:
        return _Matching(bool(self._bus._subscribers(self.key)))

    def declare_matching_listener(self, callback: Callable[[_Matching], None]):
        self._listeners.append(callback)
        if self not in self._bus._publishers:  # told once of each change, however many
            self._bus._publishers.append(self)
        return self

    def _notify(self) -> None:
        status = self.matching_status
        for callback in self._listeners:
            callback(status)

    def undeclare(self) -> None:
        self._listeners.clear()


class _Token:
    def __init__(self, tokens: set[str], key: str) -> None:
        self._tokens, self.key = tokens, key
        tokens.add(key)

    def undeclare(self) -> None:
        self._tokens.discard(self.key)


class LocalBus:
    """The session-like object the nodes of an in-process cell share (module docstring)."""

    def __init__(self) -> None:
        self._exact: dict[str, list[LocalSubscriber]] = {}
        self._under: list[LocalSubscriber] = []  # subscriptions ending in /**
        self._publishers: list[LocalPublisher] = []  # those listening for matching
        self._cache: dict[str, tuple[LocalSubscriber, ...]] = {}
        self.version = 0  # of the subscriptions: a publisher keeps its subscribers until it moves
        self.tokens: set[str] = set()

    def declare_publisher(self, key: str, **_qos: Any) -> LocalPublisher:
        return LocalPublisher(self, key)

    def declare_subscriber(self, key: str, _handler: Any = None) -> LocalSubscriber:
        subscriber = LocalSubscriber(self, key)
        if key.endswith("/**"):
            self._under.append(subscriber)
        else:
            self._exact.setdefault(key, []).append(subscriber)
        self._changed()
        return subscriber

    def liveliness(self) -> LocalBus:
        return self

    def declare_token(self, key: str) -> _Token:
        return _Token(self.tokens, key)

    def close(self) -> None:
        self._exact.clear()
        self._under.clear()
        self._changed()

    # --- delivery ------------------------------------------------------------------------

    def _subscribers(self, key: str) -> tuple[LocalSubscriber, ...]:
        found = self._cache.get(key)
        if found is None:
            found = self._cache[key] = tuple(self._exact.get(key, ())) + tuple(
                s for s in self._under if key.startswith(s.key[:-2]))
        return found

    def _remove(self, subscriber: LocalSubscriber) -> None:
        for group in (self._exact.get(subscriber.key, []), self._under):
            if subscriber in group:
                group.remove(subscriber)
        self._changed()

    def _changed(self) -> None:
        self._cache.clear()
        self.version += 1
        for publisher in self._publishers:
            publisher._notify()

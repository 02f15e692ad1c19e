"""What every service publishes: its events, and its health (counters, last error) about once a
second."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import msgspec

from shared.messages.fields import STAMP, Count, MessageError, Text, _Spec
from shared.messages.schema import Message

# A service's health may carry any number of counters (one per reason a bad input was
# refused, ...): its own, generous, bound (about 14 000 counters of 64 ASCII characters).
HEALTH_MAX_BYTES = 1024 * 1024
COUNTER_NAME_MAX = 64


@dataclass(frozen=True)
class Counters(_Spec):
    """A map of counter names (at most COUNTER_NAME_MAX characters) to non-negative
    integers (service health). As many counters as fit in `max_bytes` of msgpack; on the
    wire the message's own size limit (MAX_BYTES) bounds them."""

    max_bytes: int = HEALTH_MAX_BYTES - 4096  # the rest of a health message fits in 4 KiB

    def check(self, name: str, v: Any) -> dict[str, int]:
        if not isinstance(v, dict):
            raise MessageError(f"{name}: expected a map of counters, got {type(v).__name__}")
        out = {}
        size = 5  # an upper bound of the encoded size: the map's header, then per counter
        for key, count in v.items():
            if not isinstance(key, str) or len(key) > COUNTER_NAME_MAX:
                raise MessageError(f"{name}: counter names must be strings of at most "
                                   f"{COUNTER_NAME_MAX} characters, got {key!r:.80}")
            out[str(key)] = Count().check(f"{name}.{key}", count)
            size += _counter_bytes(key)
        if size > self.max_bytes:
            raise MessageError(f"{name}: {len(out)} counters take up to {size} bytes, more "
                               f"than the {self.max_bytes} a health message carries")
        return out

    def fitting(self, v: dict[str, int], left_out: str = "health.counters_left_out"
                ) -> dict[str, int]:
        """The counters of `v` this field takes, first come first: the others (too many,
        or a name too long) are only counted, as `left_out`, so that a service's health
        is always published."""
        out: dict[str, int] = {}
        size = 5 + _counter_bytes(left_out)
        dropped = 0
        for key, count in v.items():
            if isinstance(key, str) and len(key) <= COUNTER_NAME_MAX and key != left_out:
                size += _counter_bytes(key)
                if size <= self.max_bytes:
                    out[key] = count
                    continue
            dropped += 1
        if dropped:
            out[left_out] = dropped
        return out

    def wire_type(self) -> Any:
        key = Annotated[str, msgspec.Meta(max_length=COUNTER_NAME_MAX)]
        return dict[key, Count().wire_type()]


def _counter_bytes(key: str) -> int:
    """At most how many msgpack bytes one counter takes: its name (a str16 header and
    UTF-8), a uint64."""
    return 3 + len(key.encode("utf-8", "surrogatepass")) + 9


SEVERITIES = ("info", "warning", "error")


class Event(Message):
    """Something a service reports once, not every tick: a watchdog hold or release, a
    refused target, limit clipping. code is a stable machine-readable name
    ("watchdog_hold"); source is the reporting service."""

    stamp: float
    source: str
    code: str
    severity: str
    detail: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "source": Text(64), "code": Text(64),
        "severity": Text(16, SEVERITIES), "detail": Text(512),
    }


class ServiceHealth(Message):
    """A service's counters (received, rejected by reason, ...) and its last error, ~1 Hz.
    Any number of counters that fit in HEALTH_MAX_BYTES."""

    stamp: float
    service: str
    counters: dict
    last_error: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "service": Text(64), "counters": Counters(), "last_error": Text(512),
    }
    MAX_BYTES = HEALTH_MAX_BYTES

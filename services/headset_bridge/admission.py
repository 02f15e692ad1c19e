"""Who the bridge hears: the one paired headset, the flood guard, refusals counted.

Identities are proved before this (a key over UDP, udp.py; a page token, web.py). Of the
paired, one headset at a time is heard: the first, until it leaves; a silent one is
tracking lost, never a reason to listen to another. Every peer is rate-limited before its
messages are decoded. Anything refused is counted by reason (`rejected.<reason>`, the
text in the health report) and logged at most once a second per reason.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from services.headset_bridge.webxr import encode_to_page
from shared.bus import Counters
from shared.capture import CaptureWriter

REJECT_LOG_PERIOD_S = 1.0


@dataclass(frozen=True)
class PairingParams:
    """rate_hz, burst: the most messages a peer may send per second (a Quest sends at most
    90 frames per second per hand, plus a few control messages), and in one burst."""

    rate_hz: float = 250.0
    burst: float = 60.0


class HeadsetPairing:
    """The one headset the bridge listens to: the first paired client heard owns the
    stream until it leaves (its page or connection closes, its session ends). A headset
    that falls silent keeps its place: silence is lost tracking, never a reason to listen
    to whoever sends next. Identities are proved before this (a key, a page token)."""

    def __init__(self) -> None:
        self.peer: str | None = None

    def admit(self, peer: str) -> bool:
        if self.peer is None:
            self.peer = peer
        return peer == self.peer

    def release(self, peer: str) -> bool:
        """The peer left; True if it was the paired one."""
        if peer == self.peer:
            self.peer = None
            return True
        return False


class FloodGuard:
    """A token bucket per peer: messages beyond the rate are refused before decoding."""

    def __init__(self, params: PairingParams = PairingParams(), max_peers: int = 64) -> None:
        self.params = params
        self.max_peers = max_peers
        self._buckets: dict[str, tuple[float, float]] = {}

    def allow(self, peer: str, now: float) -> bool:
        tokens, last = self._buckets.get(peer, (self.params.burst, now))
        tokens = min(self.params.burst, tokens + (now - last) * self.params.rate_hz)
        if len(self._buckets) >= self.max_peers and peer not in self._buckets:
            # A spray of source addresses: forget the quietest, never grow without bound.
            self._buckets.pop(min(self._buckets, key=lambda k: self._buckets[k][1]))
        if tokens < 1.0:
            self._buckets[peer] = (tokens, now)
            return False
        self._buckets[peer] = (tokens - 1.0, now)
        return True


class Refusals:
    """Counts a refused message by reason, and logs at most one per reason a second."""

    def __init__(self, counters: Counters, log: logging.Logger) -> None:
        self.counters, self.log = counters, log
        self._logged: dict[str, float] = {}

    def __call__(self, reason: str, peer: str, text: str) -> None:
        name = f"rejected.{reason}"
        self.counters.error(name, f"{peer}: {text}")
        now = time.monotonic()
        if now - self._logged.get(reason, -float("inf")) >= REJECT_LOG_PERIOD_S:
            self._logged[reason] = now
            self.log.warning("refused a message from %s (%s, %d so far): %s", peer, reason,
                             self.counters.get(name), text)


@dataclass(frozen=True, eq=False)
class Admission:
    """What every part that takes in headset messages shares: the counters and the log,
    the refusals, the flood guard, the pairing of the one headset heard, the capture of
    what arrives (None: no capture) and the bridge's events (code, severity, detail)."""

    counters: Counters
    log: logging.Logger
    refuse: Refusals
    flood: FloodGuard
    pairing: HeadsetPairing
    capture: CaptureWriter | None
    emit: Callable[[str, str, str], None]


class Listening:
    """The headset heard and the client it came through (None: our UDP protocol).
    `generation` counts the headsets admitted: what was shown to an earlier one is to be
    shown again."""

    def __init__(self, admission: Admission) -> None:
        self.admission = admission
        self._client, self._peer = None, None  # the client admitted, and its peer
        self.generation = 0

    @property
    def client(self):
        """The client of the paired headset (None: our UDP protocol, or none paired). A
        pairing that passed to another headset (a UDP headset paired with the code while
        a page was heard) or was released leaves no client: nothing is sent to the page
        as if it were still the one heard."""
        return self._client if self.admission.pairing.peer == self._peer else None

    def admit(self, client, peer: str) -> bool:
        """Is `peer` the headset this bridge listens to? The first good one is paired."""
        pairing = self.admission.pairing
        before = pairing.peer
        if not pairing.admit(peer):
            self.admission.refuse("second_client", peer, f"{before} is the paired headset")
            if client is not None and client.can_preview:
                client.refuse(peer, encode_to_page(
                    "refused", reason=f"another headset ({before}) is connected"))
            return False
        if peer != before:
            self._client, self._peer = client, peer
            self.admission.emit("headset_paired", "info", f"listening to {peer}")
            self.generation += 1
        return True

"""Our UDP protocol's endpoint: the socket, pairing, and what a datagram must pass.

Over UDP the bridge takes only frames sealed with the key of a paired headset
(shared/pairing.py, docs/headset-protocol.md), paired once with the one-time code it
logs; a pairing request is answered here. Each source is rate-limited before anything is
decoded. A capture gets every datagram as it arrived: a flood's as sent, a sealed one as
its payload (a replay needs no key). Previews go back to the headset that sent the last
good frame, sealed with its key so that it can tell ours.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

from services.headset_bridge.admission import REJECT_LOG_PERIOD_S, Admission
from shared import messages as m
from shared.geometry import pose_to_matrix
from shared.headset import (
    HandFrame,
    HeadsetError,
    PreviewFrame,
    decode_hand,
    encode_preview,
    is_bye,
    robot_to_headset,
)
from shared.pairing import (
    PAIR_REQUEST_MAGIC,
    PREVIEW_MAGIC,
    CodeWindow,
    PairingError,
    PairingStore,
    Sealer,
    default_store_dir,
    show_code,
)
from shared.ports import bind as bind_port

# Refusals counted by the pairing's reason: a stranger, a forgery, a datagram sent again,
# a bad pairing request.
PAIRING_COUNTERS = {"unpaired": "unpaired", "unknown_key": "unpaired", "bad_tag": "forged",
                    "replayed": "replayed", "malformed": "unpaired", "bad_code": "pairing",
                    "no_code": "pairing"}
MAX_BYE_BYTES = 32  # a "bye" is a few bytes: a hand frame is not unpacked twice


def default_pairing_file() -> Path:
    return default_store_dir() / "pairing.json"


class UdpEndpoint:
    """The bridge's headset UDP port. `take` empties the socket into a queue and takes
    from it; `open` passes one datagram through the flood guard, the pairing and the
    decoder."""

    def __init__(self, address: tuple[str, int], pairing_file: Path | None,
                 admission: Admission) -> None:
        self.admission = admission
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind_port(self.sock, address, "the bridge's headset UDP port")
        self.sock.setblocking(False)
        self.pairs = PairingStore(pairing_file or default_pairing_file())
        self.code: CodeWindow | None = None
        self._last_pair: tuple[bytes, bytes] = (b"", b"")  # (request, our answer)
        self._sealers: dict[str, Sealer] = {}  # previews back to keyed headsets
        self._logged_failure: dict[str, float] = {}
        self._queued: list[tuple[bytes, tuple]] = []
        self.taken = 0  # datagrams taken from the queue so far
        self.headset_addr: tuple[str, int] | None = None  # where the last good frame came from
        self.anchor = None  # and its anchor (Unity), for the previews

    def announce_pairing(self, pair: bool) -> None:
        """Log how to pair: a one-time code if asked or if no headset is paired yet."""
        log = self.admission.log
        names = sorted(c.name for c in self.pairs.clients.values())
        if names:
            log.info("paired headsets (UDP): %s (store %s)", ", ".join(names), self.pairs.path)
        if pair or not names:
            self.code = CodeWindow(time.monotonic())
            log.warning("PAIRING CODE %s: pair a headset of our UDP protocol with it "
                        "within 10 minutes (`handover pair --code %s --bridge "
                        "HOST:PORT`); it works once", show_code(self.code.code),
                        show_code(self.code.code))

    # --- taking datagrams in ---------------------------------------------------------------

    def take_in(self) -> int:
        """Move what the socket holds into the queue; the queue's length."""
        while True:
            try:
                self._queued.append(self.sock.recvfrom(65536))
            except BlockingIOError:
                return len(self._queued)

    @property
    def queued(self) -> int:
        """Datagrams taken in, not yet taken."""
        return len(self._queued)

    def take(self, count: int | None = None) -> list[tuple[bytes, tuple]]:
        """The datagrams waiting (the first `count` of them, if given), with their senders."""
        self.take_in()
        n = len(self._queued) if count is None else min(count, len(self._queued))
        queued, self._queued = self._queued[:n], self._queued[n:]
        self.taken += len(queued)
        return queued

    def open(self, data: bytes, addr: tuple, now: float) -> tuple[str, HandFrame | None] | None:
        """(the paired headset's name as a peer, its hand frame) of a good datagram, (the
        peer, None) for its "bye"; None for anything refused (counted) or answered (a
        pairing request)."""
        a = self.admission
        source = f"udp:{addr[0]}:{addr[1]}"
        if not a.flood.allow(source, now):
            self._capture(now, data)
            a.refuse("flood", source, "more messages than a headset sends")
            return None
        try:
            peer, data = self._authenticate(data, addr, now)
        except PairingError as exc:
            # Not captured: not the headset's stream (a replay seals what it sends).
            a.refuse(PAIRING_COUNTERS[exc.reason], source, str(exc))
            return None
        self._capture(now, data)  # what was sealed: a replay needs no key
        if peer is None:
            return None  # a pairing, answered
        if len(data) <= MAX_BYE_BYTES and is_bye(data):
            return peer, None
        try:
            return peer, decode_hand(data)
        except HeadsetError as exc:
            a.refuse("headset", peer, str(exc))
            return None

    def heard(self, addr: tuple[str, int], anchor) -> None:
        """A good frame of the paired headset came from addr: previews go there."""
        self.headset_addr, self.anchor = addr, anchor

    def _capture(self, now: float, data: bytes) -> None:
        if self.admission.capture is not None:
            self.admission.capture.write(now, data)

    def _authenticate(self, data: bytes, addr: tuple, now: float) -> tuple[str | None, bytes]:
        """(the paired headset's name as a peer, the payload) of a sealed datagram; a
        pairing request is answered ((None, b"")); PairingError otherwise."""
        if data[:4] == PAIR_REQUEST_MAGIC:
            self._pair(data, addr, now)
            return None, b""
        client, payload = self.pairs.open(data)
        return f"udp:{client.name}", payload

    def _pair(self, data: bytes, addr: tuple, now: float) -> None:
        if data == self._last_pair[0]:  # our answer was lost: the same answer again
            self.send(self._last_pair[1], addr, "pairing")
            return
        if self.code is None:
            raise PairingError("no_code", "a pairing request, but no pairing code is open "
                                          "(start the bridge with --pair to show one)")
        name, key, reply = self.code.accept(data, now)
        self.pairs.add(name, key)
        self._sealers.pop(f"udp:{name}", None)
        self._last_pair = (data, reply)
        self.send(reply, addr, "pairing")
        # Pairing a headset is how a person hands the stream to it.
        pairing = self.admission.pairing
        pairing.release(pairing.peer or "")
        pairing.admit(f"udp:{name}")
        self.admission.counters.add("paired")
        self.admission.emit("headset_paired", "info", f"paired headset {name!r} from "
                                                      f"{addr[0]}; the code is used")

    # --- sending ---------------------------------------------------------------------------

    def send_preview(self, p: m.GraspPreview, seq: int) -> None:
        """The grasp preview, in the headset's frame, to the headset last heard."""
        frame = PreviewFrame(
            seq=seq, t=p.stamp,
            grasp_pose=robot_to_headset(self.anchor, pose_to_matrix(p.grasp_pose)),
            heading_pose=robot_to_headset(self.anchor, pose_to_matrix(p.heading_pose)),
            alpha=p.alpha, tracking=p.tracking)
        data = encode_preview(frame)
        sealer = self._preview_sealer()
        self.send(data if sealer is None else sealer.seal(data), self.headset_addr,
                  "preview")

    def send(self, data: bytes, addr: tuple, what: str) -> None:
        """A datagram to the headset. The network may be down (a cut link, Wi-Fi gone:
        ENETUNREACH, EHOSTUNREACH, a full buffer): counted by what was not sent, logged at
        most once a second, never the bridge's end; the headset sees the next one."""
        try:
            self.sock.sendto(data, addr)
        except OSError as exc:
            counters = self.admission.counters
            name = f"send_failed.{what}"
            counters.add(name)
            now = time.monotonic()
            if now - self._logged_failure.get(name, -float("inf")) >= REJECT_LOG_PERIOD_S:
                self._logged_failure[name] = now
                self.admission.log.warning("could not send a %s to %s:%d (%s; %d so far)",
                                           what, addr[0], addr[1], exc.strerror or exc,
                                           counters.get(name))

    def _preview_sealer(self) -> Sealer | None:
        """Previews to a keyed headset are sealed with its key, so it can tell ours."""
        peer = self.admission.pairing.peer
        if peer is None or not peer.startswith("udp:"):
            return None
        if peer not in self._sealers:
            name = peer[4:]
            key = next((c.key for c in self.pairs.clients.values() if c.name == name), None)
            if key is None:
                return None
            self._sealers[peer] = Sealer(key, magic=PREVIEW_MAGIC)
        return self._sealers[peer]

    def close(self) -> None:
        self.sock.close()

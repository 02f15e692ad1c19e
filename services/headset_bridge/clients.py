"""Headset clients beside our own UDP protocol: the WebXR page and Hand Tracking Streamer.

Each client is a transport and its codec, polled by the bridge's loop: `poll()` returns
what arrived since the last call as Arrivals (a peer name and either a decoded message or
the reason it was refused). Nothing here decides what a hand means; the bridge pairs one
headset, converts its hands with the calibration anchor, and feeds its core.
"""

from __future__ import annotations

import logging
import socket
from dataclasses import dataclass

from services.headset_bridge import hts
from services.headset_bridge.web import PageServer, WebConfig
from services.headset_bridge.webxr import PageError, decode_page_message
from shared.ports import bind as bind_port

MAX_HTS_DATAGRAM = 4096


@dataclass(frozen=True)
class Arrival:
    """peer: who sent it ("web:3", "hts-udp:10.0.0.5:51000", ...). message: a decoded
    message, None with `closed` when the peer went away; error: why it was refused."""

    peer: str
    message: object = None
    error: str = ""
    closed: bool = False
    reason: str = ""  # the counter of a refusal, when it is not the client's kind


class WebClient:
    """The WebXR page over its WebSocket (services/headset_bridge/web.py)."""

    kind = "web"
    can_preview = True

    def __init__(self, config: WebConfig, log: logging.Logger) -> None:
        self.server = PageServer(config, log)
        self.server.start()
        self.address = f"{self.server.scheme}://{config.host}:{config.port}/" \
                       f"?token={config.token}"

    def poll(self, limit: int = 512) -> list[Arrival]:
        out = []
        while self.server.refused:
            out.append(Arrival("web:unpaired", error=self.server.refused.pop(0),
                               reason="unpaired"))
        while len(out) < limit and not self.server.inbox.empty():
            client, data = self.server.inbox.get_nowait()
            peer = f"web:{client}"
            if data is None:
                out.append(Arrival(peer, closed=True))
            elif isinstance(data, str):
                out.append(Arrival(peer, error="text message: the page sends binary msgpack"))
            else:
                try:
                    out.append(Arrival(peer, decode_page_message(data)))
                except PageError as exc:
                    out.append(Arrival(peer, error=str(exc)))
        return out

    def send(self, peer: str, data: bytes) -> None:
        self.server.send(int(peer.split(":")[1]), data)

    def refuse(self, peer: str, data: bytes) -> None:
        """Tell a second page why it is not heard, and close it."""
        self.send(peer, data)
        self.server.disconnect(int(peer.split(":")[1]))

    @property
    def dropped(self) -> int:
        return self.server.dropped

    def close(self) -> None:
        self.server.stop()


class HtsClient:
    """Hand Tracking Streamer: datagrams on a UDP port (Wi-Fi), and one TCP connection at a
    time on a TCP port (USB: `adb reverse tcp:8000 tcp:8000`; the app connects)."""

    kind = "hts"
    can_preview = False  # HTS only sends

    def __init__(self, udp: tuple[str, int] | None, tcp: tuple[str, int] | None,
                 log: logging.Logger, udp_from: str | None = None) -> None:
        self.log = log
        self.udp_from = udp_from  # HTS cannot sign its frames: at least pin the sender
        self.udp = self.tcp = None
        if udp is not None:
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            bind_port(self.udp, udp, "the bridge's HTS UDP port")
            self.udp.setblocking(False)
        if tcp is not None:
            self.tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            bind_port(self.tcp, tcp, "the bridge's HTS TCP port")
            self.tcp.listen(2)
            self.tcp.setblocking(False)
        self.connection: socket.socket | None = None
        self.connection_peer = ""
        self.stream = hts.HtsStream()
        self.address = ", ".join(f"{name} {a[0]}:{a[1]}" for name, a in
                                 (("udp", udp), ("tcp", tcp)) if a is not None)

    def poll(self, limit: int = 512) -> list[Arrival]:
        out: list[Arrival] = []
        self._accept(out)
        self._read_udp(out, limit)
        self._read_tcp(out, limit)
        return out

    def _accept(self, out: list[Arrival]) -> None:
        if self.tcp is None:
            return
        try:
            conn, addr = self.tcp.accept()
        except BlockingIOError:
            return
        peer = f"hts-tcp:{addr[0]}:{addr[1]}"
        if self.connection is not None:
            conn.close()  # one streamer at a time
            out.append(Arrival(peer, error=f"a second TCP connection while "
                                           f"{self.connection_peer} streams", closed=True))
            return
        conn.setblocking(False)
        self.connection, self.connection_peer = conn, peer
        self.stream = hts.HtsStream()
        self.log.info("HTS connected over TCP from %s:%d", *addr)

    def _read_udp(self, out: list[Arrival], limit: int) -> None:
        while self.udp is not None and len(out) < limit:
            try:
                data, addr = self.udp.recvfrom(65536)
            except BlockingIOError:
                return
            # The app's address, not its port: a restarted app is the same headset.
            peer = f"hts-udp:{addr[0]}"
            if self.udp_from is not None and addr[0] != self.udp_from:
                out.append(Arrival(peer, error=f"HTS datagram from {addr[0]}, not from "
                                               f"{self.udp_from} (--hts-from)",
                                   reason="unpaired"))
                continue
            try:
                hands = hts.parse_datagram(data)
            except hts.HtsError as exc:
                out.append(Arrival(peer, error=str(exc)))
                continue
            out.extend(Arrival(peer, hand) for hand in hands)

    def _read_tcp(self, out: list[Arrival], limit: int) -> None:
        while self.connection is not None and len(out) < limit:
            try:
                data = self.connection.recv(65536)
            except BlockingIOError:
                return
            except OSError as exc:
                data = b""
                self.log.warning("HTS TCP connection failed: %s", exc)
            if not data:
                self.connection.close()
                out.append(Arrival(self.connection_peer, closed=True))
                self.log.info("HTS disconnected (%s)", self.connection_peer)
                self.connection = None
                return
            for item in self.stream.feed(data):
                if isinstance(item, hts.HtsError):
                    out.append(Arrival(self.connection_peer, error=str(item)))
                else:
                    out.append(Arrival(self.connection_peer, item))

    def close(self) -> None:
        for s in (self.connection, self.udp, self.tcp):
            if s is not None:
                s.close()

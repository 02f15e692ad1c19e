"""A port already taken, said plainly: which port, what it was for, and who holds it.

Binding a port that another process holds fails with EADDRINUSE, which Python reports as
"[Errno 98] Address already in use" deep in a traceback. Here it becomes PortInUse, whose
text is one line a person can act on:

    the bridge's headset UDP port 127.0.0.1:5005 is in use by pid 1234 (python -m ...)

The holder comes from Linux's /proc: the socket's inode from /proc/net/{tcp,udp}{,6}, the
process whose file descriptors include that socket, and its command line. A process of
another user (whose descriptors cannot be read) or a system without /proc leaves the
holder unknown; the message then names the port alone.
"""

from __future__ import annotations

import errno
import ipaddress
import os
import socket
import struct
from collections.abc import Iterable
from pathlib import Path

PROC = Path("/proc")
# The transport each Zenoh locator's protocol binds.
_TRANSPORT = {"tcp": "tcp", "tls": "tcp", "ws": "tcp", "udp": "udp", "quic": "udp"}
_TCP_LISTEN = "0A"
_CMDLINE_MAX = 160


class PortInUse(OSError):
    """A port another process holds (errno EADDRINUSE). `what` says what the port is for
    ("the bridge's headset UDP port"); `holder` is who holds it ("pid 1234 (python ...)")
    or None when that cannot be found."""

    def __init__(self, proto: str, host: str, port: int, what: str,
                 holder: str | None = None) -> None:
        self.proto, self.host, self.port, self.what = proto, host, port, what
        self.holder = holder if holder is not None else port_holder(proto, port, host)
        by = f" by {self.holder}" if self.holder else ""
        super().__init__(errno.EADDRINUSE, f"{what} {_hostport(host, port)} is in use{by}")

    def __str__(self) -> str:
        return self.strerror


def port_holder(proto: str, port: int, host: str | None = None) -> str | None:
    """Who holds local `port` ("tcp" or "udp"; on `host`, or any address): "pid N
    (command line)", or None if no socket holds it or its process cannot be seen. A TCP
    port's listener is preferred to its connections."""
    inodes = _socket_inodes(proto, port, host)
    for inode in inodes:
        pid = _pid_of_socket(inode)
        if pid is not None:
            return f"pid {pid} ({_cmdline(pid)})"
    return None


def bind(sock: socket.socket, address: tuple[str, int], what: str) -> None:
    """`sock.bind(address)`; a port in use raises PortInUse naming `what` and the holder."""
    try:
        sock.bind(address)
    except OSError as exc:
        if exc.errno != errno.EADDRINUSE:
            raise
        proto = "udp" if sock.type == socket.SOCK_DGRAM else "tcp"
        raise PortInUse(proto, address[0], address[1], what) from None


def bind_udp(address: tuple[str, int], what: str) -> socket.socket:
    """A UDP socket bound to `address` (IPv4); a port in use raises PortInUse."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        bind(sock, address, what)
    except BaseException:
        sock.close()
        raise
    return sock


def in_use(exc: BaseException | None, proto: str, address: tuple[str, int], what: str
           ) -> PortInUse | None:
    """The PortInUse that `exc` (raised by a library that bound `address`) means, or None
    when it is about something else."""
    if isinstance(exc, PortInUse):
        return exc
    if isinstance(exc, OSError) and exc.errno == errno.EADDRINUSE:
        return PortInUse(proto, address[0], address[1], what)
    return None


def endpoint_in_use(error_text: str, endpoints: Iterable[str], what: str
                    ) -> PortInUse | None:
    """The PortInUse that a Zenoh error means, or None: Zenoh reports a taken listen port
    as text (".. bound to tcp/127.0.0.1:7447: .. Address already in use (os error 98)"),
    which names the endpoint. `what` is completed with the transport ("the Zenoh
    router's listen port" -> "the Zenoh router's TCP listen port")."""
    if "os error 98" not in error_text and "address already in use" not in error_text.lower():
        return None
    for endpoint in endpoints:
        parsed = _parse_endpoint(endpoint)
        if parsed is not None and _locator(endpoint) in error_text:
            proto, host, port = parsed
            return PortInUse(proto, host, port, _with_transport(what, proto))
    for word in error_text.replace(",", " ").split():  # an endpoint from a Zenoh file
        parsed = _parse_endpoint(word.rstrip(":.;]"))
        if parsed is not None:
            proto, host, port = parsed
            return PortInUse(proto, host, port, _with_transport(what, proto))
    return None


# --- /proc --------------------------------------------------------------------------------


def _socket_inodes(proto: str, port: int, host: str | None) -> list[int]:
    """Inodes of the sockets bound to local `port`, listeners first."""
    wanted = _addresses(host)
    first: list[int] = []
    rest: list[int] = []
    for table in (proto, proto + "6"):
        try:
            lines = (PROC / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) < 10:
                continue
            addr_hex, _, port_hex = fields[1].partition(":")
            inode = int(fields[9])
            if int(port_hex, 16) != port or inode == 0:
                continue
            address = _proc_address(addr_hex)
            if wanted and address is not None and not address.is_unspecified \
                    and address not in wanted:
                continue
            (first if proto == "udp" or fields[3] == _TCP_LISTEN else rest).append(inode)
    return first + rest


def _pid_of_socket(inode: int) -> int | None:
    target = f"socket:[{inode}]"
    try:
        pids = sorted(int(p.name) for p in PROC.iterdir() if p.name.isdigit())
    except OSError:
        return None
    for pid in pids:
        try:
            fds = os.scandir(PROC / str(pid) / "fd")
        except OSError:  # another user's process, or gone
            continue
        with fds:
            for fd in fds:
                try:
                    if os.readlink(fd.path) == target:
                        return pid
                except OSError:
                    continue
    return None


def _cmdline(pid: int) -> str:
    try:
        argv = (PROC / str(pid) / "cmdline").read_bytes().rstrip(b"\0").split(b"\0")
    except OSError:
        return "?"
    words = [a.decode(errors="replace") for a in argv if a]
    if not words:
        return "?"
    words[0] = os.path.basename(words[0])  # "python", not where it is installed
    text = " ".join(words)
    return text if len(text) <= _CMDLINE_MAX else text[:_CMDLINE_MAX - 3] + "..."


def _proc_address(hex_text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    """An address as /proc/net writes it: 32-bit words in the host's byte order."""
    try:
        words = [int(hex_text[i:i + 8], 16) for i in range(0, len(hex_text), 8)]
        raw = b"".join(struct.pack("=I", w) for w in words)
        address = ipaddress.ip_address(raw)
    except (ValueError, struct.error):
        return None
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        return address.ipv4_mapped
    return address


def _addresses(host: str | None) -> set:
    """The addresses `host` names; empty (any address) for a wildcard or an unknown name."""
    if not host:
        return set()
    try:
        address = ipaddress.ip_address(host.strip("[]"))
        return set() if address.is_unspecified else {address}
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return set()
    return {ipaddress.ip_address(info[4][0].split("%")[0]) for info in infos}


# --- Zenoh locators -----------------------------------------------------------------------


def _locator(endpoint: str) -> str:
    """An endpoint without its metadata and config ("tcp/host:port#iface=lo" -> ...)."""
    return endpoint.split("?", 1)[0].split("#", 1)[0]


def _parse_endpoint(endpoint: str) -> tuple[str, str, int] | None:
    """("tcp", host, port) for a Zenoh endpoint that binds a port, or None."""
    proto, sep, address = _locator(endpoint).partition("/")
    transport = _TRANSPORT.get(proto.lower())
    if not sep or transport is None:
        return None
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return None
    return transport, host.strip("[]"), int(port)


def _with_transport(what: str, proto: str) -> str:
    name = proto.upper()
    if what.endswith(" listen port"):
        return f"{what[:-len(' listen port')]} {name} listen port"
    if what.endswith(" port"):
        return f"{what[:-len(' port')]} {name} port"
    return f"{what} ({name})"


def _hostport(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def is_loopback(host: str) -> bool:
    """Is `host` this machine only (localhost, 127.0.0.0/8, ::1)?"""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False

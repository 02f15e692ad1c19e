"""shared.ports: who holds a port, read from /proc, and the one-line PortInUse error."""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

import pytest

from shared import ports

ME = f"pid {os.getpid()} ("


@pytest.fixture
def held_udp():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        yield s.getsockname()[1]


@pytest.fixture
def held_tcp():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def test_the_holder_of_a_udp_and_a_tcp_port_is_this_process(held_udp, held_tcp):
    assert ports.port_holder("udp", held_udp).startswith(ME)
    assert ports.port_holder("tcp", held_tcp, "127.0.0.1").startswith(ME)
    assert ports.port_holder("tcp", held_tcp, "0.0.0.0").startswith(ME)
    # The same port on another loopback address is free: nothing holds it there.
    assert ports.port_holder("tcp", held_tcp, "127.0.0.2") is None


def test_an_ipv6_wildcard_listener_holds_the_port_on_ipv4_loopback_too():
    with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as s:
        s.bind(("::", 0))
        s.listen()
        port = s.getsockname()[1]
        assert ports.port_holder("tcp", port, "127.0.0.1").startswith(ME)
        assert ports.port_holder("tcp", port, "::1").startswith(ME)


def test_a_free_port_has_no_holder():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert ports.port_holder("udp", port) is None


def test_binding_a_held_port_raises_port_in_use_naming_port_purpose_and_holder(held_udp):
    with pytest.raises(ports.PortInUse) as caught:
        ports.bind_udp(("127.0.0.1", held_udp), "the bridge's headset UDP port")
    err = caught.value
    assert str(err) == (f"the bridge's headset UDP port 127.0.0.1:{held_udp} is in use by "
                        f"{err.holder}")
    # Named by its command line as /proc shows it (an xdist worker's is its title when
    # setproctitle is installed: the words are the process's own, not always "python").
    own = Path(f"/proc/{os.getpid()}/cmdline").read_bytes().split(b"\0")[0].decode()
    assert err.holder.startswith(ME) and os.path.basename(own)[:40] in err.holder
    assert err.errno == errno.EADDRINUSE and isinstance(err, OSError)
    assert (err.proto, err.host, err.port) == ("udp", "127.0.0.1", held_udp)


def test_a_held_tcp_port_is_in_use_even_with_reuseaddr(held_tcp):
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        with pytest.raises(ports.PortInUse, match=rf"the HTS TCP port 127.0.0.1:{held_tcp} "
                                                  rf"is in use by pid {os.getpid()} "):
            ports.bind(s, ("127.0.0.1", held_tcp), "the HTS TCP port")


def test_other_bind_errors_pass_through_unchanged():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        with pytest.raises(OSError) as caught:
            ports.bind(s, ("192.0.2.1", 0), "a port on an address this machine lacks")
    assert not isinstance(caught.value, ports.PortInUse)
    assert ports.in_use(OSError(errno.EACCES, "denied"), "tcp", ("h", 1), "x") is None
    assert ports.in_use(ValueError("no"), "tcp", ("h", 1), "x") is None


def test_a_library_error_for_a_held_port_becomes_port_in_use(held_tcp):
    exc = OSError(errno.EADDRINUSE, "error while attempting to bind on address")
    taken = ports.in_use(exc, "tcp", ("127.0.0.1", held_tcp), "the page port")
    assert str(taken).startswith(f"the page port 127.0.0.1:{held_tcp} is in use by {ME}")


def test_a_zenoh_listen_error_names_its_endpoint_and_holder(held_tcp):
    text = (f"Can not create a new TCP listener bound to tcp/127.0.0.1:{held_tcp}: "
            f"[127.0.0.1:{held_tcp}: Address already in use (os error 98) at x.rs:61.]")
    what = "the Zenoh router's listen port"
    for endpoints in ([f"tcp/127.0.0.1:{held_tcp}"], [f"tcp/127.0.0.1:{held_tcp}#iface=lo"],
                      []):  # [] : endpoints from a Zenoh config file, found in the text
        taken = ports.endpoint_in_use(text, endpoints, what)
        assert str(taken).startswith(f"the Zenoh router's TCP listen port 127.0.0.1:"
                                     f"{held_tcp} is in use by {ME}"), endpoints
    assert ports.endpoint_in_use("Connection refused (os error 111)", ["tcp/h:1"], what) \
        is None
    quic = ports.endpoint_in_use("quic/[::1]:7447: Address already in use", [], what)
    assert (quic.proto, quic.host, quic.port) == ("udp", "::1", 7447)
    assert str(quic).startswith("the Zenoh router's UDP listen port [::1]:7447 is in use")

"""Which headset the bridge listens to, and which client it came through
(services/headset_bridge/admission.py), with the real UDP endpoint and pairing."""

from __future__ import annotations

import logging
from types import SimpleNamespace

from services.headset_bridge.admission import (
    Admission,
    FloodGuard,
    HeadsetPairing,
    Listening,
    Refusals,
)
from services.headset_bridge.udp import UdpEndpoint
from shared import pairing as pr
from shared.bus import Counters

LOG = logging.getLogger("test")


def test_a_udp_headset_paired_with_the_code_takes_the_stream_from_the_page(tmp_path):
    """A page is heard; then a person pairs a headset of our UDP protocol with the code
    (how they hand the stream over). The page is no longer the client the bridge talks
    to: what it would have sent the page (status, previews) now has no page to go to,
    instead of being addressed to the UDP headset through the page's socket server."""
    counters, events = Counters(), []
    admission = Admission(counters, LOG, Refusals(counters, LOG), FloodGuard(),
                          HeadsetPairing(), None, lambda *e: events.append(e))
    listening = Listening(admission)
    udp = UdpEndpoint(("127.0.0.1", 0), tmp_path / "pairing.json", admission)
    try:
        told = []
        page = SimpleNamespace(kind="web", can_preview=True,
                               refuse=lambda peer, data: told.append(peer))
        assert listening.admit(page, "web:1") and listening.client is page
        udp.announce_pairing(True)
        request = pr.PairRequest("quest", udp.code.code)
        assert udp.open(request.datagram, ("127.0.0.1", 40000), 1.0) is None  # answered
        assert admission.pairing.peer == "udp:quest" and counters.get("paired") == 1
        assert listening.client is None
        # The page, still connected, is now a second client: refused, not heard.
        assert not listening.admit(page, "web:1")
        assert counters.get("rejected.second_client") == 1 and told == ["web:1"]
    finally:
        udp.sock.close()


def test_a_released_pairing_leaves_no_client():
    counters = Counters()
    admission = Admission(counters, LOG, Refusals(counters, LOG), FloodGuard(),
                          HeadsetPairing(), None, lambda *e: None)
    listening = Listening(admission)
    page = SimpleNamespace(kind="web", can_preview=True, refuse=lambda *a: None)
    assert listening.admit(page, "web:1")
    assert admission.pairing.release("web:1") and listening.client is None
    assert listening.admit(page, "web:2") and listening.client is page  # a new page

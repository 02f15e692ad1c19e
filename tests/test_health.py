"""A service's health carries every counter it has (hundreds, thousands), bounded only by
the health message's payload size, which decoding enforces with a clear error."""

from __future__ import annotations

import threading
import uuid

import msgpack
import pytest
import rerun as rr

from handover.procs import free_port, wait_until
from handover.view import summarize
from services.recorder import layout as L
from services.recorder.core import SessionRecorder
from services.recorder.draw import Scale
from shared import messages as m
from shared.bus import BusConfig, Counters, Health, open_session
from shared.catalog import load_catalog


def reasons(n: int) -> dict[str, int]:
    """`n` counters as a service that counts bad input by reason has them."""
    return {f"rejected.headset.reason_{i:05d}": i for i in range(n)}


def test_a_health_message_with_1000_counters_round_trips():
    counters = reasons(1000)
    msg = m.ServiceHealth(stamp=2.5, service="headset_bridge", counters=counters,
                          last_error="bad datagram")
    payload = msg.encode()
    assert len(payload) > m.MAX_MESSAGE_BYTES  # more than any other message may take
    back = m.ServiceHealth.decode(payload)
    assert back.counters == counters
    assert list(back.counters) == list(counters)
    assert back.service == "headset_bridge" and back.last_error == "bad datagram"


def test_counters_of_the_longest_names_fill_the_payload_bound_and_still_decode():
    name = "n" * (m.COUNTER_NAME_MAX - 6)
    counters = {f"{name}{i:06d}": 2**64 - 1 for i in range(13_000)}
    msg = m.ServiceHealth(stamp=0.0, service="s" * 64, counters=counters,
                          last_error="e" * 512)
    payload = msg.encode()
    assert m.MAX_MESSAGE_BYTES < len(payload) <= m.HEALTH_MAX_BYTES
    assert m.ServiceHealth.decode(payload).counters == counters


def test_more_counters_than_the_payload_holds_are_refused_with_the_reason():
    counters = reasons(20_000) | {f"x{i:05d}" + "y" * 58: 1 for i in range(20_000)}
    with pytest.raises(m.MessageError, match=r"counters: 40000 counters take up to \d+ "
                                             r"bytes, more than the \d+"):
        m.ServiceHealth(stamp=0.0, service="s", counters=counters, last_error="")
    body = {"_t": "ServiceHealth", "_v": 1, "stamp": 0.0, "service": "s",
            "counters": counters, "last_error": ""}
    payload = msgpack.packb(body)
    assert len(payload) > m.HEALTH_MAX_BYTES
    with pytest.raises(m.MessageError, match=rf"ServiceHealth: {len(payload)} bytes "
                                             rf"exceeds the {m.HEALTH_MAX_BYTES}"):
        m.ServiceHealth.decode(payload)


def test_other_messages_keep_their_small_payload_bound():
    with pytest.raises(m.MessageError, match="exceeds the 16384 bytes a JointState"):
        m.JointState.decode(b"\x80" * (m.MAX_MESSAGE_BYTES + 1))


def test_a_counter_name_too_long_is_refused_on_the_wire_and_at_construction():
    long = "r" * (m.COUNTER_NAME_MAX + 1)
    with pytest.raises(m.MessageError, match="at most 64 characters"):
        m.ServiceHealth(stamp=0.0, service="s", counters={long: 1}, last_error="")
    body = {"_t": "ServiceHealth", "_v": 1, "stamp": 0.0, "service": "s",
            "counters": {long: 1}, "last_error": ""}
    with pytest.raises(m.MessageError, match="at most 64 characters"):
        m.ServiceHealth.decode(msgpack.packb(body))


def test_what_does_not_fit_is_left_out_and_counted_so_health_is_always_published():
    spec = m.ServiceHealth.SCHEMA["counters"]
    counters = {"received.JointState": 7, "r" * 65: 1} | reasons(40_000)
    taken = spec.fitting(counters)
    assert taken["received.JointState"] == 7  # first come, first taken
    left_out = taken.pop("health.counters_left_out")
    assert left_out == len(counters) - len(taken) and left_out > 1
    assert all(taken[k] == counters[k] for k in taken)
    msg = m.ServiceHealth(stamp=0.0, service="s", counters=spec.fitting(counters),
                          last_error="")
    assert len(msg.encode()) <= m.HEALTH_MAX_BYTES
    assert spec.fitting(reasons(500)) == reasons(500)  # all of them when they fit


def test_the_bus_health_publisher_sends_hundreds_of_counters_that_decode():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"handover/test/{uuid.uuid4().hex[:10]}"
    listener = BusConfig(mode="peer", listen=(endpoint,), prefix=prefix)
    talker = BusConfig(mode="peer", listen=("tcp/127.0.0.1:0",), connect=(endpoint,),
                       prefix=prefix)
    seen: list[m.ServiceHealth] = []
    lock = threading.Lock()

    def on_health(sample) -> None:
        h = m.ServiceHealth.decode(sample.payload.to_bytes())
        with lock:
            seen.append(h)

    counters = Counters()
    for name, n in reasons(700).items():
        counters.add(name, n + 1)
    counters.error("rejected.headset.reason_00003", "reason 3 again")
    with open_session(listener) as receiving, open_session(talker) as sending:
        sub = receiving.declare_subscriber(listener.topics.health("*"), on_health)
        health = Health(sending, talker.topics, "headset_bridge", counters)

        def arrived() -> bool:
            health.publish(1.0)
            with lock:
                return bool(seen)

        assert wait_until(arrived, 10.0, poll_s=0.1), "no health message arrived"
        sub.undeclare()
        health.close()
    got = seen[0]
    assert got.service == "headset_bridge"
    assert got.counters == counters.snapshot()
    assert len(got.counters) == 700 and got.counters["rejected.headset.reason_00003"] == 5
    assert got.last_error == "reason 3 again"


def test_the_recorder_logs_every_bad_counter_of_a_health_with_a_thousand(tmp_path):
    out = tmp_path / "health.rrd"
    rec = rr.RecordingStream("health-test")
    rec.save(str(out))
    core = SessionRecorder(rec, "realtime", Scale(70.0, 0.1, 0.15, 0.02, (0.1,)),
                           load_catalog())
    counters = reasons(600) | {f"received.kind_{i:04d}": 1 for i in range(400)}
    payload = m.ServiceHealth(stamp=100.0, service="headset_bridge", counters=counters,
                              last_error="").encode()
    for k in range(3):
        core.record("health", m.ServiceHealth.decode(payload), 100.0 + k, "headset_bridge")
    core.flush()
    rec.flush()
    rec.disconnect()
    rows = summarize(out)
    plotted = {e: n for e, n in rows.items() if e.startswith(f"{L.COUNTERS}/headset_bridge/")}
    assert len(plotted) == 600 + 1  # every rejected.* counter, and their total
    assert set(plotted.values()) == {3}

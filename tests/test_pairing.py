"""Headset pairing: the one-time code exchange, sealed datagrams and the stores."""

from __future__ import annotations

import stat

import pytest

from shared import pairing as pr


def pair(code: str = "K7QDM2XP", name: str = "quest") -> tuple[bytes, bytes, pr.CodeWindow]:
    window = pr.CodeWindow(0.0, code)
    request = pr.PairRequest(name, code)
    got_name, bridge_key, reply = window.accept(request.datagram, 1.0)
    assert got_name == name
    return request.finish(reply), bridge_key, window


def test_both_sides_derive_the_same_key_and_the_code_is_used_once():
    client_key, bridge_key, window = pair()
    assert client_key == bridge_key and len(client_key) == 32
    with pytest.raises(pr.PairingError) as err:  # the same code again: void
        window.accept(pr.PairRequest("intruder", window.code).datagram, 2.0)
    assert err.value.reason == "no_code"


def test_a_wrong_code_is_refused_and_five_tries_void_the_code():
    window = pr.CodeWindow(0.0, "K7QDM2XP")
    for k in range(pr.CODE_ATTEMPTS):
        with pytest.raises(pr.PairingError) as err:
            window.accept(pr.PairRequest("guess", f"AAAAAAA{k}").datagram, 1.0)
        assert err.value.reason == "bad_code"
    with pytest.raises(pr.PairingError) as err:  # now even the right code is refused
        window.accept(pr.PairRequest("quest", "K7QDM2XP").datagram, 1.0)
    assert err.value.reason == "no_code"


def test_the_code_expires():
    window = pr.CodeWindow(0.0, "K7QDM2XP")
    with pytest.raises(pr.PairingError, match="no pairing code is open"):
        window.accept(pr.PairRequest("quest", "K7QDM2XP").datagram, pr.CODE_LIFETIME_S + 1)


def test_an_answer_from_someone_without_the_code_is_refused_by_the_client():
    request = pr.PairRequest("quest", "K7QDM2XP")
    impostor = pr.CodeWindow(0.0, "ZZZZZZZZ")  # answers as if it knew the code
    real = pr.CodeWindow(0.0, "K7QDM2XP")
    _, _, reply = real.accept(request.datagram, 0.5)
    other = pr.PairRequest("x", "ZZZZZZZZ").datagram[6:6 + pr.PUBLIC_BYTES]
    with pytest.raises(pr.PairingError) as err:  # another public key, the old tag
        request.finish(reply[:4] + other + reply[36:])
    assert err.value.reason == "bad_tag"
    with pytest.raises(pr.PairingError) as err:  # a key no secret comes of
        request.finish(reply[:4] + bytes(32) + reply[36:])
    assert err.value.reason == "malformed"
    assert impostor.open_at(0.5)


def test_a_reply_that_is_no_pairing_accept_is_refused_as_malformed_with_the_reason():
    request = pr.PairRequest("quest", "K7QDM2XP")
    _, _, reply = pr.CodeWindow(0.0, "K7QDM2XP").accept(request.datagram, 0.5)
    for bad in (reply[:-1], reply + b"\x00", b"XXXX" + reply[4:], b""):
        with pytest.raises(pr.PairingError) as err:
            request.finish(bad)
        assert err.value.reason == "malformed"
        assert str(err.value).endswith("the bridge's answer is not a pairing accept")
    assert len(request.finish(reply)) == 32  # the good one, after all that


def test_codes_as_people_type_them():
    assert pr.normalise_code("k7qd-m2xp") == "K7QDM2XP"
    assert pr.normalise_code("K7QD M2XO") == "K7QDM2X0"
    assert pr.show_code("K7QDM2XP") == "K7QD-M2XP"
    with pytest.raises(pr.PairingError, match="8 characters"):
        pr.normalise_code("K7QD")
    assert all(c in pr.CODE_ALPHABET for c in pr.new_code())


def test_sealed_frames_open_once_and_forgeries_are_refused_by_reason(tmp_path):
    key, _, _ = pair()
    store = pr.PairingStore(tmp_path / "pairing.json")
    store.add("quest", key)
    times = iter([100.0, 100.0, 100.5])
    sealer = pr.Sealer(key, clock=lambda: next(times))
    first, second = sealer.seal(b"frame one"), sealer.seal(b"frame two")
    client, payload = store.open(first)
    assert client.name == "quest" and payload == b"frame one"
    assert store.open(second)[1] == b"frame two"  # same clock reading: counter + 1

    def reason(data: bytes) -> str:
        with pytest.raises(pr.PairingError) as err:
            store.open(data)
        return err.value.reason

    assert reason(first) == "replayed"  # a recorded datagram sent again
    assert reason(b"\x82\xa1v\x01") == "unpaired"  # a plain frame of the protocol
    assert reason(pr.SEALED_MAGIC + b"\x00" * 10) == "malformed"
    assert reason(pr.Sealer(bytes(32)).seal(b"frame")) == "unknown_key"
    # The bridge's own sealed preview sent back to it: another direction, refused.
    reflected = pr.Sealer(key, magic=pr.PREVIEW_MAGIC).seal(b"preview")
    assert reason(reflected) == "unpaired"
    assert pr.unseal(key, reflected, pr.PREVIEW_MAGIC)[1] == b"preview"
    third = bytearray(sealer.seal(b"frame three"))
    third[-20] ^= 1  # a flipped bit in the payload
    assert reason(bytes(third)) == "bad_tag"


def test_a_restarted_headset_goes_on_above_its_old_counters(tmp_path):
    """A headset that restarts has no memory of its counters: they come from its clock
    (microseconds), so the bridge takes its first frame after the restart, not as a
    replay, and still refuses the frames recorded before it."""
    key, _, _ = pair()
    store = pr.PairingStore(tmp_path / "pairing.json")
    store.add("quest", key)
    before = pr.Sealer(key, clock=lambda: 1000.0)
    old = [before.seal(b"frame %d" % k) for k in range(50)]  # faster than its clock
    for frame in old:
        store.open(frame)
    after = pr.Sealer(key, clock=lambda: 1000.5)  # restarted half a second later
    assert store.open(after.seal(b"again"))[1] == b"again"
    with pytest.raises(pr.PairingError) as refused:
        store.open(old[-1])
    assert refused.value.reason == "replayed"


def test_the_store_keeps_keys_and_page_token_private_across_restarts(tmp_path):
    path = tmp_path / "cfg" / "pairing.json"
    store = pr.PairingStore(path)
    key = store.add("quest", bytes(range(32))).key
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    again = pr.PairingStore(path)
    assert again.page_token == store.page_token and len(again.page_token) >= 32
    assert [c.key for c in again.clients.values()] == [key]
    assert again.token_ok(store.page_token) and not again.token_ok("") \
        and not again.token_ok(store.page_token[:-1])
    again.add("quest", bytes(32))  # pairing the same headset again replaces its key
    assert [c.key for c in pr.PairingStore(path).clients.values()] == [bytes(32)]


def test_a_damaged_store_or_key_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "pairing.json"
    bad.write_text("{not json")
    with pytest.raises(pr.PairingError, match="pairing store"):
        pr.PairingStore(bad)
    key_file = tmp_path / "headset.key"
    pr.save_client_key(key_file, "quest", bytes(32))
    assert pr.load_client_key(key_file) == ("quest", bytes(32))
    key_file.write_text('{"name": "quest", "key": "abcd"}')
    with pytest.raises(pr.PairingError, match="32 bytes"):
        pr.load_client_key(key_file)


@pytest.mark.parametrize("data", [b"", b"VHP1", b"VHP1\x00" + bytes(48),
                                  b"VHP1\x05ab" + bytes(48), b"VHP1\x02\xff\xfe" + bytes(48)])
def test_malformed_pairing_requests_are_refused(data):
    with pytest.raises(pr.PairingError) as err:
        pr.CodeWindow(0.0).accept(data, 0.0)
    assert err.value.reason == "malformed"

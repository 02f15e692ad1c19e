"""Fuzzing the headset clients' decoders: each returns a valid value or raises its own error.

- the headset UDP protocol (shared/headset.py): HeadsetError;
- Hand Tracking Streamer (services/headset_bridge/hts.py), datagrams and the TCP stream:
  HtsError;
- the WebXR page's messages (services/headset_bridge/webxr.py): PageError;
- headset captures (shared/capture.py): CaptureError.

Random bytes, and valid encodings changed: a field of the wrong type, NaN, inf, the
largest float32, a wrong array size, a field taken out or added, the bytes cut short. A
hand that decodes must be one the bridge can use: finite, unit quaternions, positions a
headset can see, a skeleton the bridge can publish (HandSkeleton), and a datagram a
capture of it replays (encode_hand then decode_hand gives it back). Everything runs with
numpy's floating-point errors raised, so that a silent overflow fails too.
"""

from __future__ import annotations

import gzip
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.headset_bridge import hts
from services.headset_bridge import webxr as wx
from shared import capture as cap
from shared import headset as hs
from shared import messages as m
from shared.geometry import matrix_to_pose, quat_to_matrix
from tests.fuzzing import (
    FUZZ,
    NUMPY_RAISE,
    any_value,
    damaged,
    float32_bytes,
    mutated_map,
    nasty_floats,
    unit_quaternions,
)
from tests.test_hts import EXAMPLE as HTS_EXAMPLE

IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
MORE = settings(FUZZ, max_examples=120)  # the structure-aware fuzzers
BYTES = settings(FUZZ, max_examples=300)  # random bytes: cheap


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# --- what a decoded hand must be ---------------------------------------------------------

def assert_usable_hand_frame(frame: hs.HandFrame) -> None:
    """A hand frame the bridge can take: the documented shapes, finite values, unit
    quaternions and positions a headset sees on every valid joint and the anchor; its
    skeleton publishable; a capture of it replays to the same frame."""
    assert isinstance(frame.seq, int) and frame.seq >= 0
    assert isinstance(frame.t, float) and math.isfinite(frame.t)
    assert frame.hand in hs.HANDS and isinstance(frame.tracked, bool)
    assert frame.anchor.shape == (7,) and frame.joints.shape == (hs.N_JOINTS, 7)
    assert frame.radii.shape == (hs.N_JOINTS,) and frame.valid.shape == (hs.N_JOINTS,)
    assert frame.valid.dtype == bool
    for a in (frame.anchor, frame.joints, frame.radii):
        assert np.isfinite(a).all()
    for pose in (frame.anchor, *frame.joints[frame.valid]):
        assert abs(math.hypot(*pose[3:]) - 1.0) <= 0.01
        assert math.hypot(*pose[:3]) <= hs.MAX_RANGE_M
    # The skeleton as the bridge publishes it (services/headset_bridge/service.py).
    joints = np.array([matrix_to_pose(hs.relative_to_anchor(frame.anchor, j)) if ok
                       else IDENTITY_POSE for j, ok in zip(frame.joints, frame.valid)])
    m.HandSkeleton(stamp=0.0, joints=joints, valid=frame.valid.astype(float),
                   radii=frame.radii, tracking=frame.tracked, hand=frame.hand)
    # A capture stores a client's frame as this protocol's datagram, and replays it.
    back = hs.decode_hand(hs.encode_hand(frame))
    assert np.array_equal(back.joints, frame.joints.astype(np.float32))
    assert np.array_equal(back.valid, frame.valid)


# --- the headset UDP protocol ------------------------------------------------------------

@st.composite
def hand_frames(draw, spreads: tuple[float, ...] = (0.5, 3.0, 30.0)) -> hs.HandFrame:
    """A hand frame a headset could send: joints and anchor within `spreads` metres of the
    headset's origin (30 m: some beyond its range), any flags."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    spread = draw(st.sampled_from(spreads))
    joints = np.concatenate([rng.uniform(-spread, spread, (hs.N_JOINTS, 3)),
                             random_quats(rng, hs.N_JOINTS)], axis=1)
    anchor = np.concatenate([rng.uniform(-spread, spread, 3), draw(unit_quaternions())])
    return hs.HandFrame(
        seq=draw(st.integers(0, 2**64 - 1)), t=draw(st.floats(allow_nan=False,
                                                              allow_infinity=False)),
        hand=draw(st.sampled_from(hs.HANDS)), tracked=draw(st.booleans()), anchor=anchor,
        joints=joints, radii=rng.uniform(0.0, 0.02, hs.N_JOINTS),
        valid=rng.random(hs.N_JOINTS) < draw(st.sampled_from([0.0, 0.5, 1.0])))


def decode_hand_or_refuse(data: bytes) -> hs.HandFrame | hs.HeadsetError:
    with np.errstate(**NUMPY_RAISE):
        try:
            frame = hs.decode_hand(data)
        except hs.HeadsetError as exc:
            assert str(exc)
            return exc
        assert_usable_hand_frame(frame)
    return frame


def decode_preview_or_refuse(data: bytes) -> hs.PreviewFrame | hs.HeadsetError:
    with np.errstate(**NUMPY_RAISE):
        try:
            p = hs.decode_preview(data)
        except hs.HeadsetError as exc:
            assert str(exc)
            return exc
    assert isinstance(p.seq, int) and p.seq >= 0 and isinstance(p.tracking, bool)
    for v in (p.t, p.alpha, *p.grasp_pose, *p.heading_pose):
        assert math.isfinite(v)
    assert p.grasp_pose.shape == p.heading_pose.shape == (7,)
    return p


HAND_FIELDS = {
    "joints": float32_bytes(hs.N_JOINTS * 7), "radii": float32_bytes(hs.N_JOINTS),
    "valid": st.binary(max_size=40),
    "anchor": st.lists(nasty_floats, min_size=6, max_size=8),
    "t": nasty_floats, "seq": st.integers(-5, 5) | st.just(2**64 - 1),
}


@BYTES
@given(data=st.binary(max_size=5000))
def test_random_bytes_are_a_hand_a_preview_or_a_headset_error(data):
    decode_hand_or_refuse(data)
    decode_preview_or_refuse(data)


@FUZZ
@given(frame=hand_frames())
def test_a_hand_frame_in_the_headsets_range_decodes_to_itself(frame):
    out = decode_hand_or_refuse(hs.encode_hand(frame))
    seen = np.vstack([frame.anchor[:3],
                      frame.joints[frame.valid, :3].astype(np.float32).astype(float)])
    far = np.linalg.norm(seen, axis=1).max() > hs.MAX_RANGE_M
    assert isinstance(out, hs.HeadsetError) == bool(far)
    if far:
        assert "m from the headset" in str(out)


@MORE
@given(data=st.data())
def test_mutated_hand_frames_decode_or_raise_a_headset_error_naming_the_field(data):
    body = msgpack.unpackb(hs.encode_hand(data.draw(hand_frames((0.5, 3.0)))), raw=False)
    body, changed = data.draw(mutated_map(body, HAND_FIELDS))
    payload = msgpack.packb(body, use_bin_type=True)
    if data.draw(st.integers(0, 5)) == 0:
        payload, changed = data.draw(damaged(payload)), None
    out = decode_hand_or_refuse(payload)
    if isinstance(out, hs.HeadsetError) and changed is not None:
        assert str(changed) in str(out) or changed in ("v", "type"), (changed, str(out))


@FUZZ
@given(data=st.data())
def test_mutated_previews_decode_or_raise_a_headset_error_naming_the_field(data):
    pose = st.tuples(st.lists(st.floats(-5, 5), min_size=3, max_size=3),
                     unit_quaternions()).map(lambda pq: np.concatenate(pq))
    preview = hs.PreviewFrame(seq=data.draw(st.integers(0, 2**32)), t=1.5,
                              grasp_pose=data.draw(pose), heading_pose=data.draw(pose),
                              alpha=0.1, tracking=data.draw(st.booleans()))
    body = msgpack.unpackb(hs.encode_preview(preview), raw=False)
    poses = st.lists(nasty_floats, min_size=6, max_size=8)
    body, changed = data.draw(mutated_map(body, {"grasp_pose": poses, "heading_pose": poses,
                                                 "alpha": nasty_floats, "t": nasty_floats}))
    out = decode_preview_or_refuse(msgpack.packb(body, use_bin_type=True))
    if isinstance(out, hs.HeadsetError) and changed is not None:
        assert str(changed) in str(out) or changed in ("v", "type"), (changed, str(out))


# --- Hand Tracking Streamer ----------------------------------------------------------------

# The CONNECTIONS.md example hand's landmarks (the wrist's frame), to place anywhere.
EXAMPLE_LANDMARKS = hts.parse_datagram(HTS_EXAMPLE.encode())[0].landmarks


NUMBER_TEXT = st.sampled_from(["1e38", "3.4028235e38", "-3.5e38", "1e308", "1e999", "nan",
                               "-inf", "Infinity", "∞", "", " ", "1,5", "0x10", "--1",
                               "1e-400", "4.9e-324", "99999999999999999999"])


def hts_packet(draw, side: str) -> bytes:
    wrist = np.concatenate([draw(st.lists(st.floats(-25.0, 25.0), min_size=3, max_size=3)),
                            draw(unit_quaternions())])
    world = EXAMPLE_LANDMARKS @ quat_to_matrix(wrist[3:]).T + wrist[:3]
    header = draw(st.none() | st.tuples(st.integers(0, 2**40), st.integers(0, 2**63)))
    frame_id, t_ns = header if header is not None else (None, None)
    return hts.encode_hts(side, wrist, world, frame_id=frame_id, send_time_ns=t_ns)


@st.composite
def hts_datagrams(draw) -> bytes:
    """One or two packets as the app sends them, perhaps with one value, a separator, a
    label or a line changed."""
    text = b"\n".join(hts_packet(draw, side) for side in
                      draw(st.lists(st.sampled_from(["right", "left"]), min_size=1,
                                    max_size=2)))
    lines = text.split(b"\n")
    i = draw(st.integers(0, len(lines) - 1))
    fields = lines[i].split(b",")
    edit = draw(st.sampled_from(["none", "value", "drop", "add", "line", "bytes"]))
    if edit == "value":
        fields[draw(st.integers(1, len(fields) - 1))] = b" " + draw(NUMBER_TEXT).encode()
    elif edit == "drop":
        del fields[draw(st.integers(1, len(fields) - 1))]
    elif edit == "add":
        fields.insert(draw(st.integers(1, len(fields))), b" " + draw(NUMBER_TEXT).encode())
    lines[i] = b",".join(fields)
    if edit == "line":
        lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(
            [b"Right wrist:", b"Left landmarks:, 1", lines[i], b"\r", b"\xff\xfe"])))
    out = b"\n".join(lines)
    return draw(damaged(out)) if edit == "bytes" else out


def hts_hand_is_usable(hand: hts.HtsHand) -> None:
    assert hand.hand in hs.HANDS and hand.wrist.shape == (7,)
    assert hand.landmarks.shape == (len(hts.STREAMED_JOINTS), 3)
    assert np.isfinite(hand.wrist).all() and np.isfinite(hand.landmarks).all()
    assert_usable_hand_frame(hts.hts_to_hand_frame(hand, seq=0, t=0.0,
                                                   anchor_unity=IDENTITY_POSE))


def parse_hts_or_refuse(data: bytes) -> list[hts.HtsHand] | hts.HtsError:
    with np.errstate(**NUMPY_RAISE):
        try:
            hands = hts.parse_datagram(data)
        except hts.HtsError as exc:
            assert str(exc)
            return exc
        for hand in hands:
            hts_hand_is_usable(hand)
    return hands


@BYTES
@given(data=st.binary(max_size=5000))
def test_random_bytes_are_hts_hands_or_an_hts_error(data):
    parse_hts_or_refuse(data)


@MORE
@given(datagram=hts_datagrams())
def test_mutated_hts_packets_are_hands_or_an_hts_error(datagram):
    parse_hts_or_refuse(datagram)


@FUZZ
@given(data=st.data())
def test_the_tcp_stream_gives_hands_and_hts_errors_wherever_it_is_cut(data):
    stream = b"".join(data.draw(hts_datagrams() | st.binary(max_size=300)) + b"\n"
                      for _ in range(data.draw(st.integers(1, 4))))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    splitter = hts.HtsStream()
    out = []
    with np.errstate(**NUMPY_RAISE):
        for a, b in zip([0, *cuts], [*cuts, len(stream)]):
            out += splitter.feed(stream[a:b])
    assert all(isinstance(x, hts.HtsHand | hts.HtsError) for x in out)
    assert len(splitter._partial) <= hts.MAX_LINE
    for x in out:
        if isinstance(x, hts.HtsHand):
            hts_hand_is_usable(x)
    # The stream finds what the datagrams hold, whatever the cuts.
    whole = hts.HtsStream().feed(stream)
    assert [type(x) for x in out] == [type(x) for x in whole]


# --- the WebXR page ------------------------------------------------------------------------

@st.composite
def page_hands(draw) -> wx.PageHand:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    spread = draw(st.sampled_from([1.0, 19.0, 25.0]))
    poses = np.repeat(np.eye(4)[None], wx.WEBXR_JOINTS, axis=0)
    poses[:, :3, :3] = [quat_to_matrix(q) for q in random_quats(rng, wx.WEBXR_JOINTS)]
    poses[:, :3, 3] = rng.uniform(-spread, spread, (wx.WEBXR_JOINTS, 3))
    return wx.PageHand(hand=draw(st.sampled_from(hs.HANDS)), tracked=draw(st.booleans()),
                       poses=poses.transpose(0, 2, 1).reshape(wx.WEBXR_JOINTS, 16),
                       radii=rng.uniform(0.0, 0.02, wx.WEBXR_JOINTS),
                       valid=rng.random(wx.WEBXR_JOINTS) < 0.9)


@st.composite
def page_messages(draw) -> tuple[bytes, str | None]:
    """A valid page message, perhaps changed: (payload, the field changed if one was)."""
    kind = draw(st.sampled_from(["hands", "hands", "hands", "session", "calibrate", "drawn"]))
    if kind == "hands":
        hands = draw(st.lists(page_hands(), max_size=2, unique_by=lambda h: h.hand))
        body = msgpack.unpackb(wx.encode_page_hands(draw(st.integers(0, 2**32)),
                                                    draw(st.floats(0, 1e6)), hands))
    else:
        fields = {"session": {"state": "started", "mode": "immersive-ar"},
                  "calibrate": {"action": "start", "method": "touch"},
                  "drawn": {"seq": 3, "ghost": True, "heading": False, "state": "waiting"}}
        body = msgpack.unpackb(wx.encode_to_page(kind, **fields[kind]))
    try:  # the unchanged message (a joint may be out of reach): is any refusal the change's?
        wx.decode_page_message(msgpack.packb(body, use_bin_type=True))
        refused = False
    except wx.PageError:
        refused = True
    changed = None
    where = draw(st.sampled_from(["none", "message", "hand"]))
    if where == "message":
        body, changed = draw(mutated_map(body, {"t": nasty_floats}))
    elif where == "hand" and body.get("hands"):
        i = draw(st.integers(0, len(body["hands"]) - 1))
        hand_fields = {"poses": float32_bytes(wx.WEBXR_JOINTS * 16),
                       "radii": float32_bytes(wx.WEBXR_JOINTS), "valid": st.binary(max_size=30)}
        body["hands"][i], field = draw(mutated_map(body["hands"][i], hand_fields))
        changed = None if field is None else f"hands[{i}].{field}"
    payload = msgpack.packb(body, use_bin_type=True)
    if draw(st.integers(0, 7)) == 0:
        payload, changed = draw(damaged(payload)), None
    return payload, None if refused else changed


def decode_page_or_refuse(data: bytes):
    with np.errstate(**NUMPY_RAISE):
        try:
            msg = wx.decode_page_message(data)
        except wx.PageError as exc:
            assert str(exc)
            return exc
        if isinstance(msg, wx.HandsMessage):
            assert isinstance(msg.seq, int) and msg.seq >= 0 and math.isfinite(msg.t)
            assert len(msg.hands) <= wx.MAX_HANDS
            for hand in msg.hands:
                assert hand.poses.shape == (wx.WEBXR_JOINTS, 16)
                assert all(np.isfinite(p).all() for p in hand.fingertips())
                assert_usable_hand_frame(wx.page_hand_to_frame(hand, msg.seq, msg.t,
                                                               np.eye(4)))
    return msg


@BYTES
@given(data=st.binary(max_size=9000))
def test_random_bytes_are_a_page_message_or_a_page_error(data):
    decode_page_or_refuse(data)


@MORE
@given(message=page_messages())
def test_mutated_page_messages_decode_or_raise_a_page_error_naming_the_field(message):
    payload, changed = message
    out = decode_page_or_refuse(payload)
    if isinstance(out, wx.PageError) and changed is not None:
        name = changed.split(".")[-1]
        assert name in str(out) or name in ("v", "type"), (changed, str(out))


def test_a_text_message_is_a_page_error():
    with pytest.raises(wx.PageError, match="binary"):
        wx.decode_page_message("hands")


# --- headset captures ------------------------------------------------------------------------

HEADER = {"format": cap.FORMAT, "version": cap.VERSION, "object": "banana", "clock": "sim",
          "created": "2026-01-01T00:00:00+0000"}


@st.composite
def capture_files(draw) -> bytes:
    """The bytes of a capture file: a valid one, one with its header or a record changed,
    one cut short or with bytes changed (gzip's CRC, a broken deflate block), or noise."""
    kind = draw(st.sampled_from(["valid", "header", "record", "damaged", "noise", "gzip"]))
    if kind == "noise":
        return draw(st.binary(max_size=400))
    if kind == "gzip":
        return gzip.compress(draw(st.binary(max_size=400)))
    header = HEADER
    if kind == "header":
        header, _ = draw(mutated_map(HEADER, {"version": any_value, "clock": any_value}))
    times = sorted(draw(st.lists(st.floats(0.0, 100.0), max_size=5)))
    records: list = [[t, draw(st.binary(max_size=40))] for t in times]
    if kind == "record":
        junk = (st.tuples(nasty_floats, st.binary(max_size=10)).map(list)
                | st.tuples(any_value, any_value).map(list) | any_value)
        records.insert(draw(st.integers(0, len(records))), draw(junk))
    body = b"".join(msgpack.packb(x, use_bin_type=True) for x in [header, *records])
    data = gzip.compress(body)
    return draw(damaged(data)) if kind == "damaged" else data


@pytest.fixture(scope="module")
def capture_path(tmp_path_factory):
    return tmp_path_factory.mktemp("captures") / "fuzzed.hcap"


@FUZZ
@given(data=capture_files())
def test_a_capture_file_reads_or_raises_a_capture_error(capture_path, data):
    capture_path.write_bytes(data)
    with np.errstate(**NUMPY_RAISE):
        try:
            c = cap.read_capture(capture_path)
        except cap.CaptureError as exc:
            assert str(capture_path) in str(exc)
            return
    assert isinstance(c.object, str) and c.clock in cap.CLOCKS
    for t, datagram in c.records:
        assert isinstance(t, float) and math.isfinite(t) and isinstance(datagram, bytes)
    assert all(a[0] <= b[0] for a, b in zip(c.records, c.records[1:]))
    assert math.isfinite(c.duration_s)


def test_a_missing_capture_is_a_capture_error(tmp_path):
    with pytest.raises(cap.CaptureError, match="cannot read"):
        cap.read_capture(tmp_path / "none.hcap")


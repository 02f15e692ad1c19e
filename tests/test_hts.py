"""The Hand Tracking Streamer adapter (services/headset_bridge/hts.py): its text lines, the
TCP stream, the HandFrame it builds and its palm model against Meta's hand skeleton."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.headset_bridge import hts
from services.headset_bridge.hts import (
    HtsError,
    HtsHand,
    HtsStream,
    encode_hts,
    hts_to_hand_frame,
    parse_datagram,
    world_landmarks,
)
from shared import headset as hs
from shared.geometry import quat_to_matrix, rotation_angle

REPO_ROOT = Path(__file__).resolve().parent.parent
ANCHOR = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0])

# HTS's CONNECTIONS.md example; its landmarks line is cut short there, so the rest (joints
# 4-25) is iwer's relaxed right hand as the app would send it.
EXAMPLE_WRIST = "Right wrist:, 0.2502, 1.0635, 0.2540, 0.194, -0.116, 0.094, -0.970"
EXAMPLE_LANDMARKS = (
    "Right landmarks:, 0.0000, 0.0000, 0.0000, -0.0275, -0.0197, 0.0362, "
    "-0.0510, -0.0267, 0.0572, -0.0727, -0.0329, 0.0823, -0.0868, -0.0403, 0.1011, "
    "-0.0236, -0.0073, 0.0960, -0.0299, -0.0087, 0.1334, -0.0335, -0.0152, 0.1565, "
    "-0.0354, -0.0218, 0.1778, -0.0017, -0.0025, 0.0956, 0.0035, -0.0017, 0.1383, "
    "0.0066, -0.0096, 0.1645, 0.0098, -0.0164, 0.1883, 0.0175, -0.0065, 0.0887, "
    "0.0265, -0.0028, 0.1264, 0.0316, -0.0076, 0.1521, 0.0348, -0.0132, 0.1756, "
    "0.0351, -0.0137, 0.0779, 0.0478, -0.0116, 0.1058, 0.0557, -0.0169, 0.1237, "
    "0.0622, -0.0219, 0.1441"
)
EXAMPLE = f"{EXAMPLE_WRIST}\n{EXAMPLE_LANDMARKS}"
HEADER = "| f = 123 | t = 123456789012345"


def debug_form(packet: str, header: str = HEADER) -> str:
    """A packet with the app's debug header on both labels."""
    return packet.replace(" wrist:", f" wrist {header}:").replace(
        " landmarks:", f" landmarks {header}:")


def example_hand() -> HtsHand:
    (hand,) = parse_datagram(EXAMPLE.encode())
    return hand


def packet(frame_id: int, side: str = "right") -> bytes:
    """The example hand as one TCP packet (the UDP form and its newline)."""
    hand = example_hand()
    return encode_hts(side, hand.wrist, world_landmarks(hand), frame_id=frame_id,
                      send_time_ns=1000 * frame_id) + b"\n"


# --- the lines -----------------------------------------------------------------------------

def test_the_connections_example_parses():
    hand = example_hand()
    assert hand.hand == "right"
    assert hand.frame_id is None and hand.send_time_ns is None
    np.testing.assert_array_equal(hand.wrist[:3], [0.2502, 1.0635, 0.2540])
    # The printed quaternion (norm 1.0004 after rounding) comes back normalised.
    q = np.array([0.194, -0.116, 0.094, -0.970])
    np.testing.assert_allclose(hand.wrist[3:], q / np.linalg.norm(q))
    assert hand.landmarks.shape == (21, 3)
    np.testing.assert_array_equal(hand.landmarks[0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(hand.landmarks[1], [-0.0275, -0.0197, 0.0362])
    np.testing.assert_array_equal(hand.landmarks[20], [0.0622, -0.0219, 0.1441])


def test_the_debug_header_form_parses():
    (hand,) = parse_datagram(debug_form(EXAMPLE).encode())
    assert (hand.frame_id, hand.send_time_ns) == (123, 123456789012345)
    np.testing.assert_array_equal(hand.landmarks, example_hand().landmarks)


def test_a_left_hand_and_crlf_line_ends_parse():
    text = EXAMPLE.replace("Right", "Left").replace("\n", "\r\n") + "\r\n"
    (hand,) = parse_datagram(text.encode())
    assert hand.hand == "left"


def test_a_wrist_line_without_landmarks_is_no_hand():
    assert parse_datagram(EXAMPLE_WRIST.encode()) == []


def test_a_quaternion_off_by_the_apps_rounding_is_accepted():
    wrist = "Right wrist:, 0.2502, 1.0635, 0.2540, 0.000, 0.000, 0.000, 0.998"
    (hand,) = parse_datagram(f"{wrist}\n{EXAMPLE_LANDMARKS}".encode())
    np.testing.assert_allclose(hand.wrist[3:], [0, 0, 0, 1])


def test_encode_reproduces_the_apps_text_exactly():
    hand = example_hand()
    assert encode_hts("right", hand.wrist, world_landmarks(hand)) == EXAMPLE.encode()
    assert encode_hts("right", hand.wrist, world_landmarks(hand), frame_id=123,
                      send_time_ns=123456789012345) == debug_form(EXAMPLE).encode()


def test_encode_takes_all_26_joints_or_the_21_streamed():
    hand = example_hand()
    joints = np.full((hs.N_JOINTS, 3), 9.0)  # the unstreamed rows are ignored
    joints[list(hts.STREAMED_JOINTS)] = world_landmarks(hand)
    assert encode_hts("right", hand.wrist, joints) == EXAMPLE.encode()


def test_encode_rounds_as_csharp_prints_a_float():
    wrist = [-0.00001, 0.00005, 1.23456, 0.0, 0.0, 0.0, 1.0]
    line = encode_hts("left", wrist, np.tile(wrist[:3], (21, 1))).split(b"\n")[0]
    # No minus sign on a zero; 0.00005 (as a float32 a hair below it) is printed to 7
    # digits first, so it rounds up.
    assert line == b"Left wrist:, 0.0000, 0.0001, 1.2346, 0.000, 0.000, 0.000, 1.000"


unit_quaternions = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: np.array(q) / np.linalg.norm(q))


@settings(max_examples=60, deadline=None)
@given(q=unit_quaternions, position=st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
       frame_id=st.none() | st.integers(0, 2**40))
def test_encode_then_parse_gives_the_hand_back_within_the_rounding(q, position, frame_id):
    wrist = np.concatenate([position, q])
    world = example_hand().landmarks @ quat_to_matrix(q).T + position
    header = {} if frame_id is None else {"frame_id": frame_id, "send_time_ns": 7 * frame_id}
    (hand,) = parse_datagram(encode_hts("right", wrist, world, **header))
    assert hand.frame_id == frame_id
    np.testing.assert_allclose(hand.wrist[:3], position, atol=5.1e-5)  # F4
    assert min(np.abs(hand.wrist[3:] - q).max(), np.abs(hand.wrist[3:] + q).max()) < 1.2e-3
    # Landmarks are exact to F4 in the wrist's axes; the F3 quaternion turns them a little:
    # each component off by up to 0.0005, so |dq| <= 0.001 and the turn <= 2 |dq| = 0.002
    # rad (0.11 degrees). The farthest landmark is 0.189 m from the wrist's position (the
    # centre of that turn, `reach`): 0.002 rad x 0.189 m = 0.38 mm, plus 0.1 mm for the F4
    # rounding of the position and the landmarks, 0.48 mm (hypothesis found 0.32 mm
    # against an earlier, guessed 0.3 mm).
    reach = float(np.linalg.norm(example_hand().landmarks, axis=1).max())
    np.testing.assert_allclose(world_landmarks(hand), world, atol=0.002 * reach + 1e-4)


# --- bad input -----------------------------------------------------------------------------

def replace_value(line: str, index: int, value: str) -> str:
    label, rest = line.split(":", 1)
    values = rest.split(", ")[1:]
    values[index] = value
    return ", ".join([f"{label}:", *values])


FAR_LANDMARKS = replace_value(replace_value(EXAMPLE_LANDMARKS, 60, "0.3000"), 61, "0.2000")
FLAT_LANDMARKS = "Right landmarks:, " + ", ".join(["0.0000"] * 63)
BAD_INPUT = {
    "not utf-8": (EXAMPLE.encode().replace(b"0.2502", b"0.25\xff2"), "not UTF-8"),
    "long line": ((EXAMPLE_WRIST + "\nRight landmarks:, " + "0.0000, " * 300).encode(),
                  "exceeds 2048"),
    "big datagram": (EXAMPLE.encode() + b"\n" + b" " * 4096, "exceeds 4096"),
    "unknown side": (EXAMPLE.replace("Right wrist", "Middle wrist"), "unknown label"),
    "unknown kind": (EXAMPLE.replace("Right wrist", "Right palm"), "unknown label"),
    "no colon": (EXAMPLE.replace("Right wrist:", "Right wrist"), "unknown label"),
    "bad header": (debug_form(EXAMPLE, "| f = x | t = 1"), "unknown label"),
    "no separator": (EXAMPLE.replace("wrist:, ", "wrist: "), "expected ', ' after"),
    "6 wrist values": (EXAMPLE.replace(", -0.970", ""), "expected 7 values, got 6"),
    "8 wrist values": (EXAMPLE.replace(", -0.970", ", -0.970, 1"), "expected 7 values, got 8"),
    "62 landmarks": (EXAMPLE.replace(", 0.1441", ""), "expected 63 values, got 62"),
    "a trailing comma": (EXAMPLE + ",", "expected 63 values, got 64"),
    "a word": (EXAMPLE.replace("1.0635", "abc"), "value 2 'abc' is not a number"),
    "an empty value": (EXAMPLE.replace("1.0635", ""), "value 2 '' is not a number"),
    "hex": (EXAMPLE.replace("1.0635", "0x10"), "is not a number"),
    "NaN": (EXAMPLE.replace("1.0635", "NaN"), "value 2 is NaN, not a finite number"),
    "C# infinity": (EXAMPLE.replace("-0.0275", "-Infinity"), "not a finite number"),
    "inf": (EXAMPLE.replace("-0.0275", "inf"), "not a finite number"),
    "overflow": (EXAMPLE.replace("1.0635", "1e999"), "not a finite number"),
    "quaternion norm": (EXAMPLE.replace("0.194, -0.116, 0.094, -0.970", "0.5, 0.5, 0.5, 0.4"),
                        "quaternion norm 0.9539"),
    "zero quaternion": (EXAMPLE.replace("0.194, -0.116, 0.094, -0.970", "0, 0, 0, 0"),
                        "quaternion norm 0"),
    "far wrist": (EXAMPLE.replace("1.0635", "1e300"), "from the origin"),
    "far landmark": (f"{EXAMPLE_WRIST}\n{FAR_LANDMARKS}",
                     "landmark 20 (OpenXR joint 25) is 0.388 m from the wrist"),
    "no palm": (f"{EXAMPLE_WRIST}\n{FLAT_LANDMARKS}", "span no palm"),
    "landmarks alone": (EXAMPLE_LANDMARKS, "Right landmarks with no Right wrist line"),
    "other side's wrist": (EXAMPLE.replace("Right wrist", "Left wrist"),
                           "Right landmarks with no Right wrist line just before it"),
    "landmarks twice": (f"{EXAMPLE}\n{EXAMPLE_LANDMARKS}", "no Right wrist line"),
    "headers differ": (debug_form(EXAMPLE).replace("landmarks | f = 123", "landmarks | f = 124"),
                       "does not match its wrist line's (f = 123"),
    "header on one line": (debug_form(EXAMPLE_WRIST) + "\n" + EXAMPLE_LANDMARKS,
                           "does not match"),
}


@pytest.mark.parametrize("data, message", BAD_INPUT.values(), ids=BAD_INPUT.keys())
def test_bad_input_is_refused_naming_the_problem(data, message):
    data = data if isinstance(data, bytes) else data.encode()
    with pytest.raises(HtsError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_datagram(data)
    if len(data) <= hts.MAX_DATAGRAM:
        # The TCP stream says the same, and goes on with the next packet.
        out = HtsStream().feed(data + b"\n" + packet(9))
        assert any(isinstance(x, HtsError) and message in str(x) for x in out), out
        assert isinstance(out[-1], HtsHand) and out[-1].frame_id == 9


# --- the TCP stream ------------------------------------------------------------------------

STREAM = (packet(1) + EXAMPLE_WRIST.encode() + b"\n"  # a wrist whose landmarks failed
          + packet(2, "left") + packet(3))


def feed_in_chunks(data: bytes, cuts: list[int]) -> list:
    stream, out, start = HtsStream(), [], 0
    for end in [*sorted(cuts), len(data)]:
        out += stream.feed(data[start:end])
        start = end
    return out


@settings(max_examples=80, deadline=None)
@given(cuts=st.lists(st.integers(0, len(STREAM)), max_size=40))
def test_the_stream_gives_the_same_hands_wherever_it_is_cut(cuts):
    out = feed_in_chunks(STREAM, cuts)
    assert [(h.hand, h.frame_id) for h in out] == [("right", 1), ("left", 2), ("right", 3)]


@settings(max_examples=80, deadline=None)
@given(cuts=st.lists(st.integers(0, len(STREAM) + 5000), max_size=20))
def test_the_stream_survives_an_oversized_line(cuts):
    data = packet(1) + b"Right wrist:, " + b"9" * 5000 + b"\n" + packet(2)
    out = feed_in_chunks(data, [c for c in cuts if c <= len(data)])
    assert [type(x) for x in out] == [HtsHand, HtsError, HtsHand]
    assert "exceeds 2048 bytes" in str(out[1])
    assert [out[0].frame_id, out[2].frame_id] == [1, 2]


def test_the_stream_holds_at_most_one_line_and_says_so_once():
    stream, out = HtsStream(), []
    for _ in range(100):
        out += stream.feed(b"x" * 10_000)
        assert len(stream._partial) <= hts.MAX_LINE
    out += stream.feed(b"\n" + packet(5))
    assert [type(x) for x in out] == [HtsError, HtsHand] and out[1].frame_id == 5


def test_an_oversized_line_forgets_the_wrist_before_it():
    wrist, landmarks = packet(1).split(b"\n")[:2]
    out = HtsStream().feed(wrist + b"\n" + b"x" * 3000 + b"\n" + landmarks + b"\n")
    assert [type(x) for x in out] == [HtsError, HtsError]
    assert "no Right wrist line" in str(out[1])


# --- fuzz ----------------------------------------------------------------------------------

def parse_or_refuse(data: bytes) -> list[HtsHand]:
    """What parse_datagram gives, [] when it refuses; any other exception fails the test.
    Every hand it gives must make a HandFrame the bridge accepts."""
    try:
        hands = parse_datagram(data)
    except HtsError:
        hands = []
    for hand in hands:
        frame = hts_to_hand_frame(hand, seq=0, t=0.0, anchor_unity=ANCHOR)
        hs.decode_hand(hs.encode_hand(frame))
    out = HtsStream().feed(data)
    assert all(isinstance(x, HtsHand | HtsError) for x in out)
    return hands


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=5000))
def test_arbitrary_bytes_raise_nothing_but_hts_errors(data):
    parse_or_refuse(data)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_mutated_packets_raise_nothing_but_hts_errors(data):
    raw = bytearray(debug_form(EXAMPLE).encode())
    for _ in range(data.draw(st.integers(1, 6))):
        at = data.draw(st.integers(0, len(raw) - 1))
        edit = data.draw(st.sampled_from(["set", "insert", "delete"]))
        byte = data.draw(st.sampled_from(list(b"0123456789.,:-+eE |\n\xff ")) | st.integers(0, 255))
        if edit == "set":
            raw[at] = byte
        elif edit == "insert":
            raw.insert(at, byte)
        elif len(raw) > 1:
            del raw[at]
    parse_or_refuse(bytes(raw))


number_text = (st.floats(allow_nan=True, allow_infinity=True).map(str)
               | st.text("0123456789.-+eEnaifINF∞ ", max_size=8))


@settings(max_examples=200, deadline=None)
@given(position=st.lists(st.floats(-2.0, 2.0) | st.floats(-25.0, 25.0), min_size=3, max_size=3),
       q=unit_quaternions, norm=st.just(1.0) | st.floats(0.97, 1.03),
       odd=st.none() | st.tuples(st.integers(0, 6), number_text),
       count=st.sampled_from([63] * 8 + [62, 64]), size=st.floats(0.0, 0.25),
       seed=st.integers(0, 2**32 - 1))
def test_well_formed_lines_of_any_numbers_raise_nothing_but_hts_errors(
        position, q, norm, odd, count, size, seed):
    wrist = [f"{v:.4f}" for v in position] + [f"{v:.3f}" for v in norm * q]
    if odd is not None:
        wrist[odd[0]] = odd[1]
    landmarks = np.random.default_rng(seed).uniform(-size, size, count)
    text = (", ".join(["Right wrist:", *wrist]) + "\n"
            + ", ".join(["Right landmarks:", *(f"{v:.4f}" for v in landmarks)]))
    parse_or_refuse(text.encode())


# --- the HandFrame -------------------------------------------------------------------------

def test_the_hand_frame_has_the_streamed_joints_and_the_palm_on_the_rest():
    hand = example_hand()
    frame = hts_to_hand_frame(hand, seq=4, t=1.5, anchor_unity=ANCHOR)
    assert (frame.seq, frame.t, frame.hand, frame.tracked) == (4, 1.5, "right", True)
    np.testing.assert_array_equal(frame.anchor, ANCHOR)
    np.testing.assert_allclose(frame.joints[list(hts.STREAMED_JOINTS), :3],
                               world_landmarks(hand))
    palm = frame.joints[hs.PALM]
    np.testing.assert_allclose(frame.joints[:, 3:], np.tile(palm[3:], (hs.N_JOINTS, 1)))
    np.testing.assert_allclose(frame.joints[list(hts.METACARPALS)],
                               np.tile(palm, (4, 1)))
    assert frame.valid.tolist() == [j not in hts.METACARPALS for j in range(hs.N_JOINTS)]
    np.testing.assert_array_equal(frame.radii, np.full(hs.N_JOINTS, 0.008))
    decoded = hs.decode_hand(hs.encode_hand(frame))  # the bridge's own wire accepts it
    np.testing.assert_allclose(decoded.joints, frame.joints, atol=1e-6)


def test_the_palm_points_to_the_fingertips_and_out_of_the_palm():
    frame = hts_to_hand_frame(example_hand(), seq=0, t=0.0, anchor_unity=ANCHOR)
    palm = hs.unity_pose_to_matrix(frame.joints[hs.PALM])
    joints = np.array([hs.unity_to_robot_vector(p) for p in frame.joints[:, :3]])
    to_middle_tip = joints[15] - joints[hs.WRIST]
    assert palm[:3, 0] @ to_middle_tip / np.linalg.norm(to_middle_tip) > 0.9
    # The relaxed fingers curl toward the palm side, the thumb lies on the -y side of a
    # right hand (y = z x x).
    tips = joints[[10, 15, 20, 25]] - palm[:3, 3]
    assert (tips @ palm[:3, 2] > 0).all()
    assert (joints[5] - palm[:3, 3]) @ palm[:3, 1] < 0


def test_a_left_hand_is_the_mirror_of_a_right_hand():
    right = example_hand()
    mirror = np.diag([-1.0, 1.0, 1.0])  # Unity x
    world = world_landmarks(right) @ mirror
    left_wrist = np.concatenate([right.wrist[:3] @ mirror, [0.0, 0.0, 0.0, 1.0]])
    (left,) = parse_datagram(encode_hts("left", left_wrist, world))
    palm_r = hs.unity_pose_to_matrix(hts_to_hand_frame(right, 0, 0.0, ANCHOR).joints[0])
    palm_l = hs.unity_pose_to_matrix(hts_to_hand_frame(left, 0, 0.0, ANCHOR).joints[0])
    robot_mirror = np.diag([1.0, -1.0, 1.0])  # Unity x is robot -y
    np.testing.assert_allclose(palm_l[:3, 3], robot_mirror @ palm_r[:3, 3], atol=2e-4)
    # Mirrored, x and z stay the mirrors of each other's, y turns round.
    np.testing.assert_allclose(palm_l[:3, :3], robot_mirror @ palm_r[:3, :3] @ robot_mirror,
                               atol=2e-3)


# --- the palm model against Meta's hand skeleton (iwer) -----------------------------------

def load_derive_script():
    path = REPO_ROOT / "scripts" / "derive_hts_palm.py"
    spec = importlib.util.spec_from_file_location("derive_hts_palm", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def iwer():
    """(the derive script, its iwer poses): the same route to the skeleton."""
    script = load_derive_script()
    missing = script.iwer_missing()
    if missing:
        pytest.skip(f"needs iwer's hand skeleton: {missing}")
    return script, script.load_iwer_poses()


def test_iwer_has_the_poses_the_fit_uses(iwer):
    script, poses = iwer
    assert set(script.FIT_POSES) <= set(poses)


def test_the_true_palm_of_the_skeleton_has_the_bridges_axes(iwer):
    script, poses = iwer
    for name, hand in [(n, h) for n in script.FIT_POSES for h in ("left", "right")]:
        joints = script.skeleton(poses[name], hand)
        palm, points = joints[0], joints[:, :3, 3]
        along = points[12] - points[hs.WRIST]
        assert palm[:3, 0] @ along / np.linalg.norm(along) > 0.95, (name, hand)
        assert ((points[[10, 15, 20, 25]] - palm[:3, 3]) @ palm[:3, 2] > 0).all(), (name, hand)
        np.testing.assert_allclose(palm[:3, 3], 0.5 * (points[11] + points[12]))


def test_hts_py_holds_the_constants_the_script_derives(iwer):
    script, poses = iwer
    offset, quat = script.fit(poses)
    np.testing.assert_allclose(hts.PALM_OFFSET_RIGHT, offset, atol=1e-5)
    np.testing.assert_allclose(hts.PALM_ROTATION_RIGHT, quat, atol=1e-5)


@pytest.mark.parametrize("hand", ["left", "right"])
def test_the_hts_palm_is_within_2_mm_and_2_degrees_of_the_openxr_palm(iwer, hand):
    script, poses = iwer
    for name in script.FIT_POSES:
        mm, deg = script.hts_palm_error(script.skeleton(poses[name], hand), hand)
        assert mm <= 2.0 and deg <= 2.0, (name, hand, mm, deg)


def test_the_palm_moves_and_turns_with_the_hand(iwer):
    script, poses = iwer
    joints = script.skeleton(poses["pinch"], "right")
    turn = np.eye(4)
    turn[:3, :3] = quat_to_matrix([0.3, -0.5, 0.2, 0.8])
    turn[:3, 3] = [0.4, -0.1, 1.2]
    moved = turn @ joints
    (parsed,) = parse_datagram(script.hts_packet(moved, "right"))
    palm = hs.unity_pose_to_matrix(hts_to_hand_frame(parsed, 0, 0.0, ANCHOR).joints[0])
    assert np.linalg.norm(palm[:3, 3] - moved[0, :3, 3]) < 2e-3
    assert np.degrees(rotation_angle(moved[0, :3, :3].T @ palm[:3, :3])) < 2.0

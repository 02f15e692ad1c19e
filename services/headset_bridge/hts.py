"""Hand Tracking Streamer (HTS, a Meta Quest app) as a headset for the bridge, pure.

HTS sends each tracked hand as two text lines (UTF-8, values separated by ", "):

    Right wrist:, px, py, pz, qx, qy, qz, qw                  (position F4, quaternion F3)
    Right landmarks:, x0, y0, z0, ..., x20, y20, z20          (21 joints, F4)

The side is "Right" or "Left"; with the app's debug option each label carries a header,
"Right wrist | f = <frame id> | t = <send time, ns>:", the same on both lines of a packet.
Over UDP (port 9000) a datagram is one packet, its two lines joined by "\\n"; over TCP
every packet is followed by "\\n", so the stream is lines. A wrist line whose landmarks
line never comes (the app's landmark query failed) is no hand.

The wrist is a world pose in Unity axes; the landmarks are OpenXR joints 1-5, 7-10, 12-15,
17-20, 22-25 relative to the wrist, in the wrist's own axes (world = rotate(landmark,
wrist quaternion) + wrist position). There are no joint rotations, no palm (0) and no
index-to-little metacarpals (6, 11, 16, 21): the palm is estimated from the wrist and the
four proximal knuckles, which stay put while the fingers bend (see palm_pose).

A hand enters the bridge in robot axes (to_headset_hand: the one place HTS's Unity axes
are converted); hts_to_hand_frame gives our protocol's frame, for a capture.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Context, Decimal

import numpy as np

from services.headset_bridge.hand import HeadsetHand
from shared.geometry import make_pose, quat_to_matrix
from shared.headset import (
    N_JOINTS,
    WRIST,
    HandFrame,
    matrix_to_unity_pose,
    unity_to_robot_vector,
)

HTS_PORT = 9000  # the app's default UDP port
MAX_DATAGRAM = 4096
MAX_LINE = 2048  # bytes; a packet's longer (landmarks) line is under 700
MAX_QUAT_NORM_ERROR = 0.01  # the app's 3 decimals leave norms within about 0.002 of 1
MAX_LANDMARK_DISTANCE = 0.35  # m from the wrist: farther is no hand
MAX_WRIST_DISTANCE = 20.0  # m from the headset's origin: farther is no hand
MIN_PALM_LENGTH = 0.02  # m, wrist to middle knuckle (an adult's is 8-11 cm)
MIN_PALM_WIDTH = 0.01  # m, index+middle knuckles to ring+little, across the hand
JOINT_RADIUS = 0.008  # m; HTS sends no radii

# The OpenXR joints HTS streams, in its landmark order.
STREAMED_JOINTS = (1, 2, 3, 4, 5, 7, 8, 9, 10, 12, 13, 14, 15, 17, 18, 19, 20, 22, 23, 24, 25)
METACARPALS = (6, 11, 16, 21)  # index to little: not streamed
KNUCKLES = (7, 12, 17, 22)  # proximal joints of index, middle, ring, little
_LANDMARK_ROW = {joint: row for row, joint in enumerate(STREAMED_JOINTS)}
_KNUCKLE_ROWS = [_LANDMARK_ROW[j] for j in KNUCKLES]
_VALUES = {"wrist": 7, "landmarks": 3 * len(STREAMED_JOINTS)}
_SIDES = {"Right": "right", "Left": "left"}
_DECIMAL = Context(prec=80, rounding=ROUND_HALF_UP)  # room for any float32 to 4 decimals
_MAX_ENCODED = 1e6  # m: far beyond any hand, well within a float32

# The palm in the landmark frame of a right hand, from Meta's hand skeleton (the relaxed,
# pinch and point poses of iwer 2.5.0, node_modules/iwer/lib/device/configs/hand), as
# printed by scripts/derive_hts_palm.py: the position in units of the wrist-to-middle-
# knuckle length, the rotation as a quaternion (x, y, z, w). A left hand is the mirror.
PALM_OFFSET_RIGHT = np.array([0.683631, 0.000885157, 0.0393365])
PALM_ROTATION_RIGHT = np.array([-0.0708417, 0.0138951, 0.00805452, 0.997358])
# A left hand is a mirrored right hand: in the landmark frame the mirror flips y.
_MIRROR = np.diag([1.0, -1.0, 1.0])


class HtsError(ValueError):
    """Input that is not what HTS sends; the text says what is wrong."""


@dataclass(frozen=True, eq=False)
class HtsHand:
    """One hand of one HTS packet. hand: "left" or "right". wrist: (7,) Unity world pose
    (quaternion normalised: the app rounds it to 3 decimals). landmarks: (21, 3) the
    streamed joints (STREAMED_JOINTS) relative to the wrist, in its axes (Unity), m.
    frame_id, send_time_ns: the debug header's f and t, None without it."""

    hand: str
    wrist: np.ndarray
    landmarks: np.ndarray
    frame_id: int | None = None
    send_time_ns: int | None = None


@dataclass(frozen=True, eq=False)
class _Line:
    """One parsed line: side ("right"/"left"), kind ("wrist"/"landmarks"), its values."""

    side: str
    kind: str
    values: np.ndarray
    frame_id: int | None
    send_time_ns: int | None

    @property
    def name(self) -> str:
        return f"{self.side.capitalize()} {self.kind}"


# --- parsing -----------------------------------------------------------------------------

_LABEL = re.compile(r"(Right|Left) (wrist|landmarks)(?: \| f = ([0-9]+) \| t = ([0-9]+))?")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
# How C# and Python spell what is not a finite number (after any sign).
_NON_FINITE = {"nan", "inf", "infinity", "∞"}


def _shown(text: str, limit: int = 40) -> str:
    """text for an error message: quoted, cut short."""
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _number(name: str, index: int, field: str) -> float:
    s = field.strip()
    if s.lower().lstrip("+-") in _NON_FINITE:
        raise HtsError(f"{name}: value {index + 1} is {s}, not a finite number")
    if not _NUMBER.fullmatch(s):
        raise HtsError(f"{name}: value {index + 1} {_shown(s)} is not a number")
    v = float(s)
    if not math.isfinite(v):
        raise HtsError(f"{name}: value {index + 1} {_shown(s)} is not a finite number")
    return v


def _check_wrist(name: str, pose: np.ndarray) -> np.ndarray:
    distance = math.hypot(*pose[:3])  # hypot: no overflow on huge finite numbers
    if distance > MAX_WRIST_DISTANCE:
        raise HtsError(f"{name}: position {distance:.4g} m from the origin, more than "
                       f"{MAX_WRIST_DISTANCE} m")
    norm = math.hypot(*pose[3:])
    if abs(norm - 1.0) > MAX_QUAT_NORM_ERROR:
        raise HtsError(f"{name}: quaternion norm {norm:.4g}, expected 1 "
                       f"(within {MAX_QUAT_NORM_ERROR:.0%})")
    return np.concatenate([pose[:3], pose[3:] / norm])


def _check_landmarks(name: str, values: np.ndarray) -> np.ndarray:
    landmarks = values.reshape(len(STREAMED_JOINTS), 3)
    distance = np.hypot(np.hypot(landmarks[:, 0], landmarks[:, 1]), landmarks[:, 2])
    far = int(np.argmax(distance))
    if distance[far] > MAX_LANDMARK_DISTANCE:
        raise HtsError(f"{name}: landmark {far} (OpenXR joint {STREAMED_JOINTS[far]}) is "
                       f"{distance[far]:.3f} m from the wrist, more than "
                       f"{MAX_LANDMARK_DISTANCE} m")
    # Distances and cross-product lengths do not depend on the axes, so the landmark
    # frame's sizes can be checked in the wrist's (left-handed) axes.
    length, width = _palm_span(landmarks[0], landmarks[_KNUCKLE_ROWS])
    if length < MIN_PALM_LENGTH or width < MIN_PALM_WIDTH:
        raise HtsError(f"{name}: the wrist and knuckles span no palm (wrist to middle "
                       f"knuckle {length * 1000:.1f} mm, across {width * 1000:.1f} mm)")
    return landmarks


def _parse_line(raw: bytes) -> _Line:
    if len(raw) > MAX_LINE:
        raise HtsError(f"line of {len(raw)} bytes exceeds {MAX_LINE} bytes")
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError as exc:
        raise HtsError(f"line is not UTF-8 (byte {exc.start})") from None
    label, colon, rest = text.partition(":")
    match = _LABEL.fullmatch(label.strip())
    if not colon or match is None:
        raise HtsError(f"unknown label {_shown(label)} (expected 'Right wrist:', "
                       "'Left landmarks:', or those with a '| f = .. | t = ..' header)")
    side, kind, frame_id, send_time = match.groups()
    name = f"{side} {kind}"
    fields = rest.split(",")
    if fields[0].strip():
        raise HtsError(f"{name}: expected ', ' after the label, got {_shown(fields[0])}")
    if len(fields) - 1 != _VALUES[kind]:
        raise HtsError(f"{name}: expected {_VALUES[kind]} values, got {len(fields) - 1}")
    values = np.array([_number(name, i, f) for i, f in enumerate(fields[1:])])
    values = _check_wrist(name, values) if kind == "wrist" else _check_landmarks(name, values)
    return _Line(_SIDES[side], kind, values, None if frame_id is None else int(frame_id),
                 None if send_time is None else int(send_time))


class _Pairer:
    """Pairs each landmarks line with the wrist line of the same side just before it; the
    one path from lines to hands, for a datagram and for the TCP stream."""

    def __init__(self) -> None:
        self._wrist: _Line | None = None

    def reset(self) -> None:
        self._wrist = None

    def take(self, raw: bytes) -> HtsHand | None:
        """The hand this line completes, if any; a bad line forgets the pending wrist."""
        try:
            line = _parse_line(raw)
            return self._pair(line)
        except HtsError:
            self.reset()
            raise

    def _pair(self, line: _Line) -> HtsHand | None:
        if line.kind == "wrist":
            self._wrist = line  # a wrist line without landmarks before it is dropped
            return None
        wrist, self._wrist = self._wrist, None
        if wrist is None or wrist.side != line.side:
            side = line.side.capitalize()
            raise HtsError(f"{line.name} with no {side} wrist line just before it")
        if (wrist.frame_id, wrist.send_time_ns) != (line.frame_id, line.send_time_ns):
            raise HtsError(f"{line.name} header (f = {line.frame_id}, t = "
                           f"{line.send_time_ns}) does not match its wrist line's (f = "
                           f"{wrist.frame_id}, t = {wrist.send_time_ns})")
        return HtsHand(line.side, wrist.values, line.values, line.frame_id, line.send_time_ns)


def parse_datagram(data: bytes) -> list[HtsHand]:
    """The hands in one UDP datagram (normally one); HtsError at the first bad line."""
    if len(data) > MAX_DATAGRAM:
        raise HtsError(f"datagram of {len(data)} bytes exceeds {MAX_DATAGRAM} bytes")
    pairer = _Pairer()
    hands = []
    for raw in data.split(b"\n"):
        if raw.strip() and (hand := pairer.take(raw)) is not None:
            hands.append(hand)
    return hands


class HtsStream:
    """The TCP form: bytes as they arrive, cut anywhere; whole lines are parsed, the rest
    is kept (at most MAX_LINE bytes). A longer line is an error and is skipped up to the
    next newline; the stream goes on."""

    def __init__(self) -> None:
        self._pairer = _Pairer()
        self._partial = bytearray()
        self._skipping = False

    def feed(self, data: bytes) -> list[HtsHand | HtsError]:
        """The hands completed and the errors met in this chunk, in stream order."""
        out: list[HtsHand | HtsError] = []
        *lines, tail = bytes(data).split(b"\n")
        for piece in lines:
            self._extend(piece, out)
            self._end_line(out)
        self._extend(tail, out)
        return out

    def _extend(self, piece: bytes, out: list) -> None:
        if self._skipping:
            return
        self._partial += piece[:MAX_LINE + 1 - len(self._partial)]  # never grows past this
        if len(self._partial) > MAX_LINE:
            out.append(HtsError(f"line exceeds {MAX_LINE} bytes; skipped to the next "
                                "newline"))
            self._partial.clear()
            self._skipping = True
            self._pairer.reset()

    def _end_line(self, out: list) -> None:
        raw = bytes(self._partial)
        self._partial.clear()
        if self._skipping or not raw.strip():
            self._skipping = False
            return
        try:
            hand = self._pairer.take(raw)
        except HtsError as exc:
            out.append(exc)
            return
        if hand is not None:
            out.append(hand)


# --- the palm model ------------------------------------------------------------------------

def _palm_span(wrist: np.ndarray, knuckles: np.ndarray) -> tuple[float, float]:
    """(wrist to middle knuckle length, the across-the-hand vector's part normal to it)."""
    along = knuckles[1] - wrist
    length = float(np.linalg.norm(along))
    across = _across(knuckles)
    width = float(np.linalg.norm(np.cross(across, along))) / length if length > 0 else 0.0
    return length, width


def _across(knuckles: np.ndarray) -> np.ndarray:
    """Across the hand toward the thumb side: index + middle knuckles minus ring + little
    (all four, so that one knuckle's noise moves it less)."""
    index, middle, ring, little = knuckles
    return index + middle - ring - little


def landmark_frame(points_robot: np.ndarray, hand: str) -> tuple[np.ndarray, float]:
    """The frame of a hand's rigid points and its size: (4x4 in robot axes, wrist-to-middle-
    knuckle length). points_robot: (26, 3) OpenXR joint positions (only the wrist and the
    knuckles are read). Origin the wrist, x toward the middle knuckle, z out of the palm
    (normal to x and the across-the-hand direction), y = z x x."""
    wrist, knuckles = points_robot[WRIST], points_robot[list(KNUCKLES)]
    along = knuckles[1] - wrist
    length = float(np.linalg.norm(along))
    x = along / length
    # Index toward thumb, fingers along x: out of the palm is across x x on a right hand
    # and x x across on a left one (mirror images).
    normal = np.cross(_across(knuckles), x) if hand == "right" else np.cross(x, _across(knuckles))
    z = normal / np.linalg.norm(normal)
    return make_pose(wrist, np.column_stack([x, np.cross(z, x), z])), length


def palm_in_landmark_frame(hand: str) -> tuple[np.ndarray, np.ndarray]:
    """(position in units of the wrist-to-middle-knuckle length (3,), rotation (3, 3)) of
    the OpenXR palm in the landmark frame; the left hand's mirrors the right's."""
    rotation = quat_to_matrix(PALM_ROTATION_RIGHT)
    if hand == "right":
        return PALM_OFFSET_RIGHT.copy(), rotation
    return _MIRROR @ PALM_OFFSET_RIGHT, _MIRROR @ rotation @ _MIRROR


def palm_pose(points_robot: np.ndarray, hand: str) -> np.ndarray:
    """The palm (4x4, robot axes: x toward the fingertips, z out of the palm, at the centre
    of the middle metacarpal) from the wrist and knuckle positions (26, 3), robot axes."""
    frame, length = landmark_frame(points_robot, hand)
    offset, rotation = palm_in_landmark_frame(hand)
    return frame @ make_pose(offset * length, rotation)


# --- to the bridge's hand -------------------------------------------------------------------

def world_landmarks(hand: HtsHand) -> np.ndarray:
    """(21, 3) the streamed joints' world positions, Unity axes."""
    rotation = quat_to_matrix(hand.wrist[3:])  # Unity's quaternion rotates Unity vectors
    return hand.landmarks @ rotation.T + hand.wrist[:3]


def to_headset_hand(hand: HtsHand, seq: int, t: float) -> HeadsetHand:
    """An HTS hand in robot axes, in the headset's world: the 21 streamed joints at their
    world positions, the palm rebuilt (palm_pose), the 4 missing metacarpals invalid at
    the palm's pose. HTS has no joint rotations: every joint gets the palm's."""
    points = np.zeros((N_JOINTS, 3))
    points[list(STREAMED_JOINTS)] = unity_to_robot_vector(world_landmarks(hand))
    palm = palm_pose(points, hand.hand)
    joints = np.repeat(palm[None], N_JOINTS, axis=0)
    joints[list(STREAMED_JOINTS), :3, 3] = points[list(STREAMED_JOINTS)]
    valid = np.ones(N_JOINTS, dtype=bool)
    valid[list(METACARPALS)] = False
    return HeadsetHand(seq=seq, t=t, hand=hand.hand, tracked=True, joints=joints,
                       radii=np.full(N_JOINTS, JOINT_RADIUS), valid=valid)


def hts_to_hand_frame(hand: HtsHand, seq: int, t: float, anchor_unity) -> HandFrame:
    """An HTS hand as our protocol's HandFrame (Unity axes, what a capture stores), with
    the anchor's pose in Unity axes."""
    seen = to_headset_hand(hand, seq, t)
    return HandFrame(seq=seq, t=t, hand=hand.hand, tracked=True,
                     anchor=np.asarray(anchor_unity, dtype=float),
                     joints=matrix_to_unity_pose(seen.joints), radii=seen.radii,
                     valid=seen.valid)


# --- what the app sends (for tests and a simulated HTS) ------------------------------------

def _csharp_fixed(value: float, decimals: int) -> str:
    """value as the app prints a C# float with "F<decimals>" (the .NET Framework / Mono
    formatter that Unity builds on): the float32 value to 7 significant digits, then to the
    decimals, half away from zero, and no minus sign on a zero."""
    exact = Decimal(float(np.float32(value)))
    if exact:
        exact = _DECIMAL.quantize(exact, Decimal(1).scaleb(exact.adjusted() - 6))
    d = _DECIMAL.quantize(exact, Decimal(1).scaleb(-decimals))
    return f"{abs(d) if d == 0 else d:f}"


def _label(side: str, kind: str, frame_id: int | None, send_time_ns: int | None) -> str:
    if frame_id is None and send_time_ns is None:
        return f"{side} {kind}:"
    if frame_id is None or send_time_ns is None:
        raise ValueError("the debug header needs both frame_id and send_time_ns")
    return f"{side} {kind} | f = {int(frame_id)} | t = {int(send_time_ns)}:"


def encode_hts(hand: str, wrist_unity7, world_positions_unity, frame_id: int | None = None,
               send_time_ns: int | None = None) -> bytes:
    """One packet as the app sends it over UDP (over TCP: this + b"\\n"). wrist_unity7: the
    wrist's world pose; world_positions_unity: (26, 3) OpenXR joints or (21, 3) streamed
    joints, world positions, Unity axes. Landmarks go out relative to the wrist, in its
    axes, rounded as the app rounds them."""
    if hand not in ("left", "right"):
        raise ValueError(f"hand {hand!r} is not 'left' or 'right'")
    wrist = np.asarray(wrist_unity7, dtype=float)
    world = np.asarray(world_positions_unity, dtype=float)
    if world.shape == (N_JOINTS, 3):
        world = world[list(STREAMED_JOINTS)]
    if wrist.shape != (7,) or world.shape != (len(STREAMED_JOINTS), 3):
        raise ValueError("expected a (7,) wrist pose and (26, 3) or (21, 3) positions")
    if not (np.abs(wrist[:3]).max(initial=0) < _MAX_ENCODED
            and np.abs(world).max(initial=0) < _MAX_ENCODED and np.isfinite(wrist).all()):
        raise ValueError(f"wrist pose or positions not finite or beyond {_MAX_ENCODED:g} m")
    local = (world - wrist[:3]) @ quat_to_matrix(wrist[3:])  # rows: R^T (p - wrist)
    side = hand.capitalize()
    wrist_values = [_csharp_fixed(v, 4) for v in wrist[:3]] + \
        [_csharp_fixed(v, 3) for v in wrist[3:] / np.linalg.norm(wrist[3:])]
    wrist_line = ", ".join([_label(side, "wrist", frame_id, send_time_ns), *wrist_values])
    landmarks_line = ", ".join([_label(side, "landmarks", frame_id, send_time_ns),
                                *(_csharp_fixed(v, 4) for v in local.ravel())])
    return f"{wrist_line}\n{landmarks_line}".encode()


"""The WebXR page's side of the bridge, pure: its WebSocket messages and its frames.

The page (services/headset_bridge/web/) sends each XR frame's hand joints as WebXR gives
them: 25 joints per hand (XRHand order, wrist first, no palm), each a 4x4 column-major
matrix in the page's reference space ('local-floor': right-handed, y up, -z forward,
metres). Here they become the bridge's HeadsetHand (hand.py: 26 OpenXR joints in robot
axes, in the page's space), which the calibrated anchor turns into the robot base frame:

- WebXR joint i is OpenXR joint i + 1; the palm (OpenXR 0) is rebuilt as OpenXR defines it,
  at the centre of the middle finger's metacarpal bone, with that bone's orientation;
- every joint's axes are turned into the bridge's palm convention (x toward the fingertips,
  z out of the palm): a WebXR joint has +y out of the back of the hand and +z toward the
  wrist;
- the anchor (the robot base's pose in the page's space) comes from calibration.

Unity axes appear only in `page_hand_to_frame`, our protocol's frame for a capture.

All messages are msgpack maps, binary arrays little-endian float32, at most
MAX_MESSAGE bytes; anything else is refused with a PageError naming what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

from services.headset_bridge.hand import HeadsetHand
from shared import headset as hs
from shared.geometry import matrix_to_quat

PAGE_PROTOCOL = 1
WEBXR_JOINTS = 25
MIDDLE_METACARPAL, MIDDLE_PROXIMAL = 10, 11  # WebXR indices
THUMB_TIP, INDEX_TIP = hs.THUMB_TIP - 1, hs.INDEX_TIP - 1  # WebXR indices
MAX_MESSAGE = 8192
MAX_HANDS = 2
MAX_REACH_M = 20.0  # a joint farther than this from the space's origin is not a hand
CALIBRATION_METHODS = ("touch", "robot")
CALIBRATION_ACTIONS = ("start", "undo", "cancel", "check")
SESSION_STATES = ("started", "ended")

# A WebXR vector (x right, y up, z backward) in robot axes (x forward, y left, z up).
WEBXR_TO_ROBOT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# A WebXR joint's axes -> the bridge's hand axes: x = -z_j (toward the fingertips),
# y = x_j, z = -y_j (out of the palm). Columns: the new axes in the joint's axes.
JOINT_TO_HAND_AXES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


class PageError(ValueError):
    """A page message that is not valid; the text says why."""


# --- frames ------------------------------------------------------------------------------

def webxr_to_robot_axes(t_webxr: np.ndarray) -> np.ndarray:
    """A WebXR 4x4 pose (page space) as a 4x4 in robot axes: the same body frame, its
    position and axes written in the other axes of the same space."""
    out = np.eye(4)
    out[:3, :3] = WEBXR_TO_ROBOT @ t_webxr[:3, :3]
    out[:3, 3] = WEBXR_TO_ROBOT @ t_webxr[:3, 3]
    return out


def robot_axes_to_webxr(t_robot: np.ndarray) -> np.ndarray:
    """The inverse: a body frame given in robot axes (the ghost gripper's TCP frame), as
    the page's three.js places it."""
    out = np.eye(4)
    out[:3, :3] = WEBXR_TO_ROBOT.T @ t_robot[:3, :3]
    out[:3, 3] = WEBXR_TO_ROBOT.T @ t_robot[:3, 3]
    return out


def webxr_point_to_robot_axes(p) -> np.ndarray:
    return WEBXR_TO_ROBOT @ np.asarray(p, dtype=float)


def webxr_point(p_robot_axes) -> np.ndarray:
    """A point given in robot axes, in the page's WebXR axes."""
    return WEBXR_TO_ROBOT.T @ np.asarray(p_robot_axes, dtype=float)


def matrix_to_pose7(t: np.ndarray) -> list[float]:
    """(x, y, z, qx, qy, qz, qw) of a 4x4, as the page's three.js takes a pose."""
    return [float(x) for x in (*t[:3, 3], *matrix_to_quat(t[:3, :3]))]


def _orthonormal(r: np.ndarray) -> np.ndarray:
    """The rotations nearest to r (n, 3, 3) (float32 matrices are a little off)."""
    u, _, vt = np.linalg.svd(r)
    fix = np.ones((len(r), 3))
    fix[:, 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[:, None, :]) @ vt


def joint_matrices(poses: np.ndarray) -> np.ndarray:
    """(25, 16) column-major WebXR matrices -> (25, 4, 4) poses in robot axes, each joint's
    axes turned into the bridge's hand convention."""
    m = poses.reshape(WEBXR_JOINTS, 4, 4).transpose(0, 2, 1)
    out = np.repeat(np.eye(4)[None], WEBXR_JOINTS, axis=0)
    out[:, :3, :3] = WEBXR_TO_ROBOT @ _orthonormal(m[:, :3, :3]) @ JOINT_TO_HAND_AXES
    out[:, :3, 3] = m[:, :3, 3] @ WEBXR_TO_ROBOT.T
    return out


def openxr_skeleton(poses: np.ndarray) -> np.ndarray:
    """(25, 16) WebXR matrices -> (26, 4, 4) OpenXR joints (palm rebuilt), robot axes."""
    joints = joint_matrices(poses)
    palm = joints[MIDDLE_METACARPAL].copy()
    palm[:3, 3] = 0.5 * (joints[MIDDLE_METACARPAL, :3, 3] + joints[MIDDLE_PROXIMAL, :3, 3])
    return np.concatenate([palm[None], joints])


@dataclass(frozen=True, eq=False)
class PageHand:
    """One hand of one XR frame as the page saw it: poses (25, 16) WebXR matrices,
    radii (25,), valid (25,) flags."""

    hand: str
    tracked: bool
    poses: np.ndarray
    radii: np.ndarray
    valid: np.ndarray

    def fingertips(self) -> tuple[np.ndarray, np.ndarray]:
        """Thumb and index fingertip positions, robot axes, page space (for pinches)."""
        m = self.poses.reshape(WEBXR_JOINTS, 4, 4)
        return (webxr_point_to_robot_axes(m[THUMB_TIP, 3, :3]),
                webxr_point_to_robot_axes(m[INDEX_TIP, 3, :3]))


def to_headset_hand(hand: PageHand, seq: int, t: float) -> HeadsetHand:
    """A page hand as OpenXR's 26 joints in robot axes, in the page's space. The palm is
    valid when both joints it is built from are."""
    valid = np.concatenate([[hand.valid[MIDDLE_METACARPAL] and hand.valid[MIDDLE_PROXIMAL]],
                            hand.valid])
    radii = np.concatenate([[hand.radii[MIDDLE_METACARPAL]], hand.radii])
    return HeadsetHand(seq=seq, t=t, hand=hand.hand, tracked=hand.tracked,
                       joints=openxr_skeleton(hand.poses), radii=radii,
                       valid=valid.astype(bool))


def page_hand_to_frame(hand: PageHand, seq: int, t: float, anchor: np.ndarray
                       ) -> hs.HandFrame:
    """A page hand as our protocol's HandFrame (what a capture stores); anchor: the robot
    base's pose in the page space (4x4, robot axes)."""
    return to_headset_hand(hand, seq, t).unity_frame(anchor)


# --- messages ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class HandsMessage:
    """One XR frame: seq (the page's frame counter), t (its time, s, page clock), the
    hands it tracks (none when both are lost)."""

    seq: int
    t: float
    hands: tuple[PageHand, ...]


@dataclass(frozen=True)
class SessionMessage:
    state: str  # started | ended
    mode: str


@dataclass(frozen=True)
class CalibrateMessage:
    action: str  # start | undo | cancel | check
    method: str  # touch | robot


@dataclass(frozen=True)
class DrawnMessage:
    """What the page drew at its last frame (a report for logs and tests)."""

    seq: int
    ghost: bool
    heading: bool
    state: str


@dataclass(frozen=True)
class MenuRequest:
    """The page asks what its controls offer: the catalog's objects, the one held, the
    holding hand (the bridge answers with a "menu" message)."""


@dataclass(frozen=True)
class ObjectMessage:
    """The person says which object they hold (the XR panel's object button)."""

    name: str


@dataclass(frozen=True)
class HoldingHandMessage:
    """The person says which hand holds the object; the other one presses the controls."""

    hand: str


_FIELDS = {
    "hands": {"seq", "t", "hands"},
    "session": {"state", "mode"},
    "calibrate": {"action", "method"},
    "drawn": {"seq", "ghost", "heading", "state"},
    "menu": set(),
    "object": {"name"},
    "hand": {"hand"},
}
_HAND_FIELDS = {"hand", "tracked", "poses", "radii", "valid"}


def decode_page_message(data: bytes):
    """A message from the page, validated; PageError says what is wrong."""
    if not isinstance(data, bytes | bytearray):
        raise PageError("text message: the page sends binary msgpack")
    body = hs.versioned_map(bytes(data), MAX_MESSAGE, PAGE_PROTOCOL, PageError, "message")
    kind = body.get("type")
    if not isinstance(kind, str) or kind not in _FIELDS:
        raise PageError(f"message type {kind!r} is not one of {sorted(_FIELDS)}")
    _check_fields(body, _FIELDS[kind] | {"v", "type"}, kind)
    if kind == "hands":
        return _hands(body)
    if kind == "session":
        return SessionMessage(_choice(body, "state", SESSION_STATES), _text(body, "mode"))
    if kind == "calibrate":
        return CalibrateMessage(_choice(body, "action", CALIBRATION_ACTIONS),
                                _choice(body, "method", CALIBRATION_METHODS))
    if kind == "menu":
        return MenuRequest()
    if kind == "object":
        return ObjectMessage(_text(body, "name"))
    if kind == "hand":
        return HoldingHandMessage(_choice(body, "hand", hs.HANDS))
    return DrawnMessage(_count(body, "seq"), _flag(body, "ghost"), _flag(body, "heading"),
                        _text(body, "state"))


def _check_fields(body: dict, fields: set[str], what: str) -> None:
    missing = sorted(fields - set(body))
    if missing:
        raise PageError(f"{what}: missing field {missing[0]}")
    extra = sorted(str(k) for k in set(body) - fields)
    if extra:
        raise PageError(f"{what}: unknown field {extra[0]}")


def _hands(body: dict) -> HandsMessage:
    hands = body["hands"]
    if not isinstance(hands, list) or len(hands) > MAX_HANDS:
        raise PageError(f"hands: expected a list of at most {MAX_HANDS} hands")
    parsed = tuple(_hand(h, i) for i, h in enumerate(hands))
    if len({h.hand for h in parsed}) != len(parsed):
        raise PageError("hands: the same hand twice")
    t = body["t"]
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise PageError(f"t: expected a finite number, got {t!r}")
    return HandsMessage(_count(body, "seq"), float(t), parsed)


def _hand(h, i: int) -> PageHand:
    if not isinstance(h, dict):
        raise PageError(f"hands[{i}]: expected a map")
    _check_fields(h, _HAND_FIELDS, f"hands[{i}]")
    if h["hand"] not in hs.HANDS:
        raise PageError(f"hands[{i}].hand: {h['hand']!r} is not one of {list(hs.HANDS)}")
    poses = _floats(f"hands[{i}].poses", h["poses"], WEBXR_JOINTS * 16)
    poses = poses.reshape(WEBXR_JOINTS, 16)  # as PageHand documents it
    valid = h["valid"]
    if not isinstance(valid, bytes) or len(valid) != WEBXR_JOINTS:
        size = len(valid) if isinstance(valid, bytes) else type(valid).__name__
        raise PageError(f"hands[{i}].valid: expected {WEBXR_JOINTS} bytes of flags, "
                        f"got {size}")
    _check_matrices(f"hands[{i}].poses", poses.reshape(WEBXR_JOINTS, 4, 4))
    return PageHand(hand=h["hand"], tracked=_flag(h, "tracked"), poses=poses,
                    radii=_floats(f"hands[{i}].radii", h["radii"], WEBXR_JOINTS),
                    valid=np.frombuffer(valid, dtype=np.uint8).astype(bool))


def _check_matrices(name: str, m: np.ndarray) -> None:
    """Each column-major 4x4 must be a rigid transform within float32 rounding."""
    rot = m[:, :3, :3]
    err = np.abs(np.einsum("nij,nkj->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((err > 1e-3) | (np.abs(m[:, :3, 3]).max(axis=1) > 1e-6)
                         | (np.abs(m[:, 3, 3] - 1.0) > 1e-6))
    if bad.size:
        raise PageError(f"{name}: joint {int(bad[0])} is not a rigid transform")
    far = np.flatnonzero(np.linalg.norm(m[:, 3, :3], axis=1) > MAX_REACH_M)
    if far.size:
        raise PageError(f"{name}: joint {int(far[0])} is more than {MAX_REACH_M:.0f} m away")


def _floats(name: str, v, count: int) -> np.ndarray:
    return hs.float32s(name, v, count, PageError)


def _count(body: dict, name: str) -> int:
    v = body[name]
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise PageError(f"{name}: expected a non-negative integer, got {v!r}")
    return v


def _flag(body: dict, name: str) -> bool:
    if not isinstance(body[name], bool):
        raise PageError(f"{name}: expected true/false")
    return body[name]


def _text(body: dict, name: str, limit: int = 64) -> str:
    v = body[name]
    if not isinstance(v, str) or len(v) > limit:
        raise PageError(f"{name}: expected a string of at most {limit} characters")
    return v


def _choice(body: dict, name: str, choices: tuple[str, ...]) -> str:
    v = body[name]
    if v not in choices:
        raise PageError(f"{name}: {v!r} is not one of {list(choices)}")
    return v


def encode_page_hands(seq: int, t: float, hands: list[PageHand]) -> bytes:
    """The page's hands message (tests, and a scripted page)."""
    return msgpack.packb({
        "v": PAGE_PROTOCOL, "type": "hands", "seq": seq, "t": t,
        "hands": [{"hand": h.hand, "tracked": h.tracked,
                   "poses": np.ascontiguousarray(h.poses, dtype="<f4").tobytes(),
                   "radii": np.ascontiguousarray(h.radii, dtype="<f4").tobytes(),
                   "valid": np.asarray(h.valid, dtype=np.uint8).tobytes()} for h in hands],
    }, use_bin_type=True)


def encode_to_page(kind: str, **fields) -> bytes:
    """A bridge -> page message (preview, calibration, status, refused)."""
    return msgpack.packb({"v": PAGE_PROTOCOL, "type": kind, **fields}, use_bin_type=True)

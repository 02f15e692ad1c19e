"""The headset wire protocol (docs/headset-protocol.md) and the headset <-> robot frames.

A headset (the Quest app, the simulated headset in simbot, or a capture being replayed)
sends hand frames to the bridge; the bridge sends grasp previews back. Both are msgpack
maps in UDP datagrams. Everything a headset sends is in its own frame (Unity: left-handed,
Y up, metres); the robot base frame is right-handed, Z up, X forward.

Conversion (the ROS-TCP-Connector convention): a Unity vector (x, y, z) is the robot
vector (z, -x, y); a Unity quaternion (qx, qy, qz, qw) is the robot quaternion
(-qz, qx, -qy, qw). A pose relative to the calibration anchor (placed on the robot base
origin, its axes on the robot's) is then the pose in the robot base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import msgpack
import numpy as np

from shared.geometry import make_pose, matrices_to_quats, quat_to_matrix
from shared.jit import kernel

PROTOCOL_VERSION = 1
N_JOINTS = 26  # OpenXR hand joints: 0 palm, 1 wrist, 2-5 thumb, 6-10 index, ... 21-25 little
PALM, WRIST = 0, 1
THUMB_TIP, INDEX_TIP = 5, 10
MAX_DATAGRAM = 4096
HANDS = ("left", "right")
# m from the headset's origin: farther is no hand and no anchor (beyond any room; above
# the 20 m that the page and HTS allow, plus a hand, so that their captures replay).
MAX_RANGE_M = 25.0


class HeadsetError(ValueError):
    """A datagram that is not a valid message of the protocol; the text says why."""


# --- frames ------------------------------------------------------------------------------
# Unity axes (x right, y up, z forward) to robot axes (x forward, y left, z up): the one place
# this map is written. Each function takes one vector, quaternion or pose, or a stack of
# them (a whole skeleton at once).

# Each map is a gather and a sign: the same values as writing the components out, negation
# and multiplying by 1 being exact, in two array operations for any stack.
_TO_ROBOT, _TO_ROBOT_SIGN = [2, 0, 1], np.array([1.0, -1.0, 1.0])
_TO_UNITY, _TO_UNITY_SIGN = [1, 2, 0], np.array([-1.0, 1.0, 1.0])
_QUAT_TO_ROBOT, _QUAT_TO_ROBOT_SIGN = [2, 0, 1, 3], np.array([-1.0, 1.0, -1.0, 1.0])
_QUAT_TO_UNITY, _QUAT_TO_UNITY_SIGN = [1, 2, 0, 3], np.array([1.0, -1.0, -1.0, 1.0])
_TO_ROBOT_AT, _QUAT_TO_ROBOT_AT = np.array(_TO_ROBOT), np.array(_QUAT_TO_ROBOT)  # compiled


def unity_to_robot_vector(v) -> np.ndarray:
    """(..., 3) Unity vectors in robot axes: (x, y, z) -> (z, -x, y)."""
    return np.asarray(v, dtype=float)[..., _TO_ROBOT] * _TO_ROBOT_SIGN


def robot_to_unity_vector(v) -> np.ndarray:
    """(..., 3) robot-axes vectors in Unity axes: the inverse, (x, y, z) -> (-y, z, x)."""
    return np.asarray(v, dtype=float)[..., _TO_UNITY] * _TO_UNITY_SIGN


def unity_to_robot_quat(q) -> np.ndarray:
    """(..., 4) Unity quaternions (x, y, z, w) in robot axes: (-qz, qx, -qy, qw). The vector
    part is a rotation axis: it maps as a vector, and flips with the handedness."""
    return np.asarray(q, dtype=float)[..., _QUAT_TO_ROBOT] * _QUAT_TO_ROBOT_SIGN


def robot_to_unity_quat(q) -> np.ndarray:
    """(..., 4) robot-axes quaternions in Unity axes: the inverse, (qy, -qz, -qx, qw)."""
    return np.asarray(q, dtype=float)[..., _QUAT_TO_UNITY] * _QUAT_TO_UNITY_SIGN


def unity_pose_to_matrix(pose7) -> np.ndarray:
    """A Unity pose (px, py, pz, qx, qy, qz, qw) as a right-handed 4x4 in robot axes."""
    p = np.asarray(pose7, dtype=float)
    return make_pose(unity_to_robot_vector(p[:3]), quat_to_matrix(unity_to_robot_quat(p[3:])))


def matrix_to_unity_pose(t: np.ndarray) -> np.ndarray:
    """Robot-axes poses (..., 4, 4) as Unity poses (..., 7)."""
    t = np.asarray(t, dtype=float)
    return np.concatenate([robot_to_unity_vector(t[..., :3, 3]),
                           robot_to_unity_quat(matrices_to_quats(t[..., :3, :3]))], axis=-1)


def relative_to_anchor(anchor_unity7, pose_unity7) -> np.ndarray:
    """The robot-base-frame pose (4x4) of a headset pose, given the anchor's headset pose."""
    anchor = unity_pose_to_matrix(anchor_unity7)
    return np.linalg.inv(anchor) @ unity_pose_to_matrix(pose_unity7)


def _unit_quats(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def relative_poses_to_anchor(anchor_unity7, poses_unity7: np.ndarray) -> np.ndarray:
    """The robot-base-frame wire poses (n, 7: position, quaternion with w >= 0) of n
    headset poses, given the anchor's: relative_to_anchor for a whole skeleton at once
    (the bridge does it for every frame, 26 joints)."""
    from shared.kernels import relative_poses  # numba, only in the processes that convert

    origin, r_anchor, conjugate = _anchor_terms(np.asarray(anchor_unity7, dtype=float).tobytes())
    poses = np.ascontiguousarray(poses_unity7, dtype=float)
    return relative_poses(origin, r_anchor, conjugate[0], poses, _TO_ROBOT_AT,
                           _TO_ROBOT_SIGN, _QUAT_TO_ROBOT_AT, _QUAT_TO_ROBOT_SIGN)


@lru_cache(maxsize=16)
def _anchor_terms(key: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin (3,), rotation (3, 3), conjugate unit quaternion (1, 4)) of an anchor (7,)
    float64 bytes, in robot axes: an anchor stays put for a session, so once per anchor."""
    a = np.frombuffer(key)
    terms = (unity_to_robot_vector(a[:3]), quat_to_matrix(unity_to_robot_quat(a[3:])),
             _unit_quats(unity_to_robot_quat(a[None, 3:])) * np.array([-1.0, -1.0, -1.0, 1.0]))
    for array in terms:
        array.flags.writeable = False  # shared by every frame with this anchor
    return terms


def robot_to_headset(anchor_unity7, pose_robot: np.ndarray) -> np.ndarray:
    """A robot-frame pose (4x4) as a Unity pose in the headset frame (for the preview)."""
    return matrix_to_unity_pose(unity_pose_to_matrix(anchor_unity7) @ pose_robot)


# --- messages ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class HandFrame:
    """One hand-tracking frame, headset -> bridge.

    seq: the headset's frame counter. t: capture time (s, headset clock). hand: "left" or
    "right". tracked: the headset tracks the hand. anchor: the calibration anchor's pose,
    joints: (26, 7) joint poses, both Unity frame. radii: (26,) m. valid: (26,) flags.
    """

    seq: int
    t: float
    hand: str
    tracked: bool
    anchor: np.ndarray
    joints: np.ndarray
    radii: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True, eq=False)
class PreviewFrame:
    """The robot's intended grasp, bridge -> headset, in the headset (Unity) frame:
    grasp_pose (7,), heading_pose (7,) (where the gripper is going now), alpha (m),
    tracking (the controller follows the hand)."""

    seq: int
    t: float
    grasp_pose: np.ndarray
    heading_pose: np.ndarray
    alpha: float
    tracking: bool


def _f32(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def encode_hand(frame: HandFrame) -> bytes:
    return msgpack.packb({
        "v": PROTOCOL_VERSION, "type": "hand", "seq": int(frame.seq), "t": float(frame.t),
        "hand": frame.hand, "tracked": bool(frame.tracked),
        "anchor": [float(x) for x in frame.anchor], "joints": _f32(frame.joints),
        "radii": _f32(frame.radii), "valid": np.asarray(frame.valid, dtype=np.uint8).tobytes(),
    }, use_bin_type=True)


def encode_preview(frame: PreviewFrame) -> bytes:
    return msgpack.packb({
        "v": PROTOCOL_VERSION, "type": "preview", "seq": int(frame.seq), "t": float(frame.t),
        "grasp_pose": [float(x) for x in frame.grasp_pose],
        "heading_pose": [float(x) for x in frame.heading_pose],
        "alpha": float(frame.alpha), "tracking": bool(frame.tracking),
    }, use_bin_type=True)


def versioned_map(data: bytes, limit: int, version: int, error: type[ValueError] = HeadsetError,
                  what: str = "datagram") -> dict:
    """A msgpack map of at most `limit` bytes whose `v` is `version`, or `error` saying what
    is wrong (the page's codec shares it with its own error type)."""
    if len(data) > limit:
        raise error(f"{what} of {len(data)} bytes exceeds {limit}")
    try:
        # Any map key: a key that is not a string is an unknown field, said so by name.
        body = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated exception types
        raise error(f"not msgpack ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(body, dict):
        raise error(f"expected a map, got {type(body).__name__}")
    if body.get("v") != version:
        raise error(f"protocol version {body.get('v')!r}, expected {version}")
    return body


def _body(data: bytes, kind: str, fields: set[str]) -> dict:
    body = versioned_map(data, MAX_DATAGRAM, PROTOCOL_VERSION)
    if body.get("type") != kind:
        raise HeadsetError(f"message type {body.get('type')!r}, expected {kind!r}")
    missing = sorted(fields - set(body))
    if missing:
        raise HeadsetError(f"missing field {missing[0]}")
    extra = sorted(str(k) for k in set(body) - fields - {"v", "type"})
    if extra:
        raise HeadsetError(f"unknown field {extra[0]}")
    return body


def _number(body: dict, name: str) -> float:
    v = body[name]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise HeadsetError(f"{name}: expected a finite number, got {v!r}")
    return float(v)


def _pose(name: str, v, max_range: float = math.inf) -> np.ndarray:
    if not isinstance(v, list | tuple) or len(v) != 7:
        raise HeadsetError(f"{name}: expected 7 numbers (position, quaternion x y z w)")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
               for x in v):
        raise HeadsetError(f"{name}: expected 7 finite numbers")
    a = np.array(v, dtype=float)
    n = math.hypot(*v[3:])  # hypot: no overflow on huge finite numbers
    if abs(n - 1.0) > 0.01:
        raise HeadsetError(f"{name}: quaternion norm {n:.4g}, expected 1")
    distance = math.hypot(*v[:3])
    if distance > max_range:
        raise HeadsetError(f"{name}: {distance:.4g} m from the headset's origin, more than "
                           f"{max_range:g} m")
    return a


def float32s(name: str, v, count: int, error: type[ValueError] = HeadsetError
             ) -> np.ndarray:
    """`count` finite little-endian float32 from a msgpack bin field, or `error` saying
    what is wrong (the page's codec shares it with its own error type)."""
    if not isinstance(v, bytes) or len(v) != 4 * count:
        size = len(v) if isinstance(v, bytes) else type(v).__name__
        raise error(f"{name}: expected {4 * count} bytes of float32, got {size}")
    a = np.frombuffer(v, dtype="<f4")
    if not np.isfinite(a).all():  # before the cast, which a signalling NaN would trip
        raise error(f"{name}: contains non-finite values")
    return a.astype(float)


@kernel()
def joint_faults(joints, valid, max_range):
    """(the first tracked joint whose quaternion's norm is more than 1 % from 1, or -1;
    that norm; the first tracked joint farther than max_range (m) from the origin, or -1;
    that distance). One compiled pass: every frame of every headset comes here. float32
    values squared stay far inside float64: no overflow in these norms."""
    bad, norm, far, distance = -1, 0.0, -1, 0.0
    for i in range(joints.shape[0]):
        if not valid[i]:
            continue
        x, y, z = joints[i, 0], joints[i, 1], joints[i, 2]
        qx, qy, qz, qw = joints[i, 3], joints[i, 4], joints[i, 5], joints[i, 6]
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if bad < 0 and abs(n - 1.0) > 0.01:
            bad, norm = i, n
        d = math.sqrt(x * x + y * y + z * z)
        if far < 0 and d > max_range:
            far, distance = i, d
    return bad, norm, far, distance


def decode_hand(data: bytes) -> HandFrame:
    body = _body(data, "hand", {"seq", "t", "hand", "tracked", "anchor", "joints", "radii",
                                "valid"})
    seq = body["seq"]
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise HeadsetError(f"seq: expected a non-negative integer, got {seq!r}")
    if body["hand"] not in HANDS:
        raise HeadsetError(f"hand: {body['hand']!r} is not one of {list(HANDS)}")
    if not isinstance(body["tracked"], bool):
        raise HeadsetError("tracked: expected true/false")
    joints = float32s("joints", body["joints"], N_JOINTS * 7).reshape(N_JOINTS, 7)
    valid = body["valid"]
    if not isinstance(valid, bytes) or len(valid) != N_JOINTS:
        raise HeadsetError(f"valid: expected {N_JOINTS} bytes of flags")
    valid_flags = np.frombuffer(valid, dtype=np.uint8).astype(bool)
    bad, norm, far, distance = joint_faults(joints, valid_flags, MAX_RANGE_M)
    if bad >= 0:
        raise HeadsetError(f"joints: joint {bad} has quaternion norm {norm:.4g}")
    if far >= 0:
        raise HeadsetError(f"joints: joint {far} is {distance:.4g} m from the headset's "
                           f"origin, more than {MAX_RANGE_M:g} m")
    return HandFrame(seq=seq, t=_number(body, "t"), hand=body["hand"],
                     tracked=body["tracked"], anchor=_pose("anchor", body["anchor"],
                                                           MAX_RANGE_M),
                     joints=joints, radii=float32s("radii", body["radii"], N_JOINTS),
                     valid=valid_flags)


def decode_preview(data: bytes) -> PreviewFrame:
    body = _body(data, "preview", {"seq", "t", "grasp_pose", "heading_pose", "alpha",
                                   "tracking"})
    if not isinstance(body["seq"], int) or isinstance(body["seq"], bool) or body["seq"] < 0:
        raise HeadsetError("seq: expected a non-negative integer")
    if not isinstance(body["tracking"], bool):
        raise HeadsetError("tracking: expected true/false")
    return PreviewFrame(seq=body["seq"], t=_number(body, "t"),
                        grasp_pose=_pose("grasp_pose", body["grasp_pose"]),
                        heading_pose=_pose("heading_pose", body["heading_pose"]),
                        alpha=_number(body, "alpha"), tracking=body["tracking"])


def encode_bye() -> bytes:
    """The headset leaves (its app closes): the bridge frees its place at once."""
    return msgpack.packb({"v": PROTOCOL_VERSION, "type": "bye"}, use_bin_type=True)


def is_bye(data: bytes) -> bool:
    """Is this a valid "bye" message? (Anything else goes to decode_hand.)"""
    try:
        _body(data, "bye", set())
    except HeadsetError:
        return False
    return True

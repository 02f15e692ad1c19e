"""Every message exchanged over Zenoh, with its strict validation.

Wire format: one msgpack map per message, {"_t": <type name>, "_v": <schema version>,
<field>: <value>, ...}. Numbers are float64 or int; arrays are raw little-endian float64
bytes of a fixed shape (or a bounded number of rows), which keeps the 1 kHz path cheap.
Units are SI (m, rad, s, N, Nm); positions and poses are in the robot base frame
(right-handed, Z up, X forward) unless a docstring says otherwise. A pose is
(px, py, pz, qx, qy, qz, qw): quaternions are (x, y, z, w) everywhere.

`decode` refuses anything that is not exactly a valid message of the expected type
(wrong type, version, missing or extra field, wrong size, non-finite number) with a
MessageError whose text names the field and the problem. `encode` checks the same, so a
service cannot publish a message its peers would reject.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack
import numpy as np

MAX_MESSAGE_BYTES = 16 * 1024  # the largest message (a hand skeleton) is about 2 KiB


class MessageError(ValueError):
    """A message failed validation; the text says which field and why."""


@dataclass(frozen=True)
class Scalar:
    """A finite float, optionally bounded."""

    lo: float = -math.inf
    hi: float = math.inf

    def check(self, name: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise MessageError(f"{name}: expected a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise MessageError(f"{name}: not finite ({v})")
        if not self.lo <= v <= self.hi:
            raise MessageError(f"{name}: {v} outside [{self.lo}, {self.hi}]")
        return v

    def wire(self, v: float) -> float:
        return float(v)


@dataclass(frozen=True)
class Count:
    """A non-negative integer."""

    def check(self, name: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise MessageError(f"{name}: expected a non-negative integer, got {v!r}")
        return int(v)

    def wire(self, v: int) -> int:
        return int(v)


@dataclass(frozen=True)
class Flag:
    def check(self, name: str, v: Any) -> bool:
        if not isinstance(v, bool):
            raise MessageError(f"{name}: expected true/false, got {v!r}")
        return v

    def wire(self, v: bool) -> bool:
        return bool(v)


@dataclass(frozen=True)
class Text:
    max_len: int = 256
    choices: tuple[str, ...] = ()

    def check(self, name: str, v: Any) -> str:
        if not isinstance(v, str):
            raise MessageError(f"{name}: expected a string, got {type(v).__name__}")
        if len(v) > self.max_len:
            raise MessageError(f"{name}: longer than {self.max_len} characters")
        if self.choices and v not in self.choices:
            raise MessageError(f"{name}: {v!r} is not one of {list(self.choices)}")
        return v

    def wire(self, v: str) -> str:
        return v


@dataclass(frozen=True)
class Array:
    """A float64 array of shape `shape`; a leading -1 means 0..max_rows rows."""

    shape: tuple[int, ...]
    max_rows: int = 64

    def __post_init__(self) -> None:
        object.__setattr__(self, "_row", int(np.prod(self.shape[1:])) if len(self.shape) > 1
                           else 1)
        object.__setattr__(self, "_size", int(np.prod(self.shape)))

    def _check_shape(self, name: str, a: np.ndarray) -> None:
        want = self.shape
        if want[0] == -1:
            ok = a.shape[1:] == want[1:] and a.shape[0] <= self.max_rows
        else:
            ok = a.shape == want
        if not ok:
            raise MessageError(f"{name}: shape {a.shape}, expected {_shape_text(want)}")

    def check(self, name: str, v: Any) -> np.ndarray:
        if isinstance(v, bytes | bytearray | memoryview):
            return self._from_bytes(name, bytes(v))
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise MessageError(f"{name}: not a numeric array") from None
        if a.ndim == 1 and len(self.shape) == 2 and self.shape[0] == -1 and a.size == 0:
            a = a.reshape(0, self.shape[1])
        self._check_shape(name, a)
        return _finite(name, a)

    def _from_bytes(self, name: str, raw: bytes) -> np.ndarray:
        if len(raw) % 8:
            raise MessageError(f"{name}: {len(raw)} bytes is not a whole number of float64")
        n = len(raw) // 8
        if self.shape[0] == -1:
            if n % self._row or n // self._row > self.max_rows:
                raise MessageError(f"{name}: {n} values do not fill at most {self.max_rows} "
                                   f"rows of {self._row}")
            shape = (n // self._row, *self.shape[1:])
        else:
            shape = self.shape
            if n != self._size:
                raise MessageError(f"{name}: {n} values, expected {_shape_text(shape)}")
        return _finite(name, np.frombuffer(raw, dtype="<f8").reshape(shape))

    def wire(self, v: np.ndarray) -> bytes:
        return np.ascontiguousarray(v, dtype="<f8").tobytes()


@dataclass(frozen=True)
class Counters:
    """A map of counter names to non-negative integers (service health)."""

    max_items: int = 64

    def check(self, name: str, v: Any) -> dict[str, int]:
        if not isinstance(v, dict) or len(v) > self.max_items:
            raise MessageError(f"{name}: expected a map of at most {self.max_items} counters")
        for key, count in v.items():
            if not isinstance(key, str) or len(key) > 64:
                raise MessageError(f"{name}: counter names must be short strings")
            Count().check(f"{name}.{key}", count)
        return dict(v)

    def wire(self, v: dict[str, int]) -> dict[str, int]:
        return {str(k): int(c) for k, c in v.items()}


@dataclass(frozen=True)
class Pose(Array):
    """A pose (px, py, pz, qx, qy, qz, qw) whose quaternion has unit norm (within 1%)."""

    shape: tuple[int, ...] = (7,)

    def check(self, name: str, v: Any) -> np.ndarray:
        a = super().check(name, v)
        n = float(np.linalg.norm(a[3:]))
        if abs(n - 1.0) > 0.01:
            raise MessageError(f"{name}: quaternion norm {n:.4g}, expected 1")
        return a


def _finite(name: str, a: np.ndarray) -> np.ndarray:
    # Summing is cheaper than isfinite().all() and is NaN/inf exactly when an element is.
    if not math.isfinite(float(a.sum())) and not np.isfinite(a).all():
        raise MessageError(f"{name}: contains non-finite values")
    return a


def _shape_text(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join("n" if s == -1 else str(s) for s in shape) + ")"


class Message:
    """Base of every wire message: a frozen dataclass with a SCHEMA of field specs."""

    SCHEMA: ClassVar[dict[str, Any]]
    VERSION: ClassVar[int] = 1

    def __post_init__(self) -> None:
        # Validate on construction so a bad value is caught where it is made.
        for name, spec in self.SCHEMA.items():
            object.__setattr__(self, name, spec.check(name, getattr(self, name)))

    def encode(self) -> bytes:
        body: dict[str, Any] = {"_t": type(self).__name__, "_v": self.VERSION}
        for name, spec in self.SCHEMA.items():
            body[name] = spec.wire(getattr(self, name))
        return msgpack.packb(body, use_bin_type=True)

    @classmethod
    def decode(cls, data: bytes) -> Message:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise MessageError(f"{cls.__name__}: payload is {type(data).__name__}, not bytes")
        if len(data) > MAX_MESSAGE_BYTES:
            raise MessageError(f"{cls.__name__}: {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
        try:
            body = msgpack.unpackb(data, raw=False, strict_map_key=True)
        except Exception as exc:  # msgpack raises several unrelated exception types
            raise MessageError(f"{cls.__name__}: not msgpack ({type(exc).__name__})") from None
        if not isinstance(body, dict):
            raise MessageError(f"{cls.__name__}: expected a map, got {type(body).__name__}")
        kind, version = body.pop("_t", None), body.pop("_v", None)
        if kind != cls.__name__:
            raise MessageError(f"{cls.__name__}: message type is {kind!r}")
        if version != cls.VERSION:
            raise MessageError(f"{cls.__name__}: schema version {version!r}, expected "
                               f"{cls.VERSION}")
        missing = [n for n in cls.SCHEMA if n not in body]
        if missing:
            raise MessageError(f"{cls.__name__}: missing field {missing[0]}")
        extra = sorted(str(k) for k in body if k not in cls.SCHEMA)
        if extra:
            raise MessageError(f"{cls.__name__}: unknown field {extra[0]}")
        return cls(**body)

    def replace(self, **changes: Any) -> Message:
        return dataclasses.replace(self, **changes)


def _vec(n: int) -> Array:
    return Array((n,))


STAMP = Scalar(0.0)
POSE = Pose()


# --- robot side: the contract that simbot and a real Franka driver both implement -------


@dataclass(frozen=True, eq=False)
class JointState(Message):
    """State of the 7 arm joints, once per control tick (1 kHz).

    stamp: time of the state (s; simulation time in simulation, wall time on a robot).
    seq: tick counter; the torque command for this state echoes it.
    q (rad), dq (rad/s), tau (Nm, torque applied in the last tick, gravity excluded when
    robot_adds_gravity). gripper_width: the Franka Hand opening (m), as last read.
    robot_adds_gravity: true on a real Franka (it compensates gravity
    itself), false in simulation. holding: the robot is holding still because commands
    went stale (watchdog) or it is stopped; torque commands are ignored while it lasts.
    """

    stamp: float
    seq: int
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    gripper_width: float
    robot_adds_gravity: bool
    holding: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "q": _vec(7), "dq": _vec(7), "tau": _vec(7),
        "gripper_width": Scalar(-0.001, 0.081), "robot_adds_gravity": Flag(), "holding": Flag(),
    }


@dataclass(frozen=True, eq=False)
class TorqueCommand(Message):
    """Joint torques (Nm) for the 7 arm joints, answering JointState `seq`.

    Gravity is included only when the robot does not add it (JointState says which).
    The robot applies it until the next command; a command older than its watchdog
    (20 ms) makes the robot hold still.
    """

    stamp: float
    seq: int
    tau: np.ndarray
    SCHEMA: ClassVar = {"stamp": STAMP, "seq": Count(), "tau": _vec(7)}


GRIPPER_ACTIONS = ("move", "grasp", "stop")


@dataclass(frozen=True, eq=False)
class GripperCommand(Message):
    """A Franka Hand command (as franky/libfranka offer them).

    action "move": go to `width` (m) at `speed` (m/s). "grasp": close toward `width` at
    `speed` and squeeze with `force` (N); the grasp counts as successful when the final
    width is within [width - epsilon_inner, width + epsilon_outer]. "stop": halt.
    seq: the sender's command counter, echoed in GripperState.
    """

    stamp: float
    seq: int
    action: str
    width: float
    speed: float
    force: float
    epsilon_inner: float = 0.005
    epsilon_outer: float = 0.005
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "action": Text(16, GRIPPER_ACTIONS),
        "width": Scalar(0.0, 0.08), "speed": Scalar(0.0, 0.1), "force": Scalar(0.0, 140.0),
        "epsilon_inner": Scalar(0.0, 0.08), "epsilon_outer": Scalar(0.0, 0.08),
    }


@dataclass(frozen=True, eq=False)
class GripperState(Message):
    """Franka Hand state: opening width (m), finger speed (m/s, width rate), grasped flag.

    action: what the hand is doing ("idle", "move", "grasp", "stop"); command_seq: the last
    command accepted.
    """

    stamp: float
    width: float
    speed: float
    grasped: bool
    action: str
    command_seq: int
    SCHEMA: ClassVar = {
        "stamp": STAMP, "width": Scalar(-0.001, 0.081), "speed": Scalar(), "grasped": Flag(),
        "action": Text(16, ("idle",) + GRIPPER_ACTIONS), "command_seq": Count(),
    }


SEVERITIES = ("info", "warning", "error")


@dataclass(frozen=True, eq=False)
class Event(Message):
    """Something a service reports once, not every tick: a watchdog hold or release, a
    refused target, limit clipping. code is a stable machine-readable name
    ("watchdog_hold"); source is the reporting service."""

    stamp: float
    source: str
    code: str
    severity: str
    detail: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "source": Text(64), "code": Text(64),
        "severity": Text(16, SEVERITIES), "detail": Text(512),
    }


# --- hand and targets --------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class HandTarget(Message):
    """Where the robot should grasp, and the hand that holds the object.

    grasp_pose: the gripper TCP pose that grasps the held object (from the palm pose and
    the object's catalog entry), before the offset alpha; the controller attaches its
    three target points to it through its virtual rigid links. twist: the grasp pose's
    velocity (vx, vy, vz, wx, wy, wz; m/s, rad/s). palm_pose: the filtered palm pose.
    tracking: false when the hand is not tracked; the controller then holds the last
    tracked target and damps. object: catalog name of the held object.
    """

    stamp: float
    grasp_pose: np.ndarray
    twist: np.ndarray
    palm_pose: np.ndarray
    tracking: bool
    object: str = ""
    SCHEMA: ClassVar = {
        "stamp": STAMP, "grasp_pose": POSE, "twist": _vec(6), "palm_pose": POSE,
        "tracking": Flag(), "object": Text(64),
    }


@dataclass(frozen=True, eq=False)
class HandSkeleton(Message):
    """The tracked hand's 26 OpenXR joints in the robot base frame, as the headset saw
    them (calibrated, not filtered): joints (26, 7) poses, valid (26,) 1.0 or 0.0,
    radii (26,) m; tracking: the headset tracks the hand; hand: "left" or "right"."""

    stamp: float
    joints: np.ndarray
    valid: np.ndarray
    radii: np.ndarray
    tracking: bool
    hand: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "joints": Array((26, 7)), "valid": _vec(26), "radii": _vec(26),
        "tracking": Flag(), "hand": Text(8, ("left", "right")),
    }


@dataclass(frozen=True, eq=False)
class ObjectSelection(Message):
    """The operator names the object the person holds (a catalog name)."""

    stamp: float
    object: str
    SCHEMA: ClassVar = {"stamp": STAMP, "object": Text(64)}


@dataclass(frozen=True, eq=False)
class Alpha(Message):
    """Offset alpha (m) of the target points toward the gripper base (Section III-A), and
    the gripper module's sideways shift (m) along the finger travel (its search after a
    blocked approach; 0 otherwise)."""

    stamp: float
    alpha: float
    shift: float = 0.0
    SCHEMA: ClassVar = {"stamp": STAMP, "alpha": Scalar(0.0, 0.5), "shift": Scalar(-0.1, 0.1)}


GRIPPER_PHASES = ("approach", "active", "closing", "grasped")


@dataclass(frozen=True, eq=False)
class GripperModuleState(Message):
    """The Gripper Control Module's view each tick (Section III-C).

    phase: approach, active, closing or grasped. alpha (m): the offset it commands.
    hand_speed (m/s): the |v_h| it judged by (meaningless when not hand_tracked).
    max_pair_distance (m): the largest gripper-target pair distance (meaningless without
    has_target). reason: why the last transition happened.
    """

    stamp: float
    phase: str
    alpha: float
    hand_speed: float
    hand_tracked: bool
    max_pair_distance: float
    has_target: bool
    reason: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "phase": Text(16, GRIPPER_PHASES), "alpha": Scalar(0.0, 0.5),
        "hand_speed": Scalar(0.0), "hand_tracked": Flag(), "max_pair_distance": Scalar(0.0),
        "has_target": Flag(), "reason": Text(256),
    }


@dataclass(frozen=True, eq=False)
class HeadsetSent(Message):
    """Simulation only: simbot's simulated (or replayed) headset had sent `count` datagrams
    in all before the state stamped `stamp`. In lockstep the bridge takes in exactly those
    for that state: loopback UDP usually lands at once, but not always under load."""

    stamp: float
    count: int
    SCHEMA: ClassVar = {"stamp": STAMP, "count": Count()}


FAILURES = ("", "contact", "drop", "timeout")


@dataclass(frozen=True, eq=False)
class HandoverOutcome(Message):
    """The verdict on a simulated handover (HandoverSim's rules), published once.

    failure: "" on success, else "contact", "drop" or "timeout". t_a (s): robot start to
    the fingers closing on the object (negative when they never did). t: when decided.
    """

    stamp: float
    object: str
    motion: str
    seed: int
    success: bool
    failure: str
    t_a: float
    released: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "object": Text(64), "motion": Text(32), "seed": Count(),
        "success": Flag(), "failure": Text(16, FAILURES), "t_a": Scalar(), "released": Flag(),
    }


# --- controller outputs ------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GraspPreview(Message):
    """Where the robot will grasp, for the headset to show.

    grasp_pose: TCP pose the target points define (alpha = 0); heading_pose: the TCP
    pose the gripper is being pulled to now (with the current alpha); alpha (m).
    tracking: false while the controller holds a lost target.
    """

    stamp: float
    grasp_pose: np.ndarray
    heading_pose: np.ndarray
    alpha: float
    tracking: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "grasp_pose": POSE, "heading_pose": POSE, "alpha": Scalar(0.0, 0.5),
        "tracking": Flag(),
    }


@dataclass(frozen=True, eq=False)
class ControllerDiagnostics(Message):
    """Everything the controller computed in one tick, for plots and tests.

    Per pair (rows left, right, base): pair_distances (m); spring_main, spring_snap, damper:
    forces on the gripper points (N). repulsor_forces: total force of each sphere (N),
    repulsor_centres (m). gripper_points, target_points (offset by alpha) (m).
    Joint torques (Nm): joint_damping, joint_limit, gravity, tau_request (before the
    limiter), tau (sent). energy: stored virtual energy (J). compute_us: time to compute
    the tick. clipped: the limiter changed the request.
    """

    stamp: float
    seq: int
    pair_distances: np.ndarray
    spring_main: np.ndarray
    spring_snap: np.ndarray
    damper: np.ndarray
    repulsor_forces: np.ndarray
    repulsor_centres: np.ndarray
    gripper_points: np.ndarray
    target_points: np.ndarray
    joint_damping: np.ndarray
    joint_limit: np.ndarray
    gravity: np.ndarray
    tau_request: np.ndarray
    tau: np.ndarray
    energy: float
    alpha: float
    compute_us: float
    tracking: bool
    clipped: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "seq": Count(), "pair_distances": _vec(3),
        "spring_main": Array((3, 3)), "spring_snap": Array((3, 3)), "damper": Array((3, 3)),
        "repulsor_forces": Array((-1, 3), 16), "repulsor_centres": Array((-1, 3), 16),
        "gripper_points": Array((3, 3)), "target_points": Array((3, 3)),
        "joint_damping": _vec(7), "joint_limit": _vec(7), "gravity": _vec(7),
        "tau_request": _vec(7), "tau": _vec(7), "energy": Scalar(), "alpha": Scalar(0.0, 0.5),
        "compute_us": Scalar(0.0), "tracking": Flag(), "clipped": Flag(),
    }


@dataclass(frozen=True, eq=False)
class ServiceHealth(Message):
    """A service's counters (received, rejected by reason, ...) and its last error, ~1 Hz."""

    stamp: float
    service: str
    counters: dict
    last_error: str
    SCHEMA: ClassVar = {
        "stamp": STAMP, "service": Text(64), "counters": Counters(), "last_error": Text(512),
    }

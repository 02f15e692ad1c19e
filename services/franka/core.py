"""The Franka driver's decisions, without franky: pure, so that they are tested alone.

- `DriverParams`: the driver's limits and timings.
- `TorqueRamp`: torque control starts from zero and reaches the commanded torque over
  `ramp_s` (a smooth step), so the first tick never jumps, after a start or a recovery.
- `start_refusal`: the safe start, refusing to enable torque when the virtual energy at
  start or the first commanded torque is past its bound, saying which and by how much.
- `hold_torque`: what the arm gets when its commands go stale: joint damping only, on
  top of the robot's own gravity compensation, which brings it to rest where it is.
- `classify_error`: a franky/libfranka exception turned into an event code with the
  robot's own reason (collision, joint or Cartesian limits, communication, watchdog).
- `TorqueAge`: how old, in robot ticks, the torque applied at each robot tick is.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from shared.stats import LatencyStats


@dataclass(frozen=True)
class DriverParams:
    """The driver's timings (s) and bounds.

    command_timeout_s: a standalone controller's command older than this holds the arm
    (simbot's watchdog period). ramp_s: torque reaches the command this long after torque
    control starts. max_start_energy (J) and max_start_torque (Nm, any joint): the safe
    start's bounds. hold_damping (Nm s/rad): the damping that holds a stale arm.
    signal_timeout_s: franky's own watchdog (its torque motion stops the robot when no
    torque is set for this long). gripper_state_every: robot ticks between hand states.
    """

    command_timeout_s: float = 0.020
    ramp_s: float = 0.5
    # Torque control starts with (nearly) nothing pulling: at most a 10 cm reach's worth
    # of stored spring energy, and a first torque a person could hold back by hand.
    max_start_energy: float = 5.0
    max_start_torque: float = 20.0
    hold_damping: tuple[float, ...] = (10.0, 10.0, 10.0, 10.0, 3.0, 3.0, 1.0)
    signal_timeout_s: float = 0.050
    gripper_state_every: int = 10

    def __post_init__(self) -> None:
        checks = {
            "command_timeout_s": 0 < self.command_timeout_s < self.signal_timeout_s,
            "ramp_s": self.ramp_s >= 0,
            "max_start_energy": self.max_start_energy > 0,
            "max_start_torque": self.max_start_torque > 0,
            "hold_damping": len(self.hold_damping) == 7 and min(self.hold_damping) >= 0,
            "signal_timeout_s": self.signal_timeout_s > 0,
            "gripper_state_every": self.gripper_state_every >= 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"driver parameter {bad[0]} = {getattr(self, bad[0])!r} is out "
                             "of range (command_timeout_s < signal_timeout_s, bounds > 0, "
                             "7 damping values >= 0)")


class TorqueRamp:
    """Scale in [0, 1] applied to the commanded torque since `start(t)`: a smooth step
    (zero slope at both ends) over `ramp_s`; 1 at once if ramp_s is 0."""

    def __init__(self, ramp_s: float) -> None:
        self.ramp_s = ramp_s
        self.t0: float | None = None

    def start(self, t: float) -> None:
        self.t0 = t

    def scale(self, t: float) -> float:
        if self.t0 is None:
            return 0.0
        if self.ramp_s <= 0:
            return 1.0
        s = min(max((t - self.t0) / self.ramp_s, 0.0), 1.0)
        return s * s * (3.0 - 2.0 * s)

    def done(self, t: float) -> bool:
        return self.scale(t) >= 1.0


def start_refusal(energy: float | None, first_tau: np.ndarray,
                  params: DriverParams) -> str | None:
    """Why torque control must not start (None: it may): the virtual energy stored at the
    start (J; None when the controller has not said) or the first commanded torque (Nm)
    past its bound, with the amount."""
    if energy is None:
        return "virtual energy at start unknown: no controller diagnostics yet"
    if not math.isfinite(energy) or energy > params.max_start_energy:
        return (f"virtual energy at start {energy:.2f} J exceeds the bound "
                f"{params.max_start_energy:.2f} J by {energy - params.max_start_energy:.2f} J")
    tau = np.asarray(first_tau, dtype=float)
    if tau.shape != (7,) or not np.isfinite(tau).all():
        return f"first commanded torque is not 7 finite values: {tau.tolist()}"
    j = int(np.argmax(np.abs(tau)))
    if abs(tau[j]) > params.max_start_torque:
        return (f"first commanded torque {abs(tau[j]):.2f} Nm at joint {j + 1} exceeds the "
                f"bound {params.max_start_torque:.2f} Nm by "
                f"{abs(tau[j]) - params.max_start_torque:.2f} Nm")
    return None


def hold_torque(dq: np.ndarray, params: DriverParams) -> np.ndarray:
    """Joint damping that brings a stale arm to rest (the robot keeps gravity)."""
    return -np.asarray(params.hold_damping) * np.asarray(dq, dtype=float)


# The libfranka error names (franka::Errors) by what a person must know about them.
ERROR_KINDS = {
    "collision": ("cartesian_reflex", "joint_reflex", "self_collision_avoidance_violation",
                  "instability_detected"),
    "joint_limits": ("joint_position_limits_violation", "joint_velocity_violation",
                     "joint_move_in_wrong_direction", "tau_j_range_violation"),
    "cartesian_limits": ("cartesian_position_limits_violation", "cartesian_velocity_violation",
                         "cartesian_velocity_profile_safety_violation",
                         "power_limit_violation", "force_control_safety_violation"),
    "communication": ("communication_constraints_violation",),
    "torque_discontinuity": ("controller_torque_discontinuity",),
}
_ERROR_NAME = re.compile(r"[a-z]+(?:_[a-z0-9]+)+")


@dataclass(frozen=True)
class RobotError:
    """A reflex or error the robot stopped on: `code` (an event code: reflex_collision,
    reflex_joint_limits, reflex_cartesian_limits, communication_lost, torque_watchdog,
    torque_discontinuity, robot_error), `names` (libfranka's error names) and `reason`
    (the robot's own message)."""

    code: str
    names: tuple[str, ...]
    reason: str


def classify_error(kind: str, message: str, names: tuple[str, ...] = ()) -> RobotError:
    """`kind` is the exception's class name (TorqueSignalTimeoutException,
    ControlException, NetworkException, ...), `message` its text, `names` the error names
    the robot state lists (last_motion_errors), if any."""
    known = {n for group in ERROR_KINDS.values() for n in group}
    found = tuple(dict.fromkeys(list(names) + [n for n in _ERROR_NAME.findall(message)
                                               if n in known]))
    if kind == "TorqueSignalTimeoutException":
        return RobotError("torque_watchdog", found, message)
    if kind == "NetworkException":
        return RobotError("communication_lost", found, message)
    for group, members in ERROR_KINDS.items():
        if any(n in members for n in found):
            code = {"communication": "communication_lost",
                    "torque_discontinuity": "torque_discontinuity"}.get(group,
                                                                         f"reflex_{group}")
            return RobotError(code, found, message)
    return RobotError("robot_error", found, message)


class TorqueAge:
    """The age, in robot ticks (1 ms), of the torque applied at each robot tick: a torque
    computed from the state of robot tick `source` and set before tick source + 1 is
    applied at ticks source + 1 ... until the next one is set. `cover(last, now, source)`
    adds the ticks (last, now] that applied the torque computed at `source`."""

    def __init__(self) -> None:
        self.ticks = LatencyStats(thresholds=(2.0,))

    def cover(self, last: int, now: int, source: int | None) -> None:
        if source is None:
            return
        for tick in range(last + 1, now + 1):
            self.ticks.add(float(tick - source))

    def summary(self) -> dict:
        s = self.ticks.summary("torque_age_ticks")
        return {"torque_age_ms_p50": s["torque_age_ticks_p50"],
                "torque_age_ms_p99": s["torque_age_ticks_p99"],
                "torque_age_ms_max": s["torque_age_ticks_max"],
                "torque_age_over_2ms": self.ticks.count_above(2.0),
                "robot_ticks": s["torque_age_ticks_count"]}

"""The Franka's reflexes, as the real arm applies them: a motion past a limit stops the arm.

The real robot aborts a torque-controlled motion and brakes ("cartesian_reflex",
"joint_velocity_violation", ...) when a joint leaves its range, a joint or the end effector
moves faster than its limit, or the commanded torque jumps faster than its rate limit. The
limits are the Franka documentation's "Robot and interface specifications" for each model
(shared.robot.FrankaLimits). simbot's arm checks every tick (services.simbot.core.SimRobot)
so that a simulated handover fails where a real one would stop: the HandoverSim judge
counts it as a `reflex` failure with its reason.

Pure: `ReflexMonitor.check` takes one tick's state and returns the first reflex, or None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.robot import FrankaLimits

KINDS = ("joint_position", "joint_velocity", "torque_rate", "cartesian_velocity",
         "cartesian_rotation")
UNITS = {"joint_position": "rad", "joint_velocity": "rad/s", "torque_rate": "Nm/s",
         "cartesian_velocity": "m/s", "cartesian_rotation": "rad/s"}
# Float slack on the limits: the torque limiter sends exactly 1 Nm per tick, and a value
# read back through MuJoCo may differ in its last bits.
RATE_SLACK = 1e-6


@dataclass(frozen=True)
class Reflex:
    """What stopped the arm: the kind (KINDS), the joint (1-7, or None for the end
    effector), the value and the limit it passed (SI units), and when (s)."""

    kind: str
    joint: int | None
    value: float
    limit: float
    t: float

    @property
    def reason(self) -> str:
        """One line for the event log and the bench, e.g. "joint_velocity: joint 4 at
        2.301 rad/s, limit 2.175 rad/s (t = 1.234 s)"."""
        what = "end effector" if self.joint is None else f"joint {self.joint}"
        unit = UNITS[self.kind]
        return (f"{self.kind}: {what} at {self.value:.3f} {unit}, limit {self.limit:.3f} "
                f"{unit} (t = {self.t:.3f} s)")


class ReflexMonitor:
    """The first reflex of a run, from each tick's joints, joint speeds, commanded torque
    (None while braked) and end-effector twist. Plain floats: it runs in simbot's 1 kHz
    loop, where seven-element numpy calls would cost more than the physics step."""

    def __init__(self, limits: FrankaLimits) -> None:
        self.limits = limits
        self.q_min, self.q_max = list(limits.q_min), list(limits.q_max)
        self.dq_max = list(limits.dq_max)
        self.max_step = limits.dtau_max * limits.tick_s * (1 + RATE_SLACK)
        self.previous_tau: list[float] | None = None

    def reset(self) -> None:
        """A new start (the arm reset or recovered): no torque history."""
        self.previous_tau = None

    def check(self, t: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray | None,
              linear: np.ndarray, angular: np.ndarray) -> Reflex | None:
        """The reflex this tick triggers (the first found, in KINDS order), or None."""
        torque = None if tau is None else np.asarray(tau, dtype=float).tolist()
        reflex = (self._joint_position(t, q.tolist()) or self._joint_velocity(t, dq.tolist())
                  or self._torque_rate(t, torque) or self._cartesian(t, linear, angular))
        # After braking, the next command starts from what the robot holds: no jump.
        self.previous_tau = torque
        return reflex

    def _joint_position(self, t: float, q: list[float]) -> Reflex | None:
        worst, joint, limit = 0.0, -1, 0.0
        for j, (v, lo, hi) in enumerate(zip(q, self.q_min, self.q_max)):
            if lo - v > worst:
                worst, joint, limit = lo - v, j, lo
            if v - hi > worst:
                worst, joint, limit = v - hi, j, hi
        return None if joint < 0 else Reflex("joint_position", joint + 1, q[joint], limit, t)

    def _joint_velocity(self, t: float, dq: list[float]) -> Reflex | None:
        worst, joint = 1.0, -1
        for j, (v, top) in enumerate(zip(dq, self.dq_max)):
            if abs(v) / top > worst:
                worst, joint = abs(v) / top, j
        return None if joint < 0 else \
            Reflex("joint_velocity", joint + 1, dq[joint], self.dq_max[joint], t)

    def _torque_rate(self, t: float, tau: list[float] | None) -> Reflex | None:
        if tau is None or self.previous_tau is None:
            return None
        worst, joint = self.max_step, -1
        for j, (now, before) in enumerate(zip(tau, self.previous_tau)):
            if abs(now - before) > worst:
                worst, joint = abs(now - before), j
        if joint < 0:
            return None
        return Reflex("torque_rate", joint + 1, worst / self.limits.tick_s,
                      self.limits.dtau_max, t)

    def _cartesian(self, t: float, linear: np.ndarray, angular: np.ndarray) -> Reflex | None:
        v = math.sqrt(float(linear @ linear))
        if v > self.limits.v_tcp_max:
            return Reflex("cartesian_velocity", None, v, self.limits.v_tcp_max, t)
        w = math.sqrt(float(angular @ angular))
        if w > self.limits.w_tcp_max:
            return Reflex("cartesian_rotation", None, w, self.limits.w_tcp_max, t)
        return None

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
    (None while braked) and end-effector twist."""

    def __init__(self, limits: FrankaLimits) -> None:
        self.limits = limits
        self.q_min, self.q_max, self.dq_max, _ = limits.arrays()
        self.max_step = limits.dtau_max * limits.tick_s * (1 + RATE_SLACK)
        self.previous_tau: np.ndarray | None = None

    def reset(self) -> None:
        """A new start (the arm reset or recovered): no torque history."""
        self.previous_tau = None

    def check(self, t: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray | None,
              linear: np.ndarray, angular: np.ndarray) -> Reflex | None:
        """The reflex this tick triggers (the first found, in KINDS order), or None."""
        reflex = (self._joint_position(t, q) or self._joint_velocity(t, dq)
                  or self._torque_rate(t, tau) or self._cartesian(t, linear, angular))
        # After braking, the next command starts from what the robot holds: no jump.
        self.previous_tau = None if tau is None else np.array(tau, dtype=float)
        return reflex

    def _joint_position(self, t: float, q: np.ndarray) -> Reflex | None:
        below, above = self.q_min - q, q - self.q_max
        worst = np.maximum(below, above)
        j = int(np.argmax(worst))
        if worst[j] <= 0.0:
            return None
        limit = self.q_min[j] if below[j] > 0 else self.q_max[j]
        return Reflex("joint_position", j + 1, float(q[j]), float(limit), t)

    def _joint_velocity(self, t: float, dq: np.ndarray) -> Reflex | None:
        ratio = np.abs(dq) / self.dq_max
        j = int(np.argmax(ratio))
        if ratio[j] <= 1.0:
            return None
        return Reflex("joint_velocity", j + 1, float(dq[j]), float(self.dq_max[j]), t)

    def _torque_rate(self, t: float, tau: np.ndarray | None) -> Reflex | None:
        if tau is None or self.previous_tau is None:
            return None
        step = np.abs(np.asarray(tau) - self.previous_tau)
        j = int(np.argmax(step))
        if step[j] <= self.max_step:
            return None
        tick = self.limits.tick_s
        return Reflex("torque_rate", j + 1, float(step[j] / tick), self.limits.dtau_max, t)

    def _cartesian(self, t: float, linear: np.ndarray, angular: np.ndarray) -> Reflex | None:
        v = float(np.linalg.norm(linear))
        if v > self.limits.v_tcp_max:
            return Reflex("cartesian_velocity", None, v, self.limits.v_tcp_max, t)
        w = float(np.linalg.norm(angular))
        if w > self.limits.w_tcp_max:
            return Reflex("cartesian_rotation", None, w, self.limits.w_tcp_max, t)
        return None

"""The Franka's reflexes, as the real arm applies them: a motion past a limit stops the arm.

The real robot aborts a torque-controlled motion and brakes ("cartesian_reflex",
"joint_velocity_violation", ...) when a joint leaves its range, a joint or the end effector
moves faster than its limit, or the commanded torque jumps faster than its rate limit. The
limits are the Franka documentation's "Robot and interface specifications" for each model
(shared.robot.FrankaLimits). simbot's arm checks every tick (services.simbot.core.SimRobot)
so that a simulated handover fails where a real one would stop: the HandoverSim judge
counts it as a `reflex` failure with its reason.

`ReflexMonitor.check` takes one tick's state and returns the first reflex, or None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.jit import kernel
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
    (None while braked) and end-effector twist. The checks are compiled (`first_reflex`):
    they run in simbot's 1 kHz loop, where seven-element numpy calls would cost more than
    the physics step; a Reflex is built only when one fires."""

    def __init__(self, limits: FrankaLimits) -> None:
        self.limits = limits
        self.q_min = np.array(limits.q_min, dtype=float)
        self.q_max = np.array(limits.q_max, dtype=float)
        self.dq_max = np.array(limits.dq_max, dtype=float)
        self.max_step = limits.dtau_max * limits.tick_s * (1 + RATE_SLACK)
        self.previous_tau = np.zeros(len(limits.dq_max))
        self.has_previous = False
        self._found = np.zeros(3)  # (joint index, value, limit) of a reflex found
        # Load (or compile) the checks now, not in the first tick.
        first_reflex(self.q_min, self.q_min, self.previous_tau, False, self.previous_tau,
                     False, self.q_min, self.q_max, self.dq_max, self.max_step, 1.0, 1.0,
                     np.zeros(3), np.zeros(3), self._found)

    def reset(self) -> None:
        """A new start (the arm reset or recovered): no torque history."""
        self.has_previous = False

    def check(self, t: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray | None,
              linear: np.ndarray, angular: np.ndarray) -> Reflex | None:
        """The reflex this tick triggers (the first found, in KINDS order), or None."""
        commanded = tau is not None
        torque = np.asarray(tau, dtype=float) if commanded else self.previous_tau
        lim = self.limits
        kind = first_reflex(q, dq, torque, commanded, self.previous_tau, self.has_previous,
                            self.q_min, self.q_max, self.dq_max, self.max_step, lim.v_tcp_max,
                            lim.w_tcp_max, linear, angular, self._found)
        # After braking, the next command starts from what the robot holds: no jump.
        if commanded:
            self.previous_tau[:] = torque
        self.has_previous = commanded
        if kind < 0:
            return None
        joint, value, limit = self._found.tolist()
        name = KINDS[kind]
        if name == "torque_rate":  # the largest step of one tick, as a rate
            value, limit = value / lim.tick_s, lim.dtau_max
        return Reflex(name, None if joint < 0 else int(joint) + 1, value, limit, t)


@kernel()
def first_reflex(q, dq, tau, commanded, previous, has_previous, q_min, q_max, dq_max,
                 max_step, v_max, w_max, linear, angular, found):
    """The index in KINDS of the first reflex this tick triggers, or -1; its joint index
    (-1 for the end effector), value and limit in `found`. For each kind the worst joint
    (the first of equals) is the one reported."""
    worst, joint, limit = 0.0, -1, 0.0
    for j in range(q.shape[0]):
        if q_min[j] - q[j] > worst:
            worst, joint, limit = q_min[j] - q[j], j, q_min[j]
        if q[j] - q_max[j] > worst:
            worst, joint, limit = q[j] - q_max[j], j, q_max[j]
    if joint >= 0:
        found[0], found[1], found[2] = joint, q[joint], limit
        return 0
    worst = 1.0
    for j in range(dq.shape[0]):
        if abs(dq[j]) / dq_max[j] > worst:
            worst, joint = abs(dq[j]) / dq_max[j], j
    if joint >= 0:
        found[0], found[1], found[2] = joint, dq[joint], dq_max[joint]
        return 1
    if commanded and has_previous:
        worst = max_step
        for j in range(tau.shape[0]):
            if abs(tau[j] - previous[j]) > worst:
                worst, joint = abs(tau[j] - previous[j]), j
        if joint >= 0:
            found[0], found[1], found[2] = joint, worst, 0.0
            return 2
    v = math.sqrt(linear[0] * linear[0] + linear[1] * linear[1] + linear[2] * linear[2])
    if v > v_max:
        found[0], found[1], found[2] = -1, v, v_max
        return 3
    w = math.sqrt(angular[0] * angular[0] + angular[1] * angular[1]
                  + angular[2] * angular[2])
    if w > w_max:
        found[0], found[1], found[2] = -1, w, w_max
        return 4
    return -1

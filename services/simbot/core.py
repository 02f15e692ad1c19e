"""The simulated robot without any I/O: physics stepping, the Franka Hand, the watchdog.

`SimRobot` applies arm torques for one physics step (1 ms) or, when the watchdog holds the
arm, engages the brakes (the arm is held still at the pose where the hold began, as a real
Franka does after a communication loss). `FrankaHandSim` turns gripper commands into finger
forces at Franka Hand speeds and forces. `Watchdog` decides when commands are stale.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from services.simbot.model import TCP_SITE, ArmSim, build_spec
from services.simbot.reflex import Reflex, ReflexMonitor
from shared.params import SimbotParams
from shared.robot import FRANKA_HAND, robot_model
from shared.robot_interface import GripperReading


class Watchdog:
    """Trips when no fresh command arrived for `timeout_s`; re-arms on the next command.

    It is armed by the first command, so a robot waiting for its controller to start holds
    still without reporting a fault. Times are seconds on any one clock.
    """

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.last_command: float | None = None

    def feed(self, now: float) -> None:
        self.last_command = now

    def stale(self, now: float) -> bool:
        return self.last_command is None or now - self.last_command > self.timeout_s

    def tripped(self, now: float) -> bool:
        """Stale after having been fed at least once (a fault, not a start-up)."""
        return self.last_command is not None and self.stale(now)


@dataclass(frozen=True)
class GripperTarget:
    action: str  # "idle", "move", "grasp", "stop"
    width: float
    speed: float
    force: float
    epsilon_inner: float
    epsilon_outer: float
    seq: int


class FrankaHandSim:
    """Franka Hand behaviour on the coupled finger joints.

    move: the width set-point travels to the goal at the commanded speed (<= 0.1 m/s) and a
    stiff PD follows it with at most 70 N. grasp: the set-point closes at the commanded
    speed and the fingers squeeze with at most the commanded force; when they stall, the
    grasp succeeds if the width is within [width - epsilon_inner, width + epsilon_outer].
    They also count as stalled after STUCK_TICKS without closing another millimetre: a
    finger on top of the object, pushed about by the arm, never stops moving, but the
    hand's firmware ends the grasp once the fingers make no progress.
    """

    KP = 3000.0  # N/m on the width error
    KD = 8.0  # N s/m (explicit; MuJoCo adds the joint damping implicitly)
    STALL_SPEED = 0.002  # m/s
    STALL_TICKS = 40
    STUCK_TICKS = 300  # 0.3 s at 1 kHz
    PROGRESS = 0.001  # m

    def __init__(self, width: float) -> None:
        self.target = GripperTarget("idle", width, 0.0, FRANKA_HAND.max_force, 0.0, 0.0, 0)
        self.setpoint = width
        self.grasped = False
        self._stalled = 0
        self._narrowest = (width, 0)  # (narrowest width of this grasp, ticks since)

    def command(self, action: str, width: float, speed: float, force: float,
                epsilon_inner: float, epsilon_outer: float, seq: int, current: float) -> None:
        speed = min(speed, FRANKA_HAND.max_speed)
        force = min(force, 2 * FRANKA_HAND.max_force)
        self.target = GripperTarget(action, width, speed, force, epsilon_inner, epsilon_outer,
                                    seq)
        self._stalled = 0
        self._narrowest = (current, 0)
        if action in ("move", "stop"):
            self.grasped = False
        if action == "stop":
            self.setpoint = current
            self.target = GripperTarget("idle", current, 0.0, FRANKA_HAND.max_force, 0, 0, seq)

    def force(self, width: float, width_rate: float, dt: float) -> float:
        """Finger motor force (N, positive opens) for the current width (m) and rate (m/s)."""
        t = self.target
        goal = 0.0 if t.action == "grasp" else t.width
        step = t.speed * dt
        self.setpoint += min(max(goal - self.setpoint, -step), step)  # scalars: no np.clip
        limit = t.force if t.action == "grasp" else FRANKA_HAND.max_force
        f = self.KP * (self.setpoint - width) - self.KD * width_rate
        f = min(max(f, -limit), limit)
        self._update_status(width, width_rate)
        return f

    def _update_status(self, width: float, width_rate: float) -> None:
        t = self.target
        if t.action == "move" and abs(width - t.width) < 0.001 and abs(width_rate) < 0.005:
            self.target = GripperTarget("idle", t.width, 0.0, t.force, 0, 0, t.seq)
        elif t.action == "grasp" and not self.grasped:
            # Blocked: the fingers lag the closing set-point, and stopped moving.
            blocked = self.setpoint < width - 0.002 and abs(width_rate) < self.STALL_SPEED
            self._stalled = self._stalled + 1 if blocked else 0
            narrowest, since = self._narrowest
            self._narrowest = (width, 0) if width < narrowest - self.PROGRESS \
                else (narrowest, since + 1)
            closed = self.setpoint <= 0.0 and width < 0.001
            if self._stalled >= self.STALL_TICKS or closed or since >= self.STUCK_TICKS:
                self.grasped = self._within(width)
                if not self.grasped:  # missed: stop where the fingers are
                    self.target = GripperTarget("idle", width, t.speed, t.force, 0, 0, t.seq)
                    self.setpoint = width
        elif self.grasped and not self._within(width):
            self.grasped = False  # the object slipped out or was pulled away

    def _within(self, width: float) -> bool:
        t = self.target
        return t.width - t.epsilon_inner <= width <= t.width + t.epsilon_outer

    @property
    def busy(self) -> bool:
        return self.target.action in ("move", "grasp") and not self.grasped


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    i = [int(v) for v in index]
    return slice(i[0], i[-1] + 1) if i == list(range(i[0], i[-1] + 1)) else np.array(i)


class SimRobot:
    """A MuJoCo Panda stepped one control tick at a time.

    `step(tau)` applies arm torques (Nm, clipped to the Franka limits) for one physics step;
    `step(None)` holds the arm still with its brakes. Gravity is not compensated here: the
    controller adds it, as the JointState contract says (robot_adds_gravity = false).
    After each step the Franka's reflexes are checked (services.simbot.reflex): the first
    one is kept in `reflex`, and from then on the arm is braked, as a real arm stops,
    until `reset` or `return_to`. With `rate_limit_commands` the commanded torque is
    first held within the torque-rate limit of the last one applied, as libfranka's
    rate limiter (and franky's max_delta_tau) does on the real arm: set for commands that
    come over a network, where a lost command makes the next one jump two ticks' worth
    (a lockstep or hosted controller's never do, and there a jump is the controller's
    fault, which the reflex then shows).
    Implements shared.robot_interface.RobotInterface.
    """

    robot_adds_gravity = False

    def __init__(self, params: SimbotParams, spec: mujoco.MjSpec | None = None) -> None:
        self.params = params
        self.spec = spec or build_spec(params)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.robot = robot_model(params.robot)
        self.ids = ArmSim(self.model, self.robot)
        self.tau_max = np.array(self.robot.limits.tau_max)
        self._tau_min = -self.tau_max
        # Basic slices where the indices run contiguously: a view, not a fancy-index copy.
        self._arm_q, self._arm_v, self._arm_u = (_as_slice(self.ids.arm_qpos),
                                                 _as_slice(self.ids.arm_dof),
                                                 _as_slice(self.ids.arm_act))
        self._fingers = tuple(int(i) for i in self.ids.finger_qpos)
        self._finger_dofs = tuple(int(i) for i in self.ids.finger_dof)
        self._timestep = float(self.model.opt.timestep)
        self.hand = FrankaHandSim(params.start_width)
        self.hold_q: np.ndarray | None = None
        self.applied = np.zeros(7)
        self.tcp_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)
        self.tcp_twist = np.zeros(6)  # the TCP's (angular, linear) velocity, base frame
        self.reflexes = ReflexMonitor(self.robot.limits)
        self.reflex: Reflex | None = None
        self.rate_limit_commands = False
        self.rate_limited = 0  # commands held to the rate limit
        self._max_step = self.robot.limits.dtau_max * self.robot.limits.tick_s
        self._last_tau: np.ndarray | None = None
        self.reset(np.array(params.start_q), params.start_width)

    def reset(self, q: np.ndarray, width: float) -> None:
        q_min, q_max, _, _ = self.robot.limits.arrays()
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise ValueError(f"start pose {q.tolist()}: expected 7 finite joint angles")
        outside = np.flatnonzero((q < q_min) | (q > q_max))
        if outside.size:
            i = int(outside[0])
            raise ValueError(f"start pose: joint {i + 1} = {q[i]:.4f} rad is outside "
                             f"[{q_min[i]}, {q_max[i]}]")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.ids.arm_qpos] = q
        self.data.qpos[self.ids.finger_qpos] = 0.5 * width
        self._restart()
        self.hand = FrankaHandSim(width)
        mujoco.mj_forward(self.model, self.data)

    def _restart(self) -> None:
        """Unbraked, no reflex (a real arm after recovering from its errors)."""
        self.hold_q = None
        self.applied = np.zeros(7)
        self.tcp_twist = np.zeros(6)
        self.reflexes.reset()
        self.reflex = None
        self._last_tau = None

    def return_to(self, q: np.ndarray, width: float) -> None:
        """The arm at rest at joints q with the fingers open to `width`, at once (between
        simulated handovers); unlike reset, the rest of the scene and the clock go on."""
        d = self.data
        d.qpos[self.ids.arm_qpos] = np.asarray(q, dtype=float)
        d.qvel[self._arm_v] = 0.0
        d.qpos[self.ids.finger_qpos] = 0.5 * width
        d.qvel[list(self._finger_dofs)] = 0.0
        self.hand = FrankaHandSim(width)
        self._restart()
        mujoco.mj_forward(self.model, d)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._arm_q].copy()

    @property
    def dq(self) -> np.ndarray:
        return self.data.qvel[self._arm_v].copy()

    @property
    def external(self) -> np.ndarray:
        """The torque (Nm) contacts and constraints exert on the arm joints this tick:
        what a Franka estimates as tau_ext_hat_filtered (a finger pressing on the object,
        the arm at a joint's stop); zero while the brakes hold it."""
        if self.hold_q is not None:
            return np.zeros(7)
        return self.data.qfrc_constraint[self._arm_v].copy()

    @property
    def width(self) -> float:
        qpos, (a, b) = self.data.qpos, self._fingers
        return float(qpos[a] + qpos[b])

    @property
    def width_rate(self) -> float:
        qvel, (a, b) = self.data.qvel, self._finger_dofs
        return float(qvel[a] + qvel[b])

    @property
    def holding(self) -> bool:
        return self.hold_q is not None

    def step(self, tau: np.ndarray | None) -> bool:
        """Advance one tick. Returns True if the torques had to be clipped to the limits.
        After a reflex the arm stays braked whatever is commanded."""
        d = self.data
        clipped = False
        if self.reflex is not None:
            tau = None
        limited = None
        if tau is None:
            if self.hold_q is None:
                self.hold_q = self.q
            d.ctrl[self.ids.arm_act] = 0.0
        else:
            self.hold_q = None
            limited = np.minimum(np.maximum(tau, self._tau_min), self.tau_max)
            clipped = limited.tolist() != np.asarray(tau).tolist()  # (limited != tau).any()
            if self.rate_limit_commands and self._last_tau is not None:
                held = np.clip(limited, self._last_tau - self._max_step,
                               self._last_tau + self._max_step)
                if held.tolist() != limited.tolist():
                    self.rate_limited += 1
                    limited = held
            d.ctrl[self._arm_u] = limited
        d.ctrl[self.ids.finger_act] = self.hand.force(self.width, self.width_rate,
                                                      self._timestep)
        mujoco.mj_step(self.model, d)
        if self.hold_q is not None:
            # Brakes: the arm does not move while held.
            d.qpos[self.ids.arm_qpos] = self.hold_q
            d.qvel[self.ids.arm_dof] = 0.0
            mujoco.mj_forward(self.model, d)
            self.applied = np.zeros(7)
        else:
            self.applied = d.actuator_force[self._arm_u].copy()
        self._last_tau = limited
        self._check_reflexes(limited)
        return clipped

    def _check_reflexes(self, tau: np.ndarray | None) -> None:
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.tcp_site,
                                 self.tcp_twist, 0)
        if self.reflex is None and self.params.reflexes:
            d = self.data
            self.reflex = self.reflexes.check(float(d.time), d.qpos[self._arm_q],
                                              d.qvel[self._arm_v], tau, self.tcp_twist[3:],
                                              self.tcp_twist[:3])

    def follow(self, q: np.ndarray, dq: np.ndarray, width: float) -> None:
        """Advance one tick with the arm and the fingers where another robot reports its
        own (a real or franky-sim arm): they are set, not simulated, and what they touch
        is found at those joints; the scene (the person's hand, the object) steps on."""
        d = self.data
        d.qpos[self._arm_q], d.qvel[self._arm_v] = q, dq
        half = 0.5 * min(max(width, 0.0), FRANKA_HAND.max_width)
        for i in self._fingers:
            d.qpos[i] = half
        for i in self._finger_dofs:
            d.qvel[i] = 0.0
        d.ctrl[:] = 0.0
        mujoco.mj_step(self.model, d)
        self.applied = np.zeros(7)

    def sense_finger_contacts_within(self, margin: float) -> None:
        """Report a finger pad as touching whatever lies within `margin` (m) of it, with
        no force (MuJoCo's margin = gap): for following another simulator, whose soft
        contacts stop the fingers a fraction of a millimetre into the object, not here."""
        left, right = (mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
                       for name in self.robot.finger_links)
        for g in range(self.model.ngeom):
            if self.model.geom_bodyid[g] in (left, right):
                self.model.geom_margin[g] = margin
                self.model.geom_gap[g] = margin

    def gripper(self, action: str, width: float, speed: float, force: float,
                epsilon_inner: float, epsilon_outer: float, seq: int) -> None:
        self.hand.command(action, width, speed, force, epsilon_inner, epsilon_outer, seq,
                          self.width)

    def gripper_reading(self) -> GripperReading:
        h = self.hand
        return GripperReading(min(max(self.width, 0.0), FRANKA_HAND.max_width),
                              self.width_rate, h.grasped, h.target.action, h.target.seq)

    def kinetic_energy(self) -> float:
        """Kinetic energy (J) of the whole model, armature included (M from MuJoCo)."""
        mujoco.mj_energyVel(self.model, self.data)
        return float(self.data.energy[1])

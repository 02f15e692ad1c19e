"""The reach's scripted target and what it measures: a target grasp pose over time
(ReachScript, make_script), the process end that publishes it and watches the robot
(ReachMonitor), and the figures of a run (analyse). Used by `handover reach`, `handover
tune`, the benchmark scripts and the tests.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from shared import clock
from shared import messages as m
from shared.geometry import axis_angle_to_matrix, matrix_to_pose
from shared.kinematics import FrankaKinematics
from shared.robot import PANDA, READY_Q, RobotModel

CONVERGED_M = 0.01


@dataclass(frozen=True)
class ReachScript:
    """A target grasp pose over time (s since the robot started).

    The gripper is pulled to the grasp pose offset by alpha; `start_goal` is that offset
    pose at t = 0: the start TCP moved by `offset` (m) and turned by `yaw` (rad) about
    the vertical. From `static_s` the target moves by `move` (m) at `speed` (m/s).
    """

    start_goal: np.ndarray
    alpha: float
    move: np.ndarray
    speed: float
    static_s: float

    @property
    def move_s(self) -> float:
        return float(np.linalg.norm(self.move)) / self.speed if self.speed > 0 else 0.0

    def grasp(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(grasp pose 4x4, twist (6,)) at time t."""
        pose = self.start_goal.copy()
        pose[:3, 3] += self.alpha * pose[:3, 2]  # undo the offset alpha: the grasp itself
        twist = np.zeros(6)
        if t > self.static_s and self.move_s > 0:
            s = min((t - self.static_s) / self.move_s, 1.0)
            pose[:3, 3] += s * self.move
            if s < 1.0:
                twist[:3] = self.move / self.move_s
        return pose, twist

    def palm(self, grasp: np.ndarray) -> np.ndarray:
        # The hand holds the object from below, out of the gripper's way.
        palm = np.eye(4)
        palm[:3, 3] = grasp[:3, 3] + np.array([0.0, 0.0, -0.08])
        return palm


def make_script(distance: float, yaw_deg: float, move_distance: float, speed: float,
                static_s: float, alpha: float, seed: int | None = None,
                robot: RobotModel = PANDA, start_q: np.ndarray = READY_Q) -> ReachScript:
    start = FrankaKinematics(robot).tcp_pose(start_q)
    direction = np.array([0.15, 0.30, -0.20])
    move_dir = np.array([0.0, -1.0, 0.0])
    if seed is not None:
        rng = np.random.default_rng(seed)
        direction = direction + rng.normal(0.0, 0.08, 3)
        move_dir = np.array([rng.normal(0.0, 0.3), -1.0, rng.normal(0.0, 0.3)])
    goal = start.copy()
    goal[:3, 3] += distance * direction / np.linalg.norm(direction)
    goal[:3, :3] = axis_angle_to_matrix([0, 0, 1], math.radians(yaw_deg)) @ start[:3, :3]
    move = move_distance * move_dir / np.linalg.norm(move_dir)
    return ReachScript(goal, alpha, move, speed, static_s)


class ReachMonitor:
    """Publishes the scripted target and records what happens.

    Targets go out at `rate_hz`, as a headset's would. In lockstep they are driven by the
    joint states: the state stamped t brings the target for t + lead_s. The script knows
    the future, and running ahead of the clock lets the controller find the target it
    needs already there (shared.sync) instead of waiting a hop for it every tick.
    """

    lead_s = 0.02

    def __init__(self, session, topics, script: ReachScript, answer_states: bool = True,
                 rate_hz: float = 100.0, record: bool = True) -> None:
        self.script = script
        self.answer_states = answer_states
        self.every = max(1, round(1000.0 / rate_hz))
        self.t0: float | None = None
        self.lock = threading.Lock()
        self.q: list[np.ndarray] = []
        self.state_t: list[float] = []
        self.tau: list[np.ndarray] = []
        self.commands: dict[int, np.ndarray] = {}  # the controller's torque, by state seq
        self.diag_t: list[float] = []
        self.dist: list[np.ndarray] = []
        self.tracking: list[bool] = []
        self.events: list[str] = []
        self.last_t = -1.0
        self.pub = session.declare_publisher(topics.hand_target, express=True)
        self.record = record
        self.subs = []
        if answer_states or record:
            self.subs.append(session.declare_subscriber(topics.joint_state, self._on_state))
        else:
            self.t0 = clock.now()  # realtime stamps: this process's clock
        if record:
            self.subs += [session.declare_subscriber(topics.control_status, self._on_status),
                          session.declare_subscriber(topics.events("*"), self._on_event),
                          session.declare_subscriber(topics.torque_command, self._on_command)]
        self.token = session.liveliness().declare_token(topics.alive("reach"))
        self._stop = threading.Event()
        self._timer = None
        if not answer_states:
            self._timer = threading.Thread(target=self._publish_loop, args=(1.0 / rate_hz,),
                                           daemon=True)
            self._timer.start()

    def _publish(self, stamp: float) -> None:
        grasp, twist = self.script.grasp(stamp - self.t0)
        target = m.HandTarget(stamp=stamp, grasp_pose=matrix_to_pose(grasp), twist=twist,
                              palm_pose=matrix_to_pose(self.script.palm(grasp)),
                              tracking=True, object="scripted")
        self.pub.put(target.encode())

    def _publish_loop(self, period: float) -> None:
        while not self._stop.wait(period):
            if self.t0 is not None:
                self._publish(clock.now())

    def _on_state(self, sample) -> None:
        s = m.JointState.decode(sample.payload.to_bytes())
        if self.t0 is None:
            self.t0 = s.stamp
            if self.answer_states:
                self._publish(s.stamp)
        t = s.stamp - self.t0
        if self.answer_states and s.seq % self.every == 0:
            self._publish(s.stamp + self.lead_s)
        if not self.record:
            self.last_t = t
            return
        with self.lock:
            if t > self.last_t:
                self.q.append(s.q.copy())
                self.state_t.append(t)
                self.tau.append(s.tau.copy())
                self.last_t = t

    def _on_status(self, sample) -> None:
        status = m.ControlStatus.decode(sample.payload.to_bytes())
        if self.t0 is None:
            return
        with self.lock:
            self.tracking.append(status.tracking)
            self.diag_t.append(status.stamp - self.t0)
            self.dist.append(status.pair_distances.copy())

    def _on_command(self, sample) -> None:
        c = m.TorqueCommand.decode(sample.payload.to_bytes())
        with self.lock:
            self.commands[c.seq] = c.tau.copy()

    def _on_event(self, sample) -> None:
        e = m.Event.decode(sample.payload.to_bytes())
        with self.lock:
            self.events.append(f"{e.source}:{e.code}")

    def close(self) -> None:
        self._stop.set()
        if self._timer is not None:
            self._timer.join()
        for sub in self.subs:
            sub.undeclare()
        self.token.undeclare()


def _commanded(commands: dict[int, np.ndarray], tau_max: np.ndarray, tick_s: float) -> dict:
    """What the controller sent, before the robot did anything with it: its largest
    torque (a ratio of the limits) and its largest change from one robot tick's command
    to the next (Nm/s). None where no command crossed the bus (a hosted controller)."""
    if not commands:
        return {"max_commanded_torque_ratio": None, "max_commanded_torque_rate_nm_s": None}
    seqs = sorted(commands)
    tau = np.array([commands[s] for s in seqs])
    ratio = float(np.max(np.abs(tau) / tau_max))
    consecutive = np.diff(seqs) == 1
    steps = np.abs(np.diff(tau, axis=0)).max(axis=1)[consecutive]
    return {"max_commanded_torque_ratio": ratio,
            "max_commanded_torque_rate_nm_s": float(steps.max()) / tick_s if steps.size
            else 0.0}


def analyse(mon: ReachMonitor, script: ReachScript, robot: RobotModel = PANDA) -> dict:
    with mon.lock:
        dt = np.array(mon.diag_t)
        tracking = np.array(mon.tracking, dtype=bool)
        dist = np.array(mon.dist).reshape(-1, 3)
        q = np.array(mon.q).reshape(-1, 7)
        tau = np.array(mon.tau).reshape(-1, 7)
        st = np.array(mon.state_t)
        events = list(mon.events)
        commands = dict(mon.commands)
    worst = dist.max(axis=1) if len(dist) else np.zeros(0)
    worst = np.where(tracking, worst, np.inf)  # ticks before the first target do not count
    static = dt <= script.static_s
    hit = np.flatnonzero(static & (worst < CONVERGED_M))
    convergence = float(dt[hit[0]]) if hit.size else None
    end_static = np.flatnonzero(static)
    moving = (dt > script.static_s) & (dt <= script.static_s + script.move_s)
    after = dt > script.static_s + script.move_s
    re_hit = np.flatnonzero(after & (worst < CONVERGED_M))
    limits = robot.limits
    q_min, q_max, _, tau_max = limits.arrays()
    violations = int(np.sum((q < q_min) | (q > q_max)))
    # What reached the robot: the torque simbot applied, per 1 ms tick as the Franka
    # checks it, while the motors drive the arm (a tick on the brakes applies none; the
    # release starts at gravity).
    ratio = float(np.max(np.abs(tau) / tau_max)) if len(tau) else 0.0
    driven = np.abs(tau).max(axis=1) > 0.0 if len(tau) else np.zeros(0, dtype=bool)
    both = driven[1:] & driven[:-1]
    # Per robot tick: two states that are two ticks apart (a driver that read the robot
    # once for two of its ticks) may differ by two ticks' worth of change.
    ticks = np.maximum(np.round(np.diff(st) / limits.tick_s), 1.0) if len(st) > 1 \
        else np.ones(0)
    step = np.abs(np.diff(tau, axis=0)).max(axis=1) / ticks if len(tau) > 1 else np.zeros(0)
    rate = float(step[both].max()) / limits.tick_s if both.any() else 0.0
    return {
        **_commanded(commands, tau_max, limits.tick_s),
        "converged": convergence is not None,
        "convergence_s": convergence,
        "initial_pair_distances_m": dist[tracking][0].tolist() if tracking.any() else None,
        "static_final_pair_distances_m": dist[end_static[-1]].tolist() if end_static.size
        else None,
        "tracking_max_pair_distance_m": float(worst[moving].max()) if moving.any() else None,
        "tracking_mean_pair_distance_m": float(worst[moving].mean()) if moving.any() else None,
        "reconvergence_s": float(dt[re_hit[0]] - script.static_s - script.move_s)
        if re_hit.size else None,
        "final_pair_distances_m": dist[-1].tolist() if len(dist) else None,
        "max_torque_ratio": ratio,
        "max_torque_rate_nm_s": rate,
        "joint_limit_violations": violations,
        "simulated_s": float(st[-1]) if len(st) else 0.0,
        "ticks": int(len(st)),
        "events": sorted(set(events)),
    }

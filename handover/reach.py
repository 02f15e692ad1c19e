"""`handover reach`: a robot and the controller as processes over Zenoh, with a scripted
target: static first (a pose 40 cm from the gripper), then moving (30 cm at 0.3 m/s).

The robot is simbot (`--robot simbot`, the default; `--model panda|fr3`), or the Franka
driver on franky-control against franky-sim (`--robot franky-sim`: an FR3 simulated
behind the real robot's network protocol, started on a loopback address of its own),
which adds the torque age at the robot, franky-sim's real-time factor and the
watchdog trips to the figures.

This process is the scripted target: it answers every joint state with a HandTarget for
that stamp, and it watches the joint states and the controller's diagnostics to measure
convergence, tracking, torques and joint limits.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from handover.procs import ServiceGroup, free_port, wait_for_listener, wait_until
from shared import clock
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.geometry import axis_angle_to_matrix, matrix_to_pose
from shared.kinematics import FrankaKinematics
from shared.params import load_profile, parse_override
from shared.robot import PANDA, READY_Q, RobotModel, robot_model

CONVERGED_M = 0.01
# franky-sim's start pose (franky_sim.constants.DEFAULT_INITIAL_JOINT_POS)
FRANKY_SIM_START_Q = np.array([0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785])
FRANKY_SIM_PORT = 1337  # the robot's FCI port, which franky-sim serves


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
                          session.declare_subscriber(topics.events("*"), self._on_event)]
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


def analyse(mon: ReachMonitor, script: ReachScript, robot: RobotModel = PANDA) -> dict:
    with mon.lock:
        dt = np.array(mon.diag_t)
        tracking = np.array(mon.tracking, dtype=bool)
        dist = np.array(mon.dist).reshape(-1, 3)
        q = np.array(mon.q).reshape(-1, 7)
        tau = np.array(mon.tau).reshape(-1, 7)
        st = np.array(mon.state_t)
        events = list(mon.events)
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


def loopback_host() -> str:
    """A loopback address of its own (127.0.x.y) for a franky-sim server: its ports are
    the robot's fixed ones, so two servers need two addresses."""
    rng = np.random.default_rng()
    return f"127.0.{int(rng.integers(1, 255))}.{int(rng.integers(2, 255))}"


def start_franky_sim(group: ServiceGroup, out_dir: Path | None,
                     host: str | None = None) -> str:
    """Start franky-sim (MuJoCo) on a loopback address; return it once it listens."""
    host = host or loopback_host()
    group.start("franky-sim", "franky_sim.run_server",
                ["--simulator", "mujoco", "--hostname", host], out_dir, grace_s=5.0)
    wait_for_listener(group, f"tcp/{host}:{FRANKY_SIM_PORT}", timeout_s=60.0)
    return host


def run_reach(args: argparse.Namespace, out_dir: Path | None = None) -> dict:
    real = args.robot == "franky-sim"
    args.timing = args.timing or ("realtime" if real else "lockstep")
    args.controller = args.controller or ("hosted" if real else "standalone")
    if real:
        if args.timing != "realtime":
            raise SystemExit("handover reach --robot franky-sim: a real robot's protocol "
                             "runs in realtime only (--timing realtime)")
        with ServiceGroup() as sim:  # stopped after the driver, which it outlives
            return _run_reach(args, out_dir, start_franky_sim(sim, out_dir))
    return _run_reach(args, out_dir)


def _run_reach(args: argparse.Namespace, out_dir: Path | None,
               fci_host: str | None = None) -> dict:
    if args.controller == "hosted" and args.timing != "realtime":
        raise SystemExit("handover reach: --controller hosted runs in realtime only")
    model = robot_model("fr3" if fci_host else args.model)
    profile = load_profile(args.profile, dict(parse_override(s) for s in args.set))
    script = make_script(args.distance, args.yaw, args.move_distance, args.move_speed,
                         args.static_s, profile.controller.alpha, args.seed, model,
                         FRANKY_SIM_START_Q if fci_host else READY_Q)
    duration = script.static_s + script.move_s + args.settle_s
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/reach/{uuid.uuid4().hex[:12]}")
    common = ["--prefix", bus.prefix, "--timing", args.timing, "--log-level", args.log_level]
    wall0 = time.monotonic()
    with ServiceGroup() as group:
        # The robot is the cell's Zenoh router: everyone connects to it as a client.
        hosted = args.controller == "hosted"
        waits = ",".join((["reach"] if hosted else ["controller", "reach"])
                         + (["gripper"] if args.gripper else []))
        profile_args = ["--profile", args.profile] + [f"--set={s}" for s in args.set]
        robot_args = ["--mode", "router", "--listen", endpoint, "--robot", model.name] \
            + (["--rt-priority", str(args.rt_priority)] if args.timing == "realtime" else [])
        client = common + ["--mode", "client", "--connect", endpoint] + profile_args
        ctrl_args = client + ["--robot", model.name]
        if args.timing == "lockstep":
            ctrl_args += ["--sync", "hand_target,alpha" if args.gripper else "hand_target"]
        driver_stats = None
        if fci_host:
            driver_stats = Path(out_dir or tempfile.gettempdir()) / \
                f"franka-{uuid.uuid4().hex[:8]}.json"
            group.start("franka", "handover.driver",
                        ["--prefix", bus.prefix, "--log-level", args.log_level, "--fci-host",
                         fci_host, "--friction", "franky-sim", "--controller",
                         args.controller, "--stats-json",
                         str(driver_stats)] + robot_args + profile_args, out_dir)
        else:
            simbot_args = common + robot_args + ["--wait-for", waits]
            if hosted:
                simbot_args += ["--controller", "hosted"] + profile_args
            group.start("simbot", "handover.hosted", simbot_args, out_dir)
        if not hosted:
            group.start("controller", "services.controller.service", ctrl_args, out_dir)
        if args.gripper:
            group.start("gripper", "services.gripper.service", client, out_dir)
        with open_session(bus) as session:  # returns once simbot's router is up
            if fci_host:
                wait_torque_enabled(session, bus.topics, group)
            mon = ReachMonitor(session, bus.topics, script,
                               answer_states=args.timing == "lockstep")

            def done() -> bool:
                group.check_alive()
                return mon.last_t >= duration

            finished = wait_until(done, timeout_s=args.timeout_s, poll_s=0.02)
            mon.close()
    result = analyse(mon, script, model)
    result["robot"] = "franky-sim" if fci_host else "simbot"
    result["model"] = model.name
    if driver_stats is not None:
        result.update(_driver_figures(driver_stats))
    result["finished"] = finished
    result["timing"] = args.timing
    result["controller"] = args.controller
    result["wall_s"] = time.monotonic() - wall0
    result["profile"] = profile.name
    if args.record_q:
        with mon.lock:
            np.savez(args.record_q, t=np.array(mon.state_t), q=np.array(mon.q))
    return result


def wait_torque_enabled(session, topics, group: ServiceGroup, timeout_s: float = 30.0) -> None:
    """Until the driver runs torque control (its RobotInfo says so). The target comes
    only then, as a person would: the safe start refuses torque with a target already
    pulling the arm."""
    modes: list[str] = []
    sub = session.declare_subscriber(
        topics.robot_info, lambda s: modes.append(m.RobotInfo.decode(s.payload.to_bytes()).mode))

    def running() -> bool:
        group.check_alive()
        return "running" in modes

    try:
        if not wait_until(running, timeout_s, poll_s=0.02):
            raise RuntimeError(f"the Franka driver did not enable torque control within "
                               f"{timeout_s:.0f} s (modes seen: {sorted(set(modes))})")
    finally:
        sub.undeclare()


def _driver_figures(path: Path) -> dict:
    """The driver's own figures, written when it stopped."""
    try:
        stats = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return {"driver_stats_error": f"{path}: {exc}"}
    keys = ("torque_age_ms_p50", "torque_age_ms_p99", "torque_age_ms_max",
            "torque_age_over_2ms", "real_time_factor", "watchdog_trips",
            "max_sent_torque_ratio", "max_sent_torque_step_nm", "period_us_p99")
    out = {k: stats.get(k) for k in keys}
    out["driver_counters"] = stats.get("counters", {})
    out["driver_mode"] = stats.get("mode")
    path.unlink(missing_ok=True)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", choices=("simbot", "franky-sim"), default="simbot",
                   help="simbot, or the Franka driver against franky-sim (an FR3 behind "
                        "the real robot's protocol; realtime only)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="realtime: the robot loop's SCHED_FIFO priority (simbot's or the "
                        "driver's; 0: normal priority)")
    p.add_argument("--model", choices=("panda", "fr3"), default="panda",
                   help="the arm simbot simulates (franky-sim: always fr3)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default=None,
                   help="default: lockstep for simbot, realtime for franky-sim")
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--controller", choices=("standalone", "hosted"), default=None,
                   help="the controller service over Zenoh, or the stack in the robot's "
                        "loop (realtime only); default: standalone for simbot, hosted for "
                        "franky-sim")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--distance", type=float, default=0.40, help="static target offset (m)")
    p.add_argument("--yaw", type=float, default=20.0, help="static target yaw (deg)")
    p.add_argument("--static-s", type=float, default=4.0)
    p.add_argument("--move-distance", type=float, default=0.30, help="m")
    p.add_argument("--move-speed", type=float, default=0.30, help="m/s")
    p.add_argument("--settle-s", type=float, default=2.0)
    p.add_argument("--seed", type=int, help="randomise the target directions")
    p.add_argument("--gripper", action="store_true",
                   help="also run the gripper module (it will close on the empty target)")
    p.add_argument("--timeout-s", type=float, default=120.0, help="wall-clock limit")
    p.add_argument("--record-q", help="save the joint trajectory (npz: t, q)")
    p.add_argument("--logs", help="folder for the services' logs")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--log-level", default="WARNING")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover reach", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    args = p.parse_args(argv)
    out_dir = Path(args.logs) if args.logs else None
    if out_dir:
        out_dir.mkdir(parents=True, exist_ok=True)
    result = run_reach(args, out_dir)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_result(result))
    return 0 if result["finished"] else 1


def format_result(r: dict) -> str:
    def cm(v):
        return "-" if v is None else f"{100 * v:.2f} cm"

    def s(v):
        return "-" if v is None else f"{v:.3f} s"

    final = ", ".join(f"{100 * d:.2f}" for d in (r["final_pair_distances_m"] or []))
    lines = [
        f"reach ({r['timing']}, profile {r['profile']}): "
        f"{'converged' if r['converged'] else 'NOT converged'}",
        f"  convergence to < 1 cm     {s(r['convergence_s'])}",
        f"  tracking (moving target)  max {cm(r['tracking_max_pair_distance_m'])}, "
        f"mean {cm(r['tracking_mean_pair_distance_m'])}",
        f"  re-convergence after move {s(r['reconvergence_s'])}",
        f"  final pair distances      [{final}] cm",
        f"  max |tau| / limit         {r['max_torque_ratio']:.3f}",
        f"  max torque rate           {r['max_torque_rate_nm_s']:.0f} Nm/s (limit 1000)",
        f"  joint-limit violations    {r['joint_limit_violations']}",
        f"  simulated {r['simulated_s']:.2f} s in {r['wall_s']:.2f} s wall "
        f"({r['ticks']} ticks)",
    ]
    if r.get("robot") == "franky-sim":
        lines.append(f"  torque age at the robot   p50 {r['torque_age_ms_p50']:.2f} ms, "
                     f"p99 {r['torque_age_ms_p99']:.2f} ms, max {r['torque_age_ms_max']:.0f} ms")
        lines.append(f"  franky-sim real-time factor {r['real_time_factor']:.3f}, "
                     f"watchdog trips {r['watchdog_trips']}")
    if r["events"]:
        lines.append(f"  events: {', '.join(r['events'])}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())

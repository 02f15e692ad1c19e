"""`handover reach`: a robot and the controller as processes over Zenoh, with a scripted
target: static first (a pose 40 cm from the gripper), then moving (30 cm at 0.3 m/s).

The robot is simbot (`--robot simbot`, the default; `--model panda|fr3`), or the Franka
driver on franky-control against franky-sim (`--robot franky-sim`: an FR3 simulated
behind the real robot's network protocol, started on a loopback address of its own),
which adds the torque age at the robot, franky-sim's real-time factor and the
watchdog trips to the figures.

This process is the scripted target: it answers every joint state with a HandTarget for
that stamp, and it watches the joint states and the controller's diagnostics to measure
convergence, tracking, torques and joint limits (handover/reach_target.py). The processes
and their flags: configs/cells/reach.toml.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from handover.cell import Launch, load_cell, plan
from handover.procs import ServiceGroup, free_port, wait_for_listener, wait_until
from handover.reach_target import (
    CONVERGED_M,
    ReachMonitor,
    ReachScript,
    analyse,
    make_script,
)
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.params import load_profile, parse_override
from shared.robot import READY_Q, robot_model

# Importers of the scripted target from here (the tests, `handover tune`) keep working.
__all__ = ["CONVERGED_M", "FRANKY_SIM_PORT", "FRANKY_SIM_START_Q", "ReachMonitor",
           "ReachScript", "analyse", "loopback_host", "main", "make_script", "reach_plan",
           "run_reach", "start_franky_sim", "wait_torque_enabled"]

# franky-sim's start pose (franky_sim.constants.DEFAULT_INITIAL_JOINT_POS)
FRANKY_SIM_START_Q = np.array([0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785])
FRANKY_SIM_PORT = 1337  # the robot's FCI port, which franky-sim serves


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


def with_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """The timing and controller a robot gets when the command line names none."""
    real = args.robot == "franky-sim"
    args.timing = args.timing or ("realtime" if real else "lockstep")
    args.controller = args.controller or ("hosted" if real else "standalone")
    return args


def run_reach(args: argparse.Namespace, out_dir: Path | None = None) -> dict:
    with_defaults(args)
    if args.robot == "franky-sim":
        if args.timing != "realtime":
            raise SystemExit("handover reach --robot franky-sim: a real robot's protocol "
                             "runs in realtime only (--timing realtime)")
        with ServiceGroup() as sim:  # stopped after the driver, which it outlives
            return _run_reach(args, out_dir, start_franky_sim(sim, out_dir))
    return _run_reach(args, out_dir)


def reach_plan(args: argparse.Namespace, model: str, endpoint: str, prefix: str,
               fci_host: str | None = None, driver_stats: Path | None = None
               ) -> tuple[Launch, ...]:
    """The processes of the reach (configs/cells/reach.toml): the robot the router at
    `endpoint` (the Franka driver on franky-sim at `fci_host`, or simbot), the arm
    `model`; `args` with_defaults()."""
    return plan(load_cell("reach"), {
        "prefix": prefix, "endpoint": endpoint, "timing": args.timing,
        "log_level": args.log_level, "controller": args.controller,
        "profile": args.profile, "sets": [f"--set={s}" for s in args.set], "robot": model,
        "rt_priority": args.rt_priority, "gripper": args.gripper, "fci_host": fci_host,
        "driver_stats": driver_stats})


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
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/reach/{uuid.uuid4().hex[:12]}")
    driver_stats = Path(out_dir or tempfile.gettempdir()) / \
        f"franka-{uuid.uuid4().hex[:8]}.json" if fci_host else None
    wall0 = time.monotonic()
    with ServiceGroup() as group:
        group.start_all(reach_plan(args, model.name, endpoint, bus.prefix, fci_host,
                                   driver_stats), out_dir)
        with open_session(bus) as session:  # returns once the robot's router is up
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

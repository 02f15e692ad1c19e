#!/usr/bin/env python3
"""Benchmark the 1 kHz loop in realtime, on the wall clock, with a scripted target
published at 100 Hz (as a headset would) and a recorder listening to every stream.

--mode hosted (default): simbot hosts the controller stack in its own loop, as a real
robot's loop does; the figures are the loop's period (tick start to tick start) and the
stack's compute per tick.
--mode standalone: simbot and the controller service as two processes over Zenoh; the
figures add the state-to-command round trip as simbot measures it and the share of ticks
whose command came late (more than 1 ms after the state) or never. In the same run a bare
Zenoh ping-pong between two Python processes, with the payload of a joint state, gives
the transport's own round trip for comparison.

The processes and their flags: configs/cells/bench-realtime.toml. Prints the figures;
--json FILE also writes them (keys: mode, late_share, period_us_p99,
compute_us_p99, round_trip_us_p99, bare_round_trip_us_p99, ...).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.cell import Launch, load_cell, plan  # noqa: E402
from handover.procs import ServiceGroup, free_port, machine  # noqa: E402
from handover.reach_target import ReachMonitor, make_script  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.bus import BusConfig, open_session  # noqa: E402
from shared.stats import LatencyStats  # noqa: E402

WARMUP_S = 5.0  # the services start (the recorder loads the robot's meshes) before this


def loop_plan(mode: str, profile: str, out: Path, wait: str, rt_priority: int,
              recorder: bool, endpoint: str, prefix: str) -> tuple[Launch, ...]:
    """The processes of the benchmark (configs/cells/bench-realtime.toml), simbot the
    router at `endpoint`; the figures and the recording under `out`."""
    return plan(load_cell("bench-realtime"), {
        "prefix": prefix, "endpoint": endpoint, "wait": wait, "controller": mode,
        "profile": profile, "rt_priority": rt_priority, "warmup_s": WARMUP_S,
        "simbot_stats": out / "simbot_stats.json",
        "controller_stats": out / "controller_stats.json", "record": recorder,
        "recording": out / "session.rrd"})


def run_loop(mode: str, duration_s: float, profile: str, out: Path, wait: str,
             rt_priority: int = 0, recorder: bool = True) -> dict:
    script = make_script(0.40, 20.0, 0.30, 0.30, duration_s / 2, 0.10)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/bench/{uuid.uuid4().hex[:8]}")
    sim_stats, ctrl_stats = out / "simbot_stats.json", out / "controller_stats.json"
    with ServiceGroup() as group:
        group.start_all(loop_plan(mode, profile, out, wait, rt_priority, recorder, endpoint,
                                  bus.prefix), out)
        with open_session(bus) as session:  # returns once simbot's router is up
            mon = ReachMonitor(session, bus.topics, script, answer_states=False,
                               record=False)
            time.sleep(WARMUP_S)  # start-up: simbot measures its period after this
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end:
                group.check_alive()
                time.sleep(0.2)
            mon.close()
    sim = json.loads(sim_stats.read_text())
    r = {"mode": mode, "machine": machine(), "wait": wait, "duration_s": duration_s,
         "rt_priority": rt_priority, "recorder": recorder,
         "ticks": sim["ticks"], "period_us_p50": sim["period_us_p50"],
         "period_us_p99": sim["period_us_p99"], "period_us_max": sim["period_us_max"],
         "period_over_1500us": sim["period_over_1500us"],
         "period_ticks": sim["period_us_count"],
         "period_over_1500us_share": sim["period_over_1500us"] / max(sim["period_us_count"], 1),
         "simbot_counters": sim["counters"]}
    if mode == "hosted":
        ctrl = sim["controller"]
        r.update({"compute_us_p50": ctrl["compute_us_p50"],
                  "compute_us_p99": ctrl["compute_us_p99"],
                  "publish_us_p50": ctrl["publish_us_p50"],
                  "publish_us_p99": ctrl["publish_us_p99"],
                  # In the loop: a tick is late when its period overran.
                  "late_ticks": sim["period_over_1500us"],
                  "late_share": sim["period_over_1500us"] / max(sim["period_us_count"], 1),
                  "controller_counters": ctrl["counters"]})
    else:
        ctrl = json.loads(ctrl_stats.read_text())
        r.update({"compute_us_p50": ctrl["compute_us_p50"],
                  "compute_us_p99": ctrl["compute_us_p99"],
                  "send_us_p50": ctrl["send_us_p50"], "send_us_p99": ctrl["send_us_p99"],
                  "round_trip_us_p50": sim["round_trip_us_p50"],
                  "round_trip_us_p99": sim["round_trip_us_p99"],
                  "late_share": sim["late_share"], "late_ticks": sim["late_ticks"],
                  "controller_counters": ctrl["counters"]})
    return r


def _payload() -> bytes:
    """A joint state's bytes: the bare ping-pong carries what the loop carries."""
    return m.JointState(stamp=time.time(), seq=1, q=np.zeros(7), dq=np.zeros(7),
                        tau=np.zeros(7), tau_ext=np.zeros(7), gripper_width=0.08,
                        robot_adds_gravity=False, holding=False).encode()


def echo(endpoint: str, prefix: str) -> None:
    """The far end of the ping-pong: a Zenoh router that sends back what it receives."""
    bus = BusConfig(mode="router", listen=(endpoint,), prefix=prefix)
    with open_session(bus) as session:
        pub = session.declare_publisher(f"{prefix}/pong", express=True)
        sub = session.declare_subscriber(f"{prefix}/ping",
                                         lambda s: pub.put(s.payload.to_bytes()))
        sys.stdin.read()  # until the parent closes the pipe
        sub.undeclare()


def bare_ping_pong(duration_s: float) -> dict:
    """Round trip of a joint-state-sized payload between two Python processes over
    Zenoh on loopback, one ping per millisecond."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"handover/pingpong/{uuid.uuid4().hex[:8]}"
    far = subprocess.Popen([sys.executable, __file__, "--echo", endpoint, prefix],
                           stdin=subprocess.PIPE)
    stats = LatencyStats()
    try:
        bus = BusConfig(mode="client", connect=(endpoint,), prefix=prefix)
        time.sleep(1.0)
        with open_session(bus) as session:
            pongs = session.declare_subscriber(f"{prefix}/pong", zenoh.handlers.FifoChannel(64))
            pub = session.declare_publisher(f"{prefix}/ping", express=True)
            payload = _payload()
            t_end = time.monotonic() + duration_s
            lost, t_next = 0, time.perf_counter()
            while time.monotonic() < t_end:
                sent = time.perf_counter()
                pub.put(payload)
                while (sample := pongs.try_recv()) is None:
                    if time.perf_counter() - sent > 0.05:
                        lost += 1
                        break
                if sample is not None:
                    stats.add((time.perf_counter() - sent) * 1e6)
                t_next += 0.001
                while time.perf_counter() < t_next:
                    pass
    finally:
        far.stdin.close()
        far.wait(timeout=10)
    return {"bare_round_trip_us_p50": stats.percentile(50),
            "bare_round_trip_us_p99": stats.percentile(99), "bare_lost": lost,
            "bare_payload_bytes": len(payload)}


def report(r: dict) -> None:
    print(f"machine: {r['machine']}")
    print(f"mode {r['mode']}: {r['ticks']} ticks in {r['duration_s']:.0f} s (realtime, "
          f"1 kHz, wait {r['wait']}, SCHED_FIFO {r['rt_priority'] or 'off'}, scripted "
          f"target at 100 Hz, recorder {'listening' if r['recorder'] else 'off'})")
    print(f"loop period                  p50 {r['period_us_p50']:7.1f} us   "
          f"p99 {r['period_us_p99']:7.1f} us   max {r['period_us_max']:8.1f} us   "
          f"(target p99 <= 1200 us)")
    print(f"ticks with period > 1.5 ms   {100 * r['period_over_1500us_share']:.3f} % "
          f"({r['period_over_1500us']} of {r['period_ticks']} ticks)   (target <= 0.1 %)")
    print(f"controller compute per tick  p50 {r['compute_us_p50']:7.1f} us   "
          f"p99 {r['compute_us_p99']:7.1f} us")
    if r["mode"] == "standalone":
        print(f"state->command round trip    p50 {r['round_trip_us_p50']:7.1f} us   "
              f"p99 {r['round_trip_us_p99']:7.1f} us   (target p99 <= 2x the bare one)")
        print(f"bare Zenoh ping-pong         p50 {r['bare_round_trip_us_p50']:7.1f} us   "
              f"p99 {r['bare_round_trip_us_p99']:7.1f} us   ({r['bare_payload_bytes']} B)")
        print(f"late ticks (> 1 ms or none)  {100 * r['late_share']:.3f} % "
              f"({r['late_ticks']} ticks)   (target <= 1 %)")


def main() -> int:
    if len(sys.argv) == 4 and sys.argv[1] == "--echo":
        echo(sys.argv[2], sys.argv[3])
        return 0
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=("hosted", "standalone"), default="hosted")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of realtime loop")
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--wait", default="auto", choices=("auto", "spin", "sleep", "hybrid"),
                   help="the services' wait policy (auto = hybrid in realtime)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="simbot's loop under SCHED_FIFO at priority N (0: normal)")
    p.add_argument("--no-recorder", action="store_true",
                   help="run the loop without the recorder listening")
    p.add_argument("--bare-s", type=float, default=10.0,
                   help="seconds of bare ping-pong (standalone mode)")
    p.add_argument("--json", help="also write the figures to this file")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = run_loop(args.mode, args.duration, args.profile, Path(tmp), args.wait,
                     args.rt_priority, not args.no_recorder)
    if args.mode == "standalone":
        r.update(bare_ping_pong(args.bare_s))
    report(r)
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Benchmark the 1 kHz loop in realtime mode: simbot and the controller as two processes
over Zenoh on loopback, with a scripted target published at 100 Hz (as a headset would).

Prints, and with --json writes: controller compute per tick (p50/p99), the
state-to-command round trip over Zenoh as simbot measures it (p50/p99), and the share of
ticks whose command arrived late (more than 1 ms after the state) or never.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import ServiceGroup, free_port, machine  # noqa: E402
from handover.reach import ReachMonitor, make_script  # noqa: E402
from shared.bus import BusConfig, open_session  # noqa: E402


def run(duration_s: float, profile: str, out: Path, wait: str = "auto") -> dict:
    script = make_script(0.40, 20.0, 0.30, 0.30, duration_s / 2, 0.10)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/bench/{uuid.uuid4().hex[:8]}")
    common = ["--prefix", bus.prefix, "--timing", "realtime", "--wait", wait,
              "--log-level", "WARNING"]
    sim_stats, ctrl_stats = out / "simbot_stats.json", out / "controller_stats.json"
    with ServiceGroup() as group:
        # The robot is the cell's Zenoh router: everyone connects to it as a client.
        group.start("simbot", "services.simbot.service",
                    common + ["--mode", "router", "--listen", endpoint,
                              "--stats-json", str(sim_stats)], out)
        group.start("controller", "services.controller.service",
                    common + ["--mode", "client", "--connect", endpoint, "--profile", profile,
                              "--stats-json", str(ctrl_stats)], out)
        with open_session(bus) as session:  # returns once simbot's router is up
            mon = ReachMonitor(session, bus.topics, script, answer_states=False,
                               record=False)
            time.sleep(2.0)  # start-up: let the loop settle before measuring
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end:
                group.check_alive()
                time.sleep(0.2)
            mon.close()
    sim = json.loads(sim_stats.read_text())
    ctrl = json.loads(ctrl_stats.read_text())
    return {
        "machine": machine(),
        "wait": wait,
        "duration_s": duration_s,
        "ticks": sim["ticks"],
        "compute_us_p50": ctrl["compute_us_p50"],
        "compute_us_p99": ctrl["compute_us_p99"],
        "send_us_p50": ctrl["send_us_p50"],
        "send_us_p99": ctrl["send_us_p99"],
        "round_trip_us_p50": sim["round_trip_us_p50"],
        "round_trip_us_p99": sim["round_trip_us_p99"],
        "late_share": sim["late_share"],
        "late_ticks": sim["late_ticks"],
        "simbot_counters": sim["counters"],
        "controller_counters": ctrl["counters"],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--duration", type=float, default=60.0, help="seconds of realtime loop")
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--wait", default="auto", choices=("auto", "spin", "sleep", "hybrid"),
                   help="the services' wait policy (auto = hybrid in realtime)")
    p.add_argument("--json", help="also write the figures to this file")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = run(args.duration, args.profile, Path(tmp), args.wait)
    print(f"machine: {r['machine']}")
    print(f"{r['ticks']} ticks in {r['duration_s']:.0f} s (realtime, 1 kHz, wait {r['wait']})")
    print(f"controller compute per tick  p50 {r['compute_us_p50']:7.1f} us   "
          f"p99 {r['compute_us_p99']:7.1f} us   (target p99 <= 100 us)")
    print(f"controller send per tick     p50 {r['send_us_p50']:7.1f} us   "
          f"p99 {r['send_us_p99']:7.1f} us   (encode + Zenoh put of the command)")
    print(f"state->command round trip    p50 {r['round_trip_us_p50']:7.1f} us   "
          f"p99 {r['round_trip_us_p99']:7.1f} us   (target p99 <= 300 us)")
    print(f"late ticks (> 1 ms or none)  {100 * r['late_share']:.3f} % "
          f"({r['late_ticks']} ticks)   (target <= 0.1 %)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

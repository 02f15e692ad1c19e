"""`handover run sim|robot|laptop`: the deployments, as plain processes.

sim     everything on this machine: simbot with a simulated person and headset, the
        headset bridge, the controller and the gripper module.
robot   the robot PC: simbot (a real robot driver later) as the cell's Zenoh router, the
        controller and the gripper module; headsets connect to the laptop's bridge.
laptop  the laptop: the headset bridge, connecting to the robot PC's router.

--controller hosted (the default) runs the controller stack inside simbot's 1 kHz loop,
as a real robot's loop hosts it: no torque waits on Zenoh. --controller standalone runs
it as its own service one Zenoh hop away (a controller on another machine, or to study
the transport).

Zenoh endpoints come from bus files (configs/zenoh/: robot.toml for the robot side,
loopback.toml for services beside it, laptop.example.toml for another machine). Ctrl-C
(or SIGTERM) stops every process, robot side first; none is left behind. Logs go to
--logs (default out/run-<deployment>-<time>/), with the Rerun recording of the whole
session (session.rrd; `handover view` opens it) unless --no-record.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from handover.procs import RECORDER_GRACE_S, ServiceGroup
from shared.bus import stop_on_signals
from shared.params import CONFIG_DIR

ZENOH = CONFIG_DIR / "zenoh"


def services_for(args: argparse.Namespace) -> list[tuple[str, str, list[str]]]:
    robot_bus = ["--bus", str(args.robot_bus)]
    local_bus = ["--bus", str(args.bus)]
    timing = ["--timing", "realtime"]
    profile = ["--profile", args.profile]
    hosted = args.controller == "hosted"
    # A realtime thread helps the hosted loop; beside a standalone controller on a small
    # machine it would starve the controller instead (docs/performance.md).
    simbot = ["simbot", "handover.hosted", robot_bus + timing
              + (["--controller", "hosted", "--rt-priority", str(args.rt_priority)]
                 + profile if hosted else [])]
    if args.deployment == "sim":
        simbot[2] += ["--human", args.object, "--motion", args.motion, "--seed",
                      str(args.seed), "--headset-udp", args.udp]
    bridge = ("bridge", "services.headset_bridge.service",
              local_bus + ["--udp", args.udp, "--object", args.object])
    controller = ("controller", "services.controller.service", local_bus + timing + profile)
    gripper = ("gripper", "services.gripper.service", local_bus + timing + profile)
    robot_side = [tuple(simbot)] + ([] if hosted else [controller]) + [gripper]
    if args.deployment == "sim":
        chosen = robot_side[:1] + [bridge] + robot_side[1:]
    elif args.deployment == "robot":
        chosen = robot_side
    else:
        chosen = [bridge]
    if not args.no_record:  # last, so that it is stopped last and sees every message
        chosen.append(("recorder", "services.recorder.service", local_bus + timing + profile
                       + ["--out", str(Path(args.logs) / "session.rrd")]))
    return chosen


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("deployment", choices=("sim", "robot", "laptop"))
    p.add_argument("--robot-bus", default=str(ZENOH / "robot.toml"),
                   help="bus file of the robot side (the router)")
    p.add_argument("--bus", help="bus file of the other services (default: loopback.toml, "
                                 "laptop.example.toml for laptop)")
    p.add_argument("--object", default="cardboard_box")
    p.add_argument("--motion", default="still")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--udp", default="127.0.0.1:5005", help="the bridge's headset port")
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--controller", choices=("hosted", "standalone"), default="hosted",
                   help="hosted: the controller stack in simbot's loop; standalone: the "
                        "controller service over Zenoh")
    p.add_argument("--rt-priority", type=int, default=80, metavar="N",
                   help="hosted: the robot loop's SCHED_FIFO priority (needs root or "
                        "CAP_SYS_NICE; refused: it runs at normal priority and says so; "
                        "0: off)")
    p.add_argument("--logs", help="folder for the services' logs")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--no-record", action="store_true",
                   help="do not record the session in Rerun (<logs>/session.rrd)")
    args = p.parse_args(argv)
    if args.bus is None:
        args.bus = str(ZENOH / ("laptop.example.toml" if args.deployment == "laptop"
                                else "loopback.toml"))
    logs = Path(args.logs or f"out/run-{args.deployment}-{time.strftime('%Y%m%d-%H%M%S')}")
    logs.mkdir(parents=True, exist_ok=True)
    args.logs = str(logs)
    stop: threading.Event = stop_on_signals()
    with ServiceGroup() as group:
        for name, module, service_args in services_for(args):
            group.start(name, module, service_args, logs,
                        grace_s=RECORDER_GRACE_S if name == "recorder" else 5.0)
        print(f"{args.deployment}: {', '.join(s.name for s in group.services)} running "
              f"(logs in {logs}); Ctrl-C stops them all", flush=True)
        t_end = time.monotonic() + args.duration if args.duration else None
        try:
            while not stop.wait(0.2):
                group.check_alive()
                if t_end is not None and time.monotonic() > t_end:
                    break
        except RuntimeError as exc:
            print(f"stopping everything: {exc}", file=sys.stderr)
            return 1
    print("all services stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

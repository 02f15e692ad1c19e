"""`handover run sim|robot|laptop`: the deployments, as plain processes.

sim     everything on this machine: simbot with a simulated person and headset, the
        headset bridge, the controller and the gripper module.
robot   the robot PC: the robot as the cell's Zenoh router (simbot, or with --fci-host the
        Franka driver on the real arm), the controller and the gripper module; headsets
        connect to the laptop's bridge.
laptop  the laptop: the headset bridge, connecting to the robot PC's router.
Which processes each starts, with which flags: configs/cells/sim.toml and robot-laptop.toml.

--fci-host ADDRESS is the one flag between simulation and the real robot: the Franka
driver (franky-control) takes simbot's place, on the arm at that FCI address, with the
model --robot names (fr3 by default; panda). Everything else stays the same.

--controller hosted (the default) runs the controller stack inside the robot's 1 kHz loop,
as a real robot's loop hosts it: no torque waits on Zenoh. --controller standalone runs
it as its own service one Zenoh hop away (a controller on another machine, or to study
the transport).

Zenoh endpoints come from bus files (configs/zenoh/: robot.toml for the robot side,
loopback.toml for services beside it, laptop.example.toml for another machine): a plain
loopback cell, for simulation. --secure DIR runs the two-machine cell that `handover
certs` made in DIR instead (docs/deployment.md, "The secure cell"): on the robot PC the
robot is the router on TLS (DIR/robot.json5: client certificates, user/password, access
control) and the other services connect over loopback TLS (DIR/robot-client.json5); on
the laptop every service connects with DIR/laptop.json5. The topic prefix is DIR/cell.toml's.

The laptop's headset ports are for a headset on the network: its bridge listens on every
interface (--udp 0.0.0.0:5005, and --web 0.0.0.0:8080 when the page is served); give a
HOST:PORT to bind one interface. In the sim deployment they stay on loopback. Ctrl-C
(or SIGTERM) stops every process, robot side first; none is left behind. Logs go to
--logs (default out/run-<deployment>-<time>/), with the Rerun recording of the whole
session unless --no-record: <logs>/recording/, a .rrd per handover (and one every 3
minutes while none ends) with index.csv; `handover view <logs>/recording --list` lists
them, `--failed` or `--at HH:MM` opens one.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

from handover.cell import Cell, Launch, load_cell, plan
from handover.certs import FILES
from handover.procs import ServiceGroup
from shared.bus import stop_on_signals
from shared.catalog import GRASP_SOURCES, GRASPS_ENV, lookup
from shared.pairing import preshared_pair
from shared.params import CONFIG_DIR, ConfigError

ZENOH = CONFIG_DIR / "zenoh"
HEADSET_UDP_PORT, WEB_PORT = 5005, 8080
# What each machine of a secure cell needs from `handover certs`.
SECURE_FILES = {
    "robot": (FILES.bus, FILES.router_config, FILES.robot_client_config, FILES.ca,
              FILES.robot_cert, FILES.robot_key, FILES.dictionary),
    "laptop": (FILES.bus, FILES.laptop_config, FILES.ca, FILES.laptop_cert,
               FILES.laptop_key),
}


def bus_arguments(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """The bus flags of the robot (the router) and of every other service."""
    if not args.secure:
        return ["--bus", str(args.robot_bus)], ["--bus", str(args.bus)]
    cell = Path(args.secure)
    prefix = ["--bus", str(cell / FILES.bus)]
    local = FILES.laptop_config if args.deployment == "laptop" else FILES.robot_client_config
    return (prefix + ["--zenoh-config", str(cell / FILES.router_config)],
            prefix + ["--zenoh-config", str(cell / local)])


def cell_for(args: argparse.Namespace) -> tuple[Cell, str | None]:
    """The deployment's cell file and the machine whose nodes start (None: all)."""
    if args.deployment == "sim":
        return load_cell("sim"), None
    return load_cell("robot-laptop"), args.deployment


def plan_for(args: argparse.Namespace) -> tuple[Launch, ...]:
    """What the deployment starts, in order (configs/cells/sim.toml, robot-laptop.toml)."""
    robot_bus, local_bus = bus_arguments(args)
    store, key = simulated_headset_pairing(args) if args.logs else (None, None)
    values = {
        "robot_bus": robot_bus, "bus": local_bus, "robot": args.robot,
        "profile": args.profile, "controller": args.controller,
        "rt_priority": args.rt_priority, "fci_host": args.fci_host,
        "realtime_kernel": args.realtime_kernel, "object": args.object,
        "motion": args.motion, "seed": args.seed, "handovers": args.handovers,
        "udp": args.udp, "headset_key": key, "pairing": store,
        "web": args.web, "hts": args.hts, "calibration": args.calibration,
        "record": not args.no_record,
        "recording": Path(args.logs) / "recording" if args.logs else None,
        "scene_hz": None if args.scene_hz is None else f"{args.scene_hz:g}",  # "0" is set
    }
    cell, machine = cell_for(args)
    return plan(cell, values, machine)


def services_for(args: argparse.Namespace) -> list[tuple[str, str, list[str]]]:
    """(name, module, argv) of each process the deployment starts, in order."""
    return [(n.name, n.module, list(n.argv)) for n in plan_for(args)]


def simulated_headset_pairing(args: argparse.Namespace) -> tuple[Path, Path]:
    """The bridge's pairing store and the simulated headset's key (sim: in the logs)."""
    return Path(args.logs) / "pairing.json", Path(args.logs) / "headset.key"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("deployment", choices=("sim", "robot", "laptop"))
    p.add_argument("--robot-bus", help="bus file of the robot side (the router; default: "
                                       "robot.toml)")
    p.add_argument("--bus", help="bus file of the other services (default: loopback.toml, "
                                 "laptop.example.toml for laptop)")
    p.add_argument("--secure", metavar="DIR",
                   help="robot, laptop: the secure cell `handover certs` made (TLS, client "
                        "certificates, user/password, access control) instead of the bus "
                        "files")
    p.add_argument("--object", default="cardboard_box")
    p.add_argument("--grasps", choices=GRASP_SOURCES, default=None,
                   help="catalog (default): the written grasps, generated where an object "
                        "has none; generated: every object's grasp from its shape "
                        f"(docs/objects.md); every service of the cell takes it (${GRASPS_ENV})")
    p.add_argument("--motion", default="still")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--handovers", type=int, default=1, metavar="N",
                   help="sim: the simulated person hands the object over N times")
    p.add_argument("--udp", metavar="[HOST:]PORT",
                   help=f"the bridge's headset port (default: 0.0.0.0:{HEADSET_UDP_PORT} for "
                        f"laptop, 127.0.0.1:{HEADSET_UDP_PORT} for sim)")
    p.add_argument("--web", metavar="[HOST:]PORT", nargs="?", const=str(WEB_PORT),
                   help="the bridge serves the WebXR headset page here (docs/headset.md; "
                        f"default port {WEB_PORT}, host 0.0.0.0 for laptop, 127.0.0.1 for "
                        "sim)")
    p.add_argument("--hts", action="store_true",
                   help="the bridge listens for Hand Tracking Streamer (UDP 9000, TCP 8000)")
    p.add_argument("--calibration", metavar="FILE",
                   help="the bridge's headset calibration store (default: the user's)")
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--controller", choices=("hosted", "standalone"), default="hosted",
                   help="hosted: the controller stack in the robot's loop (simbot's or "
                        "the driver's); standalone: the controller service over Zenoh")
    p.add_argument("--rt-priority", type=int, default=80, metavar="N",
                   help="hosted: the robot loop's SCHED_FIFO priority (needs root or "
                        "CAP_SYS_NICE; refused: it runs at normal priority and says so; "
                        "0: off)")
    p.add_argument("--fci-host", metavar="ADDRESS",
                   help="robot: drive the real Franka at this FCI address (the Franka "
                        "driver instead of simbot)")
    p.add_argument("--robot", choices=("panda", "fr3"), default=None,
                   help="the arm's model (default: panda for simbot, fr3 with --fci-host)")
    p.add_argument("--realtime-kernel", action="store_true",
                   help="with --fci-host: require a realtime kernel, as libfranka advises")
    p.add_argument("--logs", help="folder for the services' logs")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--scene-hz", type=float, metavar="HZ",
                   help="the recording's 3D scene rate (default 30 Hz; 0: every message, "
                        "for debugging; the plots keep every message either way)")
    p.add_argument("--no-record", action="store_true",
                   help="do not record the session in Rerun (<logs>/recording/)")
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    if args.fci_host and args.deployment != "robot":
        p.error("--fci-host drives a real arm: it belongs to the robot deployment")
    args.robot = args.robot or ("fr3" if args.fci_host else "panda")
    if args.secure:
        problem = secure_problem(args)
        if problem:
            p.error(problem)
    if args.robot_bus is None:
        args.robot_bus = str(ZENOH / "robot.toml")
    if args.bus is None:
        args.bus = str(ZENOH / ("laptop.example.toml" if args.deployment == "laptop"
                                else "loopback.toml"))
    # A headset on the network reaches the laptop's bridge on every interface; the
    # simulated one reaches it on loopback.
    host = "0.0.0.0" if args.deployment == "laptop" else "127.0.0.1"
    args.udp = with_host(args.udp or str(HEADSET_UDP_PORT), host)
    if args.web:
        args.web = with_host(args.web, host)
    return args


def with_host(address: str, host: str) -> str:
    """HOST:PORT as given, or PORT (or :PORT) on `host`."""
    given, sep, port = address.rpartition(":")
    return address if sep and given else f"{host}:{port}"


def secure_problem(args: argparse.Namespace) -> str | None:
    """Why --secure cannot run as asked, or None."""
    if args.deployment == "sim":
        return "--secure is for the two-machine cell (robot, laptop); sim runs on loopback"
    if args.bus or args.robot_bus:
        return "--secure takes its endpoints and prefix from the cell: no --bus/--robot-bus"
    cell = Path(args.secure)
    missing = [n for n in SECURE_FILES[args.deployment] if not (cell / n).is_file()]
    if missing:
        return (f"--secure {cell}: missing {', '.join(missing)} (made by `handover certs`; "
                f"copy the {args.deployment}'s files there)")
    return None


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.grasps:
        os.environ[GRASPS_ENV] = args.grasps  # the services inherit it
    try:
        lookup(args.object)  # an unknown object or a shape with no grasp: said here, once
    except ConfigError as exc:
        print(f"handover run: {exc}", file=sys.stderr)
        return 2
    logs = Path(args.logs or f"out/run-{args.deployment}-{time.strftime('%Y%m%d-%H%M%S')}")
    logs.mkdir(parents=True, exist_ok=True)
    args.logs = str(logs)
    if args.deployment == "sim":  # the simulated headset is paired beforehand
        preshared_pair(*simulated_headset_pairing(args), "simulated-headset")
    stop: threading.Event = stop_on_signals()
    with ServiceGroup() as group:
        group.start_all(plan_for(args), logs)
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

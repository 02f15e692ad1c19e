"""`handover robot recover|stop`: ask the robot driver to recover from a reflex or error
(and start torque control again, through the safe start and the ramp), or to end torque
control. Recovery happens only when a person asks: this is how they ask.

On the robot PC it reaches the cell's router through configs/zenoh/loopback.toml; from
another machine give that machine's bus file (--bus) or the router (--connect).
"""

from __future__ import annotations

import argparse
import getpass
import sys
import time

from shared import clock
from shared import messages as m
from shared.bus import add_bus_arguments, bus_from_args, open_session
from shared.params import CONFIG_DIR


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover robot", description=__doc__)
    p.add_argument("action", choices=m.ROBOT_REQUESTS)
    p.add_argument("--by", default=None, help="who asks (default: the user name)")
    p.add_argument("--wait-s", type=float, default=5.0,
                   help="how long to wait for the driver's answer (events/franka)")
    add_bus_arguments(p)
    args = p.parse_args(argv)
    if args.bus is None and not args.connect:  # on the robot PC: its own router
        args.bus = str(CONFIG_DIR / "zenoh" / "loopback.toml")
    bus = bus_from_args(args)
    who = args.by or getpass.getuser()
    answers: list[m.Event] = []
    with open_session(bus) as session:
        sub = session.declare_subscriber(
            bus.topics.events("franka"),
            lambda s: answers.append(m.Event.decode(s.payload.to_bytes())))
        pub = session.declare_publisher(bus.topics.robot_request)
        time.sleep(0.3)  # let the subscription reach the router before asking
        pub.put(m.RobotRequest(stamp=clock.now(), action=args.action,
                               requested_by=who[:64]).encode())
        deadline = time.monotonic() + args.wait_s
        wanted = {"recover": ("recovered", "recovery_failed", "torque_enabled",
                              "start_refused"),
                  "stop": ("torque_disabled",)}[args.action]
        while time.monotonic() < deadline and not any(e.code in wanted for e in answers):
            time.sleep(0.05)
        sub.undeclare()
    for e in answers:
        print(f"{e.code}: {e.detail}")
    if not any(e.code in wanted for e in answers):
        print(f"no answer from the driver within {args.wait_s:.1f} s", file=sys.stderr)
        return 1
    return 0 if not any(e.code in ("recovery_failed",) for e in answers) else 1


if __name__ == "__main__":
    sys.exit(main())

"""`handover simbot [--controller hosted]`: simbot, optionally with the controller stack
in its loop.

The composition root of the hosted mode: it builds the controller stack
(services.controller.host.HostedController) from a profile and hands it to simbot's
realtime loop, which calls it every tick and applies its torque directly, as a real
robot's control loop hosts its controller. No torque waits on a Zenoh round trip; hand
targets and alpha come over Zenoh as they arrive. simbot itself never imports the
controller: this module joins the two (handover.driver does the same for the Franka
driver).
"""

from __future__ import annotations

import argparse
import sys

from services.controller.host import HostedController
from services.simbot import service as simbot
from shared.node import run_node
from shared.params import add_profile_arguments, profile_from_args
from shared.robot import robot_model


def add_hosting_arguments(p: argparse.ArgumentParser, default: str, robot_loop: str) -> None:
    """--controller, the profile and --diagnostics-every, for a robot process."""
    p.add_argument("--controller", choices=("standalone", "hosted"), default=default,
                   help=f"hosted: run the controller stack in {robot_loop}; standalone: "
                        "take torque commands from the controller service")
    add_profile_arguments(p)
    p.add_argument("--diagnostics-every", type=int, default=10, metavar="N",
                   help="publish the controller's full diagnostics every N ticks")


def controller_factory(args: argparse.Namespace):
    """What the robot process calls to build its hosted controller stack, or None for a
    standalone controller (arguments of add_hosting_arguments, and --robot)."""
    if args.controller == "standalone":
        return None
    profile = profile_from_args(args, "controller")

    def build(session, topics, log):
        return HostedController(session, topics, profile.controller, log,
                                diagnostics_every=args.diagnostics_every,
                                robot=robot_model(args.robot))

    return build


def build_parser():
    p = simbot.build_parser()
    p.prog = "handover simbot"
    add_hosting_arguments(p, "standalone", "this loop (realtime only)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.controller_factory = controller_factory(args)
    return run_node(simbot.Simbot, args)


if __name__ == "__main__":
    sys.exit(main())

"""`handover simbot [--controller hosted]`: simbot, optionally with the controller stack
in its loop.

The composition root of the hosted mode: it builds the controller stack
(services.controller.host.HostedController) from a profile and hands it to simbot's
realtime loop, which calls it every tick and applies its torque directly, as a real
robot's control loop hosts its controller. No torque waits on a Zenoh round trip; hand
targets and alpha come over Zenoh as they arrive. simbot itself never imports the
controller: this module joins the two.
"""

from __future__ import annotations

import sys

from services.controller.host import HostedController
from services.simbot import service as simbot
from shared.params import add_profile_arguments, profile_from_args
from shared.robot import robot_model


def build_parser():
    p = simbot.build_parser()
    p.prog = "handover simbot"
    p.add_argument("--controller", choices=("standalone", "hosted"), default="standalone",
                   help="hosted: run the controller stack in this loop (realtime only); "
                        "standalone: take torque commands from the controller service")
    add_profile_arguments(p)
    p.add_argument("--diagnostics-every", type=int, default=10, metavar="N",
                   help="publish the controller's full diagnostics every N ticks")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.controller == "standalone":
        return simbot.run(args)
    profile = profile_from_args(args, "controller")

    def controller(session, topics, log):
        return HostedController(session, topics, profile.controller, log,
                                diagnostics_every=args.diagnostics_every,
                                robot=robot_model(args.robot))

    return simbot.run(args, controller)


if __name__ == "__main__":
    sys.exit(main())

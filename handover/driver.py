"""`handover franka [--controller hosted]`: the Franka driver, optionally with the
controller stack in its loop.

The composition root of the driver's hosted mode, as handover.hosted is simbot's: it
builds the controller stack from a profile and hands it to the driver, which calls it
every robot tick; the driver itself never imports the controller.
"""

from __future__ import annotations

import sys

from services.controller.host import HostedController
from services.franka import service as franka
from shared.params import add_profile_arguments, profile_from_args
from shared.robot import robot_model


def build_parser():
    p = franka.build_parser()
    p.add_argument("--controller", choices=("standalone", "hosted"), default="hosted",
                   help="hosted: the controller stack in the driver's loop; standalone: "
                        "take torque commands from the controller service")
    add_profile_arguments(p)
    p.add_argument("--diagnostics-every", type=int, default=10, metavar="N",
                   help="publish the controller's full diagnostics every N ticks")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.controller == "standalone":
        return franka.run(args)
    profile = profile_from_args(args, "controller")

    def controller(session, topics, log):
        return HostedController(session, topics, profile.controller, log,
                                diagnostics_every=args.diagnostics_every,
                                robot=robot_model(args.robot))

    return franka.run(args, controller)


if __name__ == "__main__":
    sys.exit(main())

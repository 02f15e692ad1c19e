"""`handover franka [--controller hosted]`: the Franka driver, with the controller stack in
its loop (the default) or taking a standalone controller's commands.

The composition root of the driver's hosted mode, as handover.hosted is simbot's: it
builds the controller stack from a profile and hands it to the driver, which calls it
every robot tick; the driver itself never imports the controller.
"""

from __future__ import annotations

import sys

from handover.hosted import add_hosting_arguments, controller_factory
from services.franka import service as franka
from shared.node import run_node


def build_parser():
    p = franka.build_parser()
    add_hosting_arguments(p, "hosted", "the driver's loop")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.controller_factory = controller_factory(args)
    return run_node(franka.Franka, args)


if __name__ == "__main__":
    sys.exit(main())

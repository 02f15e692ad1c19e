"""The `handover` command: one entry point for every service and tool.

    handover demo         complete simulated handovers, every service over Zenoh
    handover run          a deployment (sim, robot, laptop) as plain processes
    handover reach        simbot + controller over Zenoh with a scripted target
    handover tune         tune a profile on Optuna: training seeds, judged on held-out ones
    handover tune-reach   sweep controller parameters on the reach, in one process
    handover episode      one simulated handover, the cell's nodes in one process
    handover bench        the paper's experiments (Tables II, IV) against a re-planning baseline
    handover replay       play a headset capture back through the whole system
    handover view         open a session recording (.rrd) in the Rerun viewer
    handover certs        a secure two-machine cell: CA, certificates, credentials, configs
    handover controller   the VMC controller service
    handover simbot       the MuJoCo robot service
    handover franka       the Franka driver (franky-control)
    handover robot        recover the robot after a reflex, or stop it
    handover gripper      the Gripper Control Module service
    handover bridge       the headset bridge: hands in (UDP, the WebXR page, HTS), target out
    handover pair         pair a headset of our UDP protocol with a bridge (its one-time code)
    handover recorder     every stream of the cell into a Rerun .rrd
"""

from __future__ import annotations

import importlib
import sys

from shared.params import ConfigError

COMMANDS = {
    "demo": ("handover.demo", "complete simulated handovers, every service over Zenoh"),
    "run": ("handover.run", "a deployment (sim, robot, laptop) as plain processes"),
    "reach": ("handover.reach", "simbot + controller over Zenoh with a scripted target"),
    "tune": ("handover.tune", "tune a profile on Optuna (training seeds; judged on held-out "
                              "ones; local processes or a Ray cluster)"),
    "tune-reach": ("handover.tune_reach", "sweep controller parameters on the reach, in one "
                                          "process"),
    "episode": ("handover.episode", "one simulated handover, the cell's nodes in one process"),
    "bench": ("handover.bench.cli", "the paper's experiments, Tables II and IV, VMC vs a baseline"),
    "replay": ("handover.replay", "play a headset capture back through the whole system"),
    "view": ("handover.view", "open a session recording (.rrd) in the Rerun viewer"),
    "certs": ("handover.certs", "a secure two-machine cell: lab CA, certificates, "
                                "credentials and Zenoh configs (TLS, mTLS, ACL)"),
    "controller": ("services.controller.service", "the VMC controller service (1 kHz)"),
    "simbot": ("handover.hosted", "the MuJoCo Panda service (1 kHz; --controller hosted "
                                  "runs the controller in its loop)"),
    "franka": ("handover.driver", "the Franka driver on franky-control (1 kHz; --controller "
                                  "hosted runs the controller in its loop)"),
    "robot": ("handover.robot", "ask the robot driver to recover (after a reflex) or stop"),
    "gripper": ("services.gripper.service", "the Gripper Control Module service"),
    "bridge": ("services.headset_bridge.service", "the headset bridge: hands in (UDP, the "
               "WebXR page, HTS), hand target out"),
    "pair": ("handover.pair", "pair a headset of our UDP protocol with a bridge (one-time "
             "code)"),
    "recorder": ("services.recorder.service", "every stream of the cell into a Rerun .rrd"),
}


def usage() -> str:
    width = max(len(c) for c in COMMANDS)
    rows = "\n".join(f"  {c.ljust(width)}  {d}" for c, (_, d) in COMMANDS.items())
    return ("usage: handover <command> [options]\n\ncommands:\n" + rows +
            "\n\n'handover <command> --help' describes a command's options.")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"handover: unknown command {command!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[command][0])
    try:
        return int(module.main(rest) or 0)
    except ConfigError as exc:  # a bad object, profile or --set: named, not a traceback
        print(f"handover {command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

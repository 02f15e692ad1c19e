"""The Franka driver service: a real Franka arm and hand (franky-control) on the robot
topics, as simbot is in simulation.

Each robot tick (the loop follows the robot's own clock, about 1 kHz):
1. take the robot's newest state, and what came in (torque commands, hand commands,
   requests);
2. the torque: hosted, the controller stack in this loop computes it from this state;
   standalone, the newest TorqueCommand, if fresh (a command older than 20 ms holds the
   arm with joint damping, reported as watchdog_hold / watchdog_release);
3. while torque control starts, a ramp scales it in from zero; every torque leaves
   through one limiter, the controller's (shared.torque: finite, within the arm's torque
   limits, at most 1 Nm per tick);
4. publish the JointState (robot_adds_gravity = true), the hand's state at 100 Hz, and,
   hosted, the stack's own messages after the torque went out.
Stamps are this process's clock (shared.clock.now: no wall-clock step shows in it); the
watchdogs measure ages on the monotonic clock or in robot ticks.

Torque control starts only through the safe start: the driver refuses to enable it while
the virtual energy at start or the first commanded torque is past its bound, says which
and by how much, and checks again. A reflex or error (collision, joint or Cartesian
limits, communication, franky's torque watchdog) ends torque control, is reported as an
event with the robot's own reason, and stays until a person asks for recovery
(`handover robot recover`).
"""

from __future__ import annotations

import argparse

from services.franka.core import DriverParams
from services.franka.driver import SERVICE, FrankaDriver
from shared import node
from shared.robot import add_robot_argument, robot_model

# Coulomb friction (Nm per joint) to feed forward. A real Franka's torque commands are
# "without gravity and friction" (libfranka's Torques): the robot compensates both.
# franky-sim's FR3 (mujoco_menagerie's fr3.xml) has joint frictionloss that it does not.
FRICTION_PRESETS = {"none": (0.0,) * 7,
                    "franky-sim": (1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248)}


class Franka(FrankaDriver):
    """The driver's command line (the loop is services/franka/driver.py). A composition
    root that hosts the controller (handover.driver) sets `args.controller_factory`."""

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        add_robot_argument(p, default="fr3")
        d = DriverParams()
        p.add_argument("--fci-host", required=True,
                       help="the robot's FCI address (franky-sim: its loopback address)")
        p.add_argument("--realtime", action="store_true",
                       help="require a realtime kernel (libfranka's RealtimeConfig.Enforce); "
                            "without it libfranka runs on any kernel")
        p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                       help="run the driver's loop thread under SCHED_FIFO at priority N (1-99; "
                            "needs root or CAP_SYS_NICE; 0: normal priority). franky's own "
                            "1 kHz thread is libfranka's, see --realtime")
        p.add_argument("--no-hand", action="store_true", help="the arm has no Franka Hand")
        p.add_argument("--friction", choices=tuple(FRICTION_PRESETS), default="none",
                       help="Coulomb friction feedforward: none for a real arm (its joint "
                            "torque control compensates friction); franky-sim for its MuJoCo "
                            "FR3, whose joints have friction that nothing compensates")
        p.add_argument("--max-start-energy", type=float, default=d.max_start_energy,
                       metavar="J", help="refuse torque control above this virtual energy")
        p.add_argument("--max-start-torque", type=float, default=d.max_start_torque,
                       metavar="NM", help="refuse torque control above this first torque")
        p.add_argument("--ramp-s", type=float, default=d.ramp_s,
                       help="seconds over which torque ramps in at start")
        p.add_argument("--no-auto-enable", action="store_true",
                       help="start with torque control off until `handover robot recover`")
        p.add_argument("--stats-json", help="write the driver's figures here on exit")

    @classmethod
    def resolve_args(cls, args: argparse.Namespace) -> None:
        args.controller_factory = getattr(args, "controller_factory", None)
        try:
            args.params = DriverParams(max_start_energy=args.max_start_energy,
                                       max_start_torque=args.max_start_torque,
                                       ramp_s=args.ramp_s)
        except ValueError as exc:
            raise SystemExit(f"{SERVICE}: {exc}") from None
        args.model = robot_model(args.robot)

    @classmethod
    def from_args(cls, session, topics, args, log) -> FrankaDriver:
        from services.franka.robot import FrankyArm, FrankyHand

        try:
            arm = FrankyArm(args.fci_host, args.params.signal_timeout_s,
                            realtime=args.realtime, friction=FRICTION_PRESETS[args.friction])
        except Exception as exc:  # franky's NetworkException, IncompatibleVersion, ...
            raise SystemExit(f"{SERVICE}: cannot connect to the arm at {args.fci_host}: "
                             f"{type(exc).__name__}: {exc}") from None
        try:
            hand = None if args.no_hand else FrankyHand(args.fci_host, log)
        except Exception as exc:
            raise SystemExit(f"{SERVICE}: cannot connect to the Franka Hand at "
                             f"{args.fci_host} ({type(exc).__name__}: {exc}); "
                             "--no-hand drives the arm alone") from None
        if hand is not None:
            hand.start()
        factory = args.controller_factory
        hosted = None if factory is None else factory(session, topics, log)
        return FrankaDriver(session, topics, arm, hand, args.params, args.model, hosted, log,
                            auto_enable=not args.no_auto_enable,
                            rt_priority=args.rt_priority)

    @classmethod
    def banner(cls, args: argparse.Namespace) -> str:
        return f"{args.model.title} at {args.fci_host}" + \
            (", hosting the controller" if args.controller_factory else "")


def build_parser() -> argparse.ArgumentParser:
    return node.build_parser(Franka, __doc__)


def main(argv: list[str] | None = None) -> int:
    return node.node_main(Franka, argv, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())

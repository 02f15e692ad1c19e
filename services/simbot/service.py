"""The simbot service: a MuJoCo Panda that speaks the robot-side topics at 1 kHz.

lockstep: publish the state of tick k, wait for the torque command answering it, step.
Deterministic for a seed and faster than real time; the clock does not start until the
first command (and the services named by --wait-for) are there.
realtime: a wall-clock 1 kHz loop, the newest command wins; a command older than the
watchdog (20 ms) holds the arm with its brakes and reports it, as a real Franka does.
Its stamps are this process's clock (shared.clock.now: no wall-clock step shows in it);
the loop, and the person with it, starts once the services named by --wait-for are there.
follow (realtime only): the arm is another robot's (the Franka driver's, on a real arm or
franky-sim): its joint states and hand width set simbot's arm every tick, and simbot only
runs the person, the headset and the judge around it (see `--follow`).
hosted (realtime only): the controller stack runs inside this loop, as a real robot's
control loop hosts it; a composition root (handover.hosted) builds it and passes it in,
so this service never imports the controller. Each tick: the stack computes the torque
for the newest state, the physics steps, the new state goes out, and only then does the
stack publish its status, diagnostics and preview.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from services.simbot.core import SimRobot
from services.simbot.human import MOTION_KINDS
from services.simbot.node import HANDOVER_PAUSE_S, SERVICE, SimbotService
from services.simbot.person import BringParams, SimulatedPerson
from shared import node
from shared.capture import CaptureError, read_capture
from shared.pairing import load_client_key
from shared.params import ConfigError, load_simbot_params
from shared.robot import add_robot_argument


class Simbot(SimbotService):
    """simbot's command line (the loop is services/simbot/node.py). A composition root
    that hosts the controller (handover.hosted) sets `args.controller_factory`."""

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        p.add_argument("--config", help="TOML file with a [simbot] table")
        p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
        p.add_argument("--wait-for", default="",
                       help="comma-separated services to wait for before starting the clock")
        p.add_argument("--start-q", help="7 comma-separated joint angles (rad) to start from")
        add_robot_argument(p, default=None)  # None: the config's (panda by default)
        p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                       help="realtime: run the loop thread under SCHED_FIFO at priority N "
                            "(1-99; needs root or CAP_SYS_NICE; 0: normal priority)")
        p.add_argument("--stats-json", help="write round-trip statistics here on exit")
        p.add_argument("--stats-after", type=float, default=0.0, metavar="S",
                       help="realtime: measure the loop's period only after S s (warm-up)")
        p.add_argument("--human", metavar="OBJECT",
                       help="add a simulated person holding this catalog object")
        p.add_argument("--motion", default="still", choices=MOTION_KINDS,
                       help="how the simulated person moves")
        p.add_argument("--seed", type=int, default=0,
                       help="seed of the person's motion and headset")
        p.add_argument("--cooperative", action="store_true",
                       help="with --human: the person brings the object toward the approaching "
                            "gripper and answers the robot's requests to bring it closer (the "
                            "bench's person for a cooperative profile)")
        p.add_argument("--replay", metavar="CAPTURE",
                       help="add a person who does what a headset capture saw (instead of "
                            "--human)")
        p.add_argument("--headset-udp", metavar="HOST:PORT",
                       help="where the simulated headset sends its frames (the bridge)")
        p.add_argument("--headset-key", metavar="FILE",
                       help="the simulated headset's pairing key file (handover pair writes "
                            "one); without it its frames go unsealed, which a bridge refuses")
        p.add_argument("--handovers", type=int, default=1, metavar="N",
                       help="with --human: hand over N times, the arm back at its start and the "
                            "object in the hand again after each verdict (seed + 1 each time)")
        p.add_argument("--between", type=float, default=HANDOVER_PAUSE_S, metavar="S",
                       help="seconds of simulation between a verdict and the next handover")
        p.add_argument("--no-reflexes", action="store_true",
                       help="the arm does not stop at the Franka's reflexes (joint and Cartesian "
                            "limits): only to study a controller as if the arm had none")
        p.add_argument("--follow", action="store_true",
                       help="realtime, with a person: do not simulate the arm, follow another "
                            "robot's joint states (robot/joint_state: the Franka driver on a "
                            "real arm or franky-sim) and run only the person, the headset and "
                            "the judge around it; the object stays where the person holds it")

    @classmethod
    def resolve_args(cls, args: argparse.Namespace) -> None:
        factory = getattr(args, "controller_factory", None)
        args.controller_factory = factory
        try:
            params = load_simbot_params(args.config)
            if args.start_q:
                params = replace(params, start_q=_joint_angles(args.start_q))
            if args.robot:
                params = replace(params, robot=args.robot)
            if args.no_reflexes:
                params = replace(params, reflexes=False)
            args.robot = params.robot  # a hosted controller takes the arm simbot simulates
            args.params = params
            args.person = args.sim_robot = None
            if args.replay:
                args.person = SimulatedPerson.from_capture(params, read_capture(args.replay))
            elif args.human:
                args.person = SimulatedPerson.build(
                    params, args.human, args.motion, args.seed,
                    bring=BringParams() if args.cooperative else None)
            else:
                args.sim_robot = SimRobot(params)  # refuses a start pose outside the limits
            args.udp = None
            args.key = load_client_key(Path(args.headset_key))[1] if args.headset_key \
                else None
            if args.headset_udp:
                host, _, port = args.headset_udp.rpartition(":")
                args.udp = (host or "127.0.0.1", int(port))
        except (ConfigError, CaptureError, ValueError) as exc:  # PairingError: ValueError
            raise SystemExit(f"{SERVICE}: {exc}") from None
        if factory is not None and args.timing != "realtime":
            raise SystemExit(f"{SERVICE}: a hosted controller needs --timing realtime")
        if args.handovers < 1 or (args.handovers > 1 and (not args.human or args.follow)):
            raise SystemExit(f"{SERVICE}: --handovers N (N >= 1) repeats a simulated "
                             "person's handover (--human, not --replay or --follow)")
        if args.cooperative and not args.human:
            raise SystemExit(f"{SERVICE}: --cooperative is the simulated person's (--human)")
        if args.follow and (args.person is None or args.timing != "realtime"
                            or factory is not None):
            raise SystemExit(f"{SERVICE}: --follow needs a person (--human or --replay), "
                             "--timing realtime and no hosted controller (the followed "
                             "robot runs its own)")
        args.wait_for = tuple(s for s in args.wait_for.split(",") if s)

    @classmethod
    def from_args(cls, session, topics, args, log) -> SimbotService:
        factory = args.controller_factory
        hosted = None if factory is None else factory(session, topics, log)
        return SimbotService(session, topics, args.params, args.timing, args.wait_for,
                             wait=args.wait, logger=log, robot=args.sim_robot,
                             person=args.person, headset_udp=args.udp, headset_key=args.key,
                             controller=hosted, rt_priority=args.rt_priority,
                             stats_after_s=args.stats_after, follow=args.follow,
                             handovers=args.handovers, between_s=args.between)

    @classmethod
    def banner(cls, args: argparse.Namespace) -> str:
        return args.timing + (", hosting the controller" if args.controller_factory else "")


def build_parser() -> argparse.ArgumentParser:
    return node.build_parser(Simbot, __doc__)


def main(argv: list[str] | None = None) -> int:
    return node.node_main(Simbot, argv, __doc__)


def _joint_angles(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--start-q {text!r}: expected 7 comma-separated angles (rad)") \
            from None


if __name__ == "__main__":
    raise SystemExit(main())

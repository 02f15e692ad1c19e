"""The controller service: joint state + hand target + alpha in, torques out, each tick.

The standalone host of the controller stack (services.controller.stack), one Zenoh hop
from the robot: for lockstep runs, tools, and a controller on another machine. At 1 kHz
on a real robot the robot process hosts the same stack in its own loop instead
(services.controller.host). One event loop on one thread: poll the inboxes (each message
validated there), run the stack, send. Every torque leaves through the stack's limiter.
Per tick it publishes the torque command and the ControlStatus; the diagnostics and the
grasp preview at their own rates (only when someone subscribes).

In realtime the hand targets are stamped by the bridge's clock, the joint states by the
robot's, maybe on two machines: each target is taken in with its stamp mapped into the
robot's clock (shared.clock, both clocks estimated from what arrives here), so that the
stack's freshness test compares two stamps of one clock.
"""

from __future__ import annotations

import argparse
import logging
import time

from services.controller.host import ControllerOutputs
from services.controller.stack import ControlStack, StackTick
from shared import messages as m
from shared.bus import Idle
from shared.node import Node, node_main
from shared.params import ControllerParams, add_profile_arguments, profile_from_args
from shared.robot import PANDA, RobotModel, add_robot_argument, robot_model
from shared.stats import LatencyStats
from shared.sync import StateJoin
from shared.topics import Topics

SYNC_CHOICES = ("hand_target", "alpha")
# Realtime hybrid wait: states come every 1 ms; spin from 0.7 ms after the last one until
# 3 ms (a late state), sleep otherwise.
SPIN_BEFORE_S, SPIN_UNTIL_S = 0.0007, 0.003


class ControllerService(Node):
    """Wires the ControlStack to the topics. `timing` is "lockstep" or "realtime".

    One loop on one thread, as a dora node: poll the inboxes, compute a tick when its
    inputs are complete, send. In realtime only the newest joint state is kept and
    answered at once with the newest inputs. In lockstep every state is answered in order,
    each once every input named in `sync` has answered the previous state (shared.sync),
    which makes the run deterministic.
    """

    NAME = "controller"

    def __init__(self, session, topics: Topics, params: ControllerParams, timing: str,
                 sync: tuple[str, ...] = (), lockstep_timeout_s: float = 2.0,
                 wait: str = "auto", logger: logging.Logger | None = None,
                 diagnostics_every: int = 10, preview_every: int = 10,
                 robot: RobotModel = PANDA) -> None:
        super().__init__(session, topics, logger, idle=Idle.for_timing(timing, wait))
        self.params, self.timing = params, timing
        self.stack = ControlStack(params, count=self.counters.add, event=self.events.emit,
                                  robot=robot)
        self.join = StateJoin(SYNC_CHOICES, timing, self.counters.add, self.log, sync,
                              lockstep_timeout_s, remote=("hand_target",), states_clock=True)
        self.compute_us = LatencyStats()
        self.send_us = LatencyStats()
        self._last_command: m.TorqueCommand | None = None  # for a robot that asks again
        self.last_tick: StackTick | None = None  # what the last tick decided, all of it
        self._last_state_at = 0.0

        self.pub_tau = self.publisher("torque_command")
        self.outputs = ControllerOutputs(session, topics, diagnostics_every, preview_every)
        self.inbox_state = self.inbox("joint_state")
        self.inbox_inputs = {name: self.inbox(name) for name in SYNC_CHOICES}
        self.inbox_info = self.inbox("robot_info")
        self.robot = robot
        self.robot_model: str | None = None  # what the robot says it is

    @property
    def armed(self) -> bool:
        return self.stack.armed

    # --- the loop ----------------------------------------------------------------------

    def poll_once(self) -> bool:
        """Take in what arrived and compute at most one tick; True if a tick was done."""
        for name, inbox in self.inbox_inputs.items():
            self.join.take(name, inbox.drain())
        for info in self.inbox_info.drain():
            self._robot_info(info)
        states = self.inbox_state.drain()
        if states:
            self._last_state_at = time.monotonic()
        self.join.take_states(states)
        state = self.join.next_state()
        if state is None:
            return False
        self.handle(state)
        return True

    def hot(self) -> bool:
        """Realtime: is the next joint state about to arrive (spin-wait for it)?"""
        since = time.monotonic() - self._last_state_at
        return SPIN_BEFORE_S <= since <= SPIN_UNTIL_S

    def _robot_info(self, info: m.RobotInfo) -> None:
        if info.model == self.robot_model:
            return
        self.robot_model = info.model
        if info.model != self.robot.name:
            self.events.emit(info.stamp, "robot_model_mismatch", "error",
                             f"the robot is a {info.model} ({info.driver}), this controller "
                             f"has the {self.robot.name}'s limits and kinematics: it sends "
                             f"no torque (start it with --robot {info.model})")

    def handle(self, state: m.JointState) -> None:
        if self.robot_model is not None and self.robot_model != self.robot.name:
            self.counters.add("robot_model_mismatch_ticks")  # no answer: the robot holds
            return
        t0 = time.perf_counter()
        if self.join.repeat(state):
            if self._last_command is not None:  # the robot asked again: the same answer
                self.pub_tau.put(self._last_command)
            return
        if self.join.went_back(state):
            self.log.warning("joint state seq went back (%d -> %d): robot restarted",
                             self.join.last[0], state.seq)
            self.stack.reset()
            self.join.reset()
        tick = self.stack.tick(state, self.join.input("hand_target"), self.join.input("alpha"))
        t1 = time.perf_counter()
        command = m.TorqueCommand(stamp=state.stamp, seq=state.seq, tau=tick.tau)
        self.pub_tau.put(command)
        # compute: state in hand to torque out of the limiter; send: build, encode, hand over.
        compute_us = (t1 - t0) * 1e6
        self.compute_us.add(compute_us)
        self.send_us.add((time.perf_counter() - t1) * 1e6)
        self._last_command, self.last_tick = command, tick
        self.join.done(state)
        self.stamp = state.stamp
        self.outputs.publish(state, tick, compute_us)

    def stats(self) -> dict:
        # realtime: the robot's clock minus the hand targets' (plus their crossings), s
        target, robot = self.join.input_clock.offset, self.join.states_clock.offset
        offset = None if target is None or robot is None else target - robot
        return {"ticks": self.compute_us.count, "counters": self.counters.snapshot(),
                **self.compute_us.summary("compute_us"), **self.send_us.summary("send_us"),
                "target_clock_offset_s": offset}

    # --- the command line ----------------------------------------------------------------

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        add_profile_arguments(p)
        add_robot_argument(p)
        p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
        p.add_argument("--sync", default="", help=f"lockstep inputs to await: {SYNC_CHOICES}")
        p.add_argument("--diagnostics-every", type=int, default=10, metavar="N",
                       help="publish the full diagnostics every N ticks (the status: every "
                            "tick)")
        p.add_argument("--stats-json", help="write compute-time statistics here on exit")

    @classmethod
    def resolve_args(cls, args: argparse.Namespace) -> None:
        args.profile = profile_from_args(args, cls.NAME)
        args.sync = tuple(s for s in args.sync.split(",") if s)
        unknown = [s for s in args.sync if s not in SYNC_CHOICES]
        if unknown:
            raise SystemExit(f"--sync: unknown input {unknown[0]!r} (choose from "
                             f"{SYNC_CHOICES})")

    @classmethod
    def from_args(cls, session, topics, args, log) -> ControllerService:
        return cls(session, topics, args.profile.controller, args.timing, args.sync,
                   wait=args.wait, logger=log, diagnostics_every=args.diagnostics_every,
                   robot=robot_model(args.robot))

    @classmethod
    def banner(cls, args: argparse.Namespace) -> str:
        return f"profile {args.profile.name}, {args.robot}, {args.timing}"


def main(argv: list[str] | None = None) -> int:
    return node_main(ControllerService, argv, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())

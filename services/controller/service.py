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
import collections
import logging
import threading
import time

from services.controller.host import ControllerOutputs
from services.controller.stack import ControlStack
from shared import clock
from shared import messages as m
from shared.bus import (
    Counters,
    Events,
    Health,
    Idle,
    Inbox,
    add_bus_arguments,
    bus_from_args,
    control_publisher,
    run_service,
    setup_logging,
)
from shared.params import ControllerParams, add_profile_arguments, profile_from_args
from shared.robot import PANDA, RobotModel, add_robot_argument, robot_model
from shared.stats import LatencyStats
from shared.sync import StampedInput
from shared.topics import Topics

SERVICE = "controller"
SYNC_CHOICES = ("hand_target", "alpha")
# Realtime hybrid wait: states come every 1 ms; spin from 0.7 ms after the last one until
# 3 ms (a late state), sleep otherwise.
SPIN_BEFORE_S, SPIN_UNTIL_S = 0.0007, 0.003


class ControllerService:
    """Wires the ControlStack to the topics. `timing` is "lockstep" or "realtime".

    One loop on one thread, as a dora node: poll the inboxes, compute a tick when its
    inputs are complete, send. In realtime only the newest joint state is kept and
    answered at once with the newest inputs. In lockstep every state is answered in order,
    each once every input named in `sync` has answered the previous state (shared.sync),
    which makes the run deterministic.
    """

    def __init__(self, session, topics: Topics, params: ControllerParams, timing: str,
                 sync: tuple[str, ...] = (), lockstep_timeout_s: float = 2.0,
                 wait: str = "auto", logger: logging.Logger | None = None,
                 diagnostics_every: int = 10, preview_every: int = 10,
                 robot: RobotModel = PANDA) -> None:
        self.log = logger or logging.getLogger(SERVICE)
        self.params, self.timing = params, timing
        self.sync = sync if timing == "lockstep" else ()
        self.lockstep_timeout_s = lockstep_timeout_s
        self.idle = Idle.for_timing(timing, wait)
        self.counters = Counters()
        self.events = Events(session, topics, SERVICE, self.log)
        self.stack = ControlStack(params, count=self.counters.add, event=self.events.emit,
                                  robot=robot)
        self.inputs = {"hand_target": StampedInput("hand_target"),
                       "alpha": StampedInput("alpha")}
        self.compute_us = LatencyStats()
        self.send_us = LatencyStats()
        self._pending: collections.deque[tuple[float, m.JointState]] = collections.deque()
        self._last: tuple[int, float, bytes] | None = None  # (seq, stamp, command bytes)
        self._prev_stamp: float | None = None
        self._last_state_at = 0.0
        # realtime: the robot's and the bridge's clocks, as seen from this process
        self.robot_clock = clock.RemoteClock()
        self.target_clock = clock.RemoteClock()

        self.pub_tau = control_publisher(session, topics.torque_command)
        self.outputs = ControllerOutputs(session, topics, diagnostics_every, preview_every)
        self.inbox_state = Inbox(session, topics.joint_state, m.JointState, self.counters,
                                 self.log)
        self.inbox_inputs = {
            "hand_target": Inbox(session, topics.hand_target, m.HandTarget, self.counters,
                                 self.log),
            "alpha": Inbox(session, topics.alpha, m.Alpha, self.counters, self.log),
        }
        self.inbox_info = Inbox(session, topics.robot_info, m.RobotInfo, self.counters,
                                self.log)
        self.robot = robot
        self.robot_model: str | None = None  # what the robot says it is
        self.health = Health(session, topics, SERVICE, self.counters)

    @property
    def armed(self) -> bool:
        return self.stack.armed

    # --- the loop ----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if not self.poll_once():
                self.idle(hot=self._state_due())
            self.health.maybe_publish(self._prev_stamp or 0.0)
        self.health.publish(self._prev_stamp or 0.0)

    def poll_once(self) -> bool:
        """Take in what arrived and compute at most one tick; True if a tick was done."""
        realtime = self.timing == "realtime"
        for name, inbox in self.inbox_inputs.items():
            msgs = inbox.drain()
            # A receive time is read after the drain: never before the message was here.
            now = clock.now() if realtime and msgs and name == "hand_target" else None
            for msg in msgs:
                if now is not None:
                    msg = self.target_clock.restamp(msg, now, into=self.robot_clock)
                self.inputs[name].push(msg.stamp, msg)
        for info in self.inbox_info.drain():
            self._robot_info(info)
        if self.timing == "realtime":
            # Only the newest state is worth answering: the robot has moved on.
            states = self.inbox_state.drain()
            now = clock.now()
            for state in states:
                self.robot_clock.observe(state.stamp, now)
            if len(states) > 1:
                self.counters.add("skipped_states", len(states) - 1)
            if states:
                self._last_state_at = time.monotonic()
                self._pending.append((self._last_state_at, states[-1]))
        else:
            state = self.inbox_state.poll()
            if state is not None:
                self._pending.append((time.monotonic(), state))
        if not self._pending:
            return False
        if self._ready():
            self.handle(self._pending.popleft()[1])
            return True
        if time.monotonic() - self._pending[0][0] > self.lockstep_timeout_s:
            self._sync_timeout()
            self.handle(self._pending.popleft()[1])
            return True
        return False

    def _state_due(self) -> bool:
        """Realtime: is the next joint state about to arrive (spin-wait for it)?"""
        since = time.monotonic() - self._last_state_at
        return SPIN_BEFORE_S <= since <= SPIN_UNTIL_S

    def _ready(self) -> bool:
        if not self.sync or self._prev_stamp is None:
            return True
        return all(self.inputs[n].watermark >= self._prev_stamp for n in self.sync)

    def _sync_timeout(self) -> None:
        missing = [n for n in self.sync if self.inputs[n].watermark < (self._prev_stamp or 0.0)]
        for name in missing:
            self.counters.add(f"sync_timeout.{name}")
        self.log.warning("lockstep: no %s for t=%.3f s within %.1f s: going on without",
                         ", ".join(missing), self._prev_stamp or 0.0, self.lockstep_timeout_s)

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
        if self._last is not None:
            seq, stamp, payload = self._last
            if state.seq == seq and state.stamp == stamp:
                self.pub_tau.put(payload)  # the robot asked again: same answer
                self.counters.add("repeated_states")
                return
            if state.seq < seq:
                self.log.warning("joint state seq went back (%d -> %d): robot restarted",
                                 seq, state.seq)
                self._reset()
        tick = self.stack.tick(state, self._input_for("hand_target"), self._input_for("alpha"))
        t1 = time.perf_counter()
        payload = m.TorqueCommand(stamp=state.stamp, seq=state.seq, tau=tick.tau).encode()
        self.pub_tau.put(payload)
        # compute: state in hand to torque out of the limiter; send: encode and hand over.
        compute_us = (t1 - t0) * 1e6
        self.compute_us.add(compute_us)
        self.send_us.add((time.perf_counter() - t1) * 1e6)
        self._last = (state.seq, state.stamp, payload)
        self._prev_stamp = state.stamp
        self.outputs.publish(state, tick, compute_us)

    def _reset(self) -> None:
        self.stack.reset()
        self.robot_clock = clock.RemoteClock()  # a restarted robot: maybe another base
        self._last = None
        self._prev_stamp = None
        for track in self.inputs.values():
            track.clear()

    def _input_for(self, name: str):
        """The input to use for this tick (see shared.sync)."""
        track = self.inputs[name]
        if name in self.sync:
            item = None if self._prev_stamp is None else track.at_or_before(self._prev_stamp)
        else:
            item = track.latest()
        return None if item is None else item[1]

    def stats(self) -> dict:
        # realtime: the robot's clock minus the hand targets' (plus their crossings), s
        target, robot = self.target_clock.offset, self.robot_clock.offset
        offset = None if target is None or robot is None else target - robot
        return {"ticks": self.compute_us.count, "counters": self.counters.snapshot(),
                **self.compute_us.summary("compute_us"), **self.send_us.summary("send_us"),
                "target_clock_offset_s": offset}

    def close(self) -> None:
        for inbox in (self.inbox_state, self.inbox_info, *self.inbox_inputs.values()):
            inbox.close()
        self.health.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover controller", description=__doc__)
    add_bus_arguments(p)
    add_profile_arguments(p)
    add_robot_argument(p)
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--sync", default="", help=f"lockstep inputs to await: {SYNC_CHOICES}")
    p.add_argument("--diagnostics-every", type=int, default=10, metavar="N",
                   help="publish the full diagnostics every N ticks (the status: every tick)")
    p.add_argument("--stats-json", help="write compute-time statistics here on exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    profile = profile_from_args(args, SERVICE)
    bus = bus_from_args(args)
    sync = tuple(s for s in args.sync.split(",") if s)
    unknown = [s for s in sync if s not in SYNC_CHOICES]
    if unknown:
        raise SystemExit(f"--sync: unknown input {unknown[0]!r} (choose from {SYNC_CHOICES})")
    return run_service(
        SERVICE, bus,
        lambda session: ControllerService(session, bus.topics, profile.controller,
                                          args.timing, sync, wait=args.wait, logger=log,
                                          diagnostics_every=args.diagnostics_every,
                                          robot=robot_model(args.robot)),
        log, args.stats_json, f"profile {profile.name}, {args.robot}, {args.timing}")


if __name__ == "__main__":
    raise SystemExit(main())

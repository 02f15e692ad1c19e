"""The gripper module service: the Gripper Control Module wired to the topics.

Each joint state is one tick of the module: it observes the hand's speed (from the hand
target), the pair distances (from the controller's ControlStatus) and the hand's report,
then publishes alpha for the controller, a gripper command when it decides one, its state,
and an event for every transition with the reason.

In lockstep the tick at state t uses the controller's status and the hand target stamped
at or before the previous state (waiting for them, as shared.sync describes), and its alpha carries
stamp t: the controller, run with `--sync alpha`, then sees the same alpha at the same
tick in every run.

In realtime each hand target is taken in with its stamp mapped into this process's clock
(the bridge may run on another machine, with another clock: shared.clock), and a target
older than the controller's target_timeout_s counts as an untracked hand: a bridge that
fell silent leaves the module no hand to activate or close on.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from services.gripper.core import Decision, GripperModule
from services.gripper.observation import Observation, observe
from shared import clock
from shared import messages as m
from shared.bus import (
    Counters,
    Events,
    Health,
    Idle,
    Inbox,
    Outlet,
    add_bus_arguments,
    bus_from_args,
    run_service,
    setup_logging,
)
from shared.geometry import points_frame_angle
from shared.params import Profile, add_profile_arguments, profile_from_args
from shared.sync import StampedInput
from shared.topics import Topics

SERVICE = "gripper"


class GripperService:
    def __init__(self, session, topics: Topics, profile: Profile, timing: str,
                 lockstep_timeout_s: float = 2.0, wait: str = "auto",
                 logger: logging.Logger | None = None) -> None:
        self.log = logger or logging.getLogger(SERVICE)
        self.timing, self.lockstep_timeout_s = timing, lockstep_timeout_s
        self.module = GripperModule(profile.gripper, profile.controller.alpha)
        self.target_timeout_s = profile.controller.target_timeout_s
        self.target_clock = clock.RemoteClock()  # realtime: the bridge's, seen from here
        self.idle = Idle.for_timing(timing, wait)
        self.counters = Counters()
        self.tracks = {name: StampedInput(name) for name in ("status", "hand_target")}
        self.gripper: m.GripperState | None = None
        self._prev_stamp: float | None = None
        self._last_tick: tuple[int, float] | None = None  # (seq, stamp) last handled
        self._reason = "start"
        self._transition_rotation_error = 0.0  # rad, at the last transition
        self._pending: list[tuple[float, m.JointState]] = []

        self.pub_alpha = session.declare_publisher(topics.alpha)
        self.pub_command = session.declare_publisher(topics.gripper_command)
        self.pub_state = Outlet(session, topics.gripper_module_state)
        self.events = Events(session, topics, SERVICE, self.log)
        self.inbox_state = Inbox(session, topics.joint_state, m.JointState, self.counters,
                                 self.log)
        self.inbox_gripper = Inbox(session, topics.gripper_state, m.GripperState,
                                   self.counters, self.log)
        self.inboxes = {
            "status": Inbox(session, topics.control_status, m.ControlStatus,
                            self.counters, self.log),
            "hand_target": Inbox(session, topics.hand_target, m.HandTarget, self.counters,
                                 self.log),
        }
        self.health = Health(session, topics, SERVICE, self.counters)

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if not self.poll_once():
                self.idle()
            self.health.maybe_publish(self._prev_stamp or 0.0)
        self.health.publish(self._prev_stamp or 0.0)

    def poll_once(self) -> bool:
        states = self.inbox_state.drain()
        if self.timing == "realtime" and len(states) > 1:
            self.counters.add("skipped_states", len(states) - 1)
            states = states[-1:]
        self._pending += [(time.monotonic(), s) for s in states]
        # Read the hand's report after the joint states: what came with a state is here.
        for g in self.inbox_gripper.drain():
            self.gripper = g
        for name, inbox in self.inboxes.items():
            msgs = inbox.drain()
            # A receive time is read after the drain: never before the message was here.
            now = clock.now() if self.timing == "realtime" and msgs \
                and name == "hand_target" else None
            for msg in msgs:
                if now is not None:
                    msg = self.target_clock.restamp(msg, now)
                self.tracks[name].push(msg.stamp, msg)
        if not self._pending:
            return False
        waited, state = self._pending[0]
        if not self._ready() and time.monotonic() - waited < self.lockstep_timeout_s:
            return False
        self._pending.pop(0)
        self.handle(state)
        return True

    def _ready(self) -> bool:
        if self.timing != "lockstep" or self._prev_stamp is None:
            return True
        return all(t.watermark >= self._prev_stamp for t in self.tracks.values())

    def _input(self, name: str):
        track = self.tracks[name]
        if self.timing == "lockstep":
            item = None if self._prev_stamp is None else track.at_or_before(self._prev_stamp)
        else:
            item = track.latest()
        return None if item is None else item[1]

    def observe(self, state: m.JointState) -> Observation:
        target = self._input("hand_target")
        fresh = self.timing != "realtime" or target is None \
            or clock.now() - target.stamp <= self.target_timeout_s
        return observe(state.stamp, state.gripper_width, self._input("status"), target,
                       self.gripper, fresh)

    def handle(self, state: m.JointState) -> None:
        if (state.seq, state.stamp) == self._last_tick:
            # The robot asking again (start-up): one tick of the module per robot tick.
            self.counters.add("repeated_states")
            return
        self._last_tick = (state.seq, state.stamp)
        obs = self.observe(state)
        decision = self.module.step(obs)
        self._prev_stamp = state.stamp
        self.pub_alpha.put(m.Alpha(stamp=state.stamp, alpha=decision.alpha,
                                   shift=decision.shift, shift_x=decision.shift_x,
                                   posture=decision.posture, tilt=decision.tilt).encode())
        if decision.command is not None:
            c = decision.command
            self.pub_command.put(m.GripperCommand(
                stamp=state.stamp, seq=self.module.command_seq, action=c.action,
                width=c.width, speed=c.speed, force=c.force, epsilon_inner=c.epsilon_inner,
                epsilon_outer=c.epsilon_outer).encode())
            self.counters.add(f"command_{c.action}")
        if decision.transition is not None:
            self._report(decision)
            # Computed on a transition's tick (the close's is Table I's e_theta) and kept
            # until the next: it costs 0.1 ms, a tenth of a core at 1 kHz beside the
            # robot's loop, and a reader that lost the transition's state still has it.
            self._transition_rotation_error = self._rotation_error()
        if self.pub_state.wanted:
            self.pub_state.put(m.GripperModuleState(
                stamp=state.stamp, phase=decision.phase.value, alpha=decision.alpha,
                hand_speed=obs.hand_speed or 0.0, hand_tracked=obs.hand_speed is not None,
                max_pair_distance=float(np.max(obs.pair_distances))
                if obs.pair_distances is not None else 0.0,
                has_target=obs.pair_distances is not None, reason=self._reason[:256],
                rotation_error=self._transition_rotation_error, request=decision.request,
            ).encode())

    def _rotation_error(self) -> float:
        """The angle (rad) between the frames the gripper points and the target points
        span, of the status the module judged by (Table I's e_theta at the close)."""
        status = self._input("status")
        if status is None or not status.has_target:
            return 0.0
        return points_frame_angle(status.gripper_points, status.target_points)

    def _report(self, decision: Decision) -> None:
        tr = decision.transition
        self._reason = f"{tr.source.value} -> {tr.target.value}: {tr.reason}"
        stalled = tr.escalation
        code = "approach_stalled" if stalled else f"to_{tr.target.value}"
        self.counters.add(code)
        self.events.emit(tr.t, code, "warning" if stalled else "info",
                         f"t={tr.t:.3f} s {self._reason}")

    def stats(self) -> dict:
        return {"phase": self.module.phase.value, "counters": self.counters.snapshot()}

    def close(self) -> None:
        for inbox in (self.inbox_state, self.inbox_gripper, *self.inboxes.values()):
            inbox.close()
        self.health.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover gripper", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_profile_arguments(p, "gripper.close_after_s=1.5")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--stats-json", help="write the final phase and counters here on exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    profile = profile_from_args(args, SERVICE)
    bus = bus_from_args(args)
    return run_service(
        SERVICE, bus,
        lambda session: GripperService(session, bus.topics, profile, args.timing,
                                       wait=args.wait, logger=log),
        log, args.stats_json, f"profile {profile.name}, {args.timing}")


if __name__ == "__main__":
    raise SystemExit(main())

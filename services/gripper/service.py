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

from services.gripper.core import GripperModule
from services.gripper.decision import Decision
from services.gripper.observation import ObjectGrasp, Observation, observe
from shared import clock
from shared import messages as m
from shared.bus import Idle
from shared.catalog import load_catalog
from shared.geometry import points_frame_angle
from shared.node import Node, node_main
from shared.params import Profile, add_profile_arguments, profile_from_args
from shared.sync import StateJoin
from shared.topics import Topics

INPUTS = ("status", "hand_target")  # joined to each joint state (shared.sync)


class GripperService(Node):
    NAME = "gripper"

    def __init__(self, session, topics: Topics, profile: Profile, timing: str,
                 lockstep_timeout_s: float = 2.0, wait: str = "auto",
                 logger: logging.Logger | None = None) -> None:
        super().__init__(session, topics, logger, idle=Idle.for_timing(timing, wait))
        self.timing = timing
        self.module = GripperModule(profile.gripper, profile.controller.alpha)
        self.target_timeout_s = profile.controller.target_timeout_s
        self.join = StateJoin(INPUTS, timing, self.counters.add, self.log, sync=INPUTS,
                              timeout_s=lockstep_timeout_s, remote=("hand_target",))
        self.gripper: m.GripperState | None = None
        # The fingers' pre-shape needs each object's grasp width, and closing early its
        # grasp's depth (a generated grasp's): the catalog's.
        self.objects = {name: ObjectGrasp(o.grasp_width, o.grasp_depth)
                        for name, o in load_catalog().items()}
        self._reason = "start"
        self._transition_rotation_error = 0.0  # rad, at the last transition
        self.last_decision: Decision | None = None  # of the last tick, all of it

        self.pub_alpha = self.publisher("alpha")
        self.pub_command = self.publisher("gripper_command")
        self.pub_state = self.outlet("gripper_module_state")
        self.inbox_state = self.inbox("joint_state")
        self.inbox_gripper = self.inbox("gripper_state")
        self.inboxes = {"status": self.inbox("control_status"),
                        "hand_target": self.inbox("hand_target")}

    def poll_once(self) -> bool:
        self.join.take_states(self.inbox_state.drain())
        # Read the hand's report after the joint states: what came with a state is here.
        for g in self.inbox_gripper.drain():
            self.gripper = g
        for name, inbox in self.inboxes.items():
            self.join.take(name, inbox.drain())
        state = self.join.next_state()
        if state is None:
            return False
        self.handle(state)
        return True

    def observe(self, state: m.JointState) -> Observation:
        target = self.join.input("hand_target")
        fresh = self.timing != "realtime" or target is None \
            or clock.now() - target.stamp <= self.target_timeout_s
        return observe(state.stamp, state.gripper_width, self.join.input("status"), target,
                       self.gripper, fresh, self.objects)

    def handle(self, state: m.JointState) -> None:
        if self.join.repeat(state):
            return  # the robot asking again (start-up): one module tick per robot tick
        obs = self.observe(state)
        decision = self.module.step(obs)
        self.join.done(state)
        self.stamp = state.stamp
        self.pub_alpha.put(m.Alpha(stamp=state.stamp, alpha=decision.alpha,
                                   shift=decision.shift, shift_x=decision.shift_x,
                                   posture=decision.posture, tilt=decision.tilt,
                                   deeper=decision.deeper))
        if decision.command is not None:
            c = decision.command
            self.pub_command.put(m.GripperCommand(
                stamp=state.stamp, seq=self.module.command_seq, action=c.action,
                width=c.width, speed=c.speed, force=c.force, epsilon_inner=c.epsilon_inner,
                epsilon_outer=c.epsilon_outer))
            self.counters.add(f"command_{c.action}")
        self.last_decision = decision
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
                max_pair_distance=max(obs.pair_distances.tolist())
                if obs.pair_distances is not None else 0.0,
                has_target=obs.pair_distances is not None, reason=self._reason[:256],
                rotation_error=self._transition_rotation_error, request=decision.request,
            ))

    def _rotation_error(self) -> float:
        """The angle (rad) between the frames the gripper points and the target points
        span, of the status the module judged by (Table I's e_theta at the close)."""
        status = self.join.input("status")
        if status is None or not status.has_target:
            return 0.0
        return points_frame_angle(status.gripper_points, status.target_points)

    def _report(self, decision: Decision) -> None:
        tr = decision.transition
        self._reason = f"{tr.source.value} -> {tr.target.value}: {tr.reason}"
        stalled = tr.escalation and not tr.event
        code = tr.event or ("approach_stalled" if stalled else f"to_{tr.target.value}")
        self.counters.add(code)
        self.events.emit(tr.t, code, "warning" if stalled else "info",
                         f"t={tr.t:.3f} s {self._reason}")

    def stats(self) -> dict:
        return {"phase": self.module.phase.value, "counters": self.counters.snapshot()}

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        add_profile_arguments(p, "gripper.close_after_s=1.5")
        p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
        p.add_argument("--stats-json", help="write the final phase and counters here on exit")

    @classmethod
    def resolve_args(cls, args: argparse.Namespace) -> None:
        args.profile = profile_from_args(args, cls.NAME)

    @classmethod
    def from_args(cls, session, topics, args, log) -> GripperService:
        return cls(session, topics, args.profile, args.timing, wait=args.wait, logger=log)

    @classmethod
    def banner(cls, args: argparse.Namespace) -> str:
        return f"profile {args.profile.name}, {args.timing}"


def main(argv: list[str] | None = None) -> int:
    return node_main(GripperService, argv, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())

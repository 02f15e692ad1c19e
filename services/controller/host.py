"""The controller stack on the bus: its outputs, and hosting it in a robot's own loop.

`ControllerOutputs` publishes what a tick decided, at the rates its readers need: the
ControlStatus every tick (the gripper module reads it: pair distances, tracking, the
joint-limit torque), the full ControllerDiagnostics every `diagnostics_every` ticks (plots,
the recorder) and the grasp preview every `preview_every` ticks (the headset draws it at
its own 72-90 Hz). Both hosts use it: the standalone controller service and
`HostedController`.

`HostedController` is the stack inside a robot's 1 kHz loop, as ros2_control loads a
controller into the hardware loop: the robot process (simbot in realtime, the Franka
driver) calls `torque(state)` every tick and sends the result to its motors itself, so no
tick waits on a Zenoh round trip; then `publish()`, which sends the stack's outputs, takes
in the newest hand target and alpha from Zenoh and prepares a new hand frame, all after
the torque went out. A composition root builds it and hands it to the robot process;
the robot service never imports the controller.

Hand targets come from the bridge, which may run on another machine with another clock:
each is taken in with its stamp mapped into this process's clock (shared.clock), the
clock the robot stamps its states with, so that the stack's freshness test compares two
stamps of one clock.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from services.controller.stack import ControlStack, RobotState, StackTick
from shared import clock
from shared import components as table
from shared import messages as m
from shared.bus import Outlet
from shared.geometry import matrix_to_pose
from shared.node import Node
from shared.params import ControllerParams
from shared.robot import PANDA, RobotModel
from shared.stats import LatencyStats
from shared.sync import StateJoin
from shared.topics import Topics

# An offset estimate that moves by more than this is reported again (a sender restarted).
OFFSET_REPORT_S = 0.05


class ControllerOutputs:
    """Publishes a stack's ticks (status, diagnostics, preview); builds only what someone
    subscribes to."""

    def __init__(self, session, topics: Topics, diagnostics_every: int = 10,
                 preview_every: int = 10) -> None:
        self.diagnostics_every = max(int(diagnostics_every), 1)
        self.preview_every = max(int(preview_every), 1)
        self.pub_status = Outlet(session, topics, "control_status")
        self.pub_diag = Outlet(session, topics, "diagnostics")
        self.pub_preview = Outlet(session, topics, "grasp_preview")

    def publish(self, state, tick: StackTick, compute_us: float) -> None:
        out = tick.out
        if self.pub_status.wanted:
            self.pub_status.put(m.ControlStatus(
                stamp=state.stamp, seq=state.seq, pair_distances=out.pair_distances,
                gripper_points=out.gripper_points, target_points=out.target_points,
                tracking=tick.tracking, has_target=tick.has_target, alpha=tick.alpha,
                joint_limit_torque=out.joint_limit_max, tau_ext=state.tau_ext,
                clipped=tick.clipped,
                compute_us=compute_us))
        if state.seq % self.diagnostics_every == 0 and self.pub_diag.wanted:
            self.pub_diag.put(table.diagnostics(
                out.layout, out.values, stamp=state.stamp, seq=state.seq, tau=tick.tau,
                alpha=tick.alpha, compute_us=compute_us, tracking=tick.tracking,
                clipped=tick.clipped))
        if tick.has_target and state.seq % self.preview_every == 0 and self.pub_preview.wanted:
            self.pub_preview.put(m.GraspPreview(
                stamp=state.stamp, grasp_pose=matrix_to_pose(out.grasp),
                heading_pose=matrix_to_pose(out.heading_pose(tick.offset, tick.shift,
                                                              tick.shift_x)),
                alpha=tick.alpha, tracking=tick.tracking))


class HostedController(Node):
    """The controller stack inside a robot process's loop (see module docstring).

    `torque(state)` returns the limited torque (Nm) for a JointState-like state, gravity
    included when the robot lacks it; without a target the stack only damps the joints.
    Its counters, events and health are the controller's own (`health/controller`,
    `events/controller`), published from the robot's process."""

    NAME = "controller"

    def __init__(self, session, topics: Topics, params: ControllerParams,
                 logger: logging.Logger | None = None, diagnostics_every: int = 10,
                 preview_every: int = 10, robot: RobotModel = PANDA) -> None:
        super().__init__(session, topics, logger)
        self.stack = ControlStack(params, count=self.counters.add, event=self.events.emit,
                                  robot=robot)
        self.outputs = ControllerOutputs(session, topics, diagnostics_every, preview_every)
        self.inbox_target = self.inbox("hand_target")
        self.inbox_alpha = self.inbox("alpha")
        # The newest of each, taken in after each tick; the targets re-stamped from the
        # bridge's clock into this one (shared.sync, as the standalone controller does).
        self.join = StateJoin(("hand_target", "alpha"), "realtime", self.counters.add,
                              self.log, remote=("hand_target",))
        self._reported_offset: float | None = None
        self.target: m.HandTarget | None = None  # the join's newest, read once per frame
        self.alpha: m.Alpha | None = None
        self.compute_us = LatencyStats()
        self.publish_us = LatencyStats()
        self.last_tick: StackTick | None = None
        self.last_stamp = 0.0
        self._pending: tuple | None = None  # (state, tick, compute us) not yet published
        # Built and subscribed: alive now (its host's loop is the runtime's, not its own).
        self.announce()

    def _take_inputs(self) -> None:
        targets = self.inbox_target.drain()
        self.join.take("hand_target", targets)
        if targets:
            self._report_offset(clock.now())
        self.join.take("alpha", self.inbox_alpha.drain())
        # Read here, after the torque went out, not under the join's lock in every tick.
        self.target, self.alpha = self.join.input("hand_target"), self.join.input("alpha")

    def _report_offset(self, now: float) -> None:
        """An event when the hand targets' clock offset is first known, and when it moves
        (the bridge restarted): on a robot PC without NTP it is the first thing to see."""
        offset = self.join.input_clock.offset
        if offset is None or (self._reported_offset is not None
                              and abs(offset - self._reported_offset) < OFFSET_REPORT_S):
            return
        self._reported_offset = offset
        self.events.emit(now, "clock_offset", "info",
                         f"the hand targets' clock reads {-offset:+.3f} s against this one "
                         "(less their fastest crossing); their stamps are mapped into it")

    def torque(self, state: RobotState) -> np.ndarray:
        """The torque for this tick, from the inputs taken in after the last one (called
        by the robot loop)."""
        t0 = time.perf_counter()
        tick = self.stack.tick(state, self.target, self.alpha)
        t1 = time.perf_counter()
        self.last_tick, self.last_stamp = tick, state.stamp
        self.compute_us.add((t1 - t0) * 1e6)
        self._pending = (state, tick, (t1 - t0) * 1e6)
        return tick.tau

    def publish(self) -> None:
        """Publish the last tick's outputs, then take in the newest hand target and alpha
        and prepare a new hand frame for the next tick; the robot loop calls it after it
        has sent the torque to the motors, so that none of this delays a torque."""
        if self._pending is None:
            return
        t0 = time.perf_counter()
        state = self._pending[0]
        self.outputs.publish(*self._pending)
        self.health.maybe_publish(state.stamp)
        self._pending = None
        self._take_inputs()
        self.stack.prepare_target(self.target, state.q, self.alpha)
        self.publish_us.add((time.perf_counter() - t0) * 1e6)

    def reset(self) -> None:
        self.stack.reset()

    def stats(self) -> dict:
        return {**self.compute_us.summary("compute_us"),
                **self.publish_us.summary("publish_us"),
                "counters": self.counters.snapshot(),
                # the robot's clock (this one) minus the hand targets', plus their crossing
                "target_clock_offset_s": self.join.input_clock.offset}

    def close(self) -> None:
        self.health.publish(self.last_stamp)
        super().close()

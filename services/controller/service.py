"""The controller service: joint state + hand target + alpha in, torques out, each tick.

One event loop on one thread: poll the inboxes (each message validated there), compute,
send. Every torque leaves through `TorqueLimiter`. Per tick it publishes the torque
command, the grasp-pose preview and the diagnostics (the last two only when someone
subscribes).
"""

from __future__ import annotations

import argparse
import collections
import logging
import threading
import time
from array import array

import numpy as np

from services.controller.core import (
    Target,
    TickInput,
    TorqueLimiter,
    VmcController,
    add_gravity,
)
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
    control_publisher,
    run_service,
    setup_logging,
)
from shared.geometry import matrix_to_pose
from shared.params import ControllerParams, add_profile_arguments, profile_from_args
from shared.sync import StampedInput
from shared.topics import Topics

SERVICE = "controller"
SYNC_CHOICES = ("hand_target", "alpha")
# Realtime hybrid wait: states come every 1 ms; spin from 0.7 ms after the last one until
# 3 ms (a late state), sleep otherwise.
SPIN_BEFORE_S, SPIN_UNTIL_S = 0.0007, 0.003


class ControllerService:
    """Wires VmcController to the topics. `timing` is "lockstep" or "realtime".

    One loop on one thread, as a dora node: poll the inboxes, compute a tick when its
    inputs are complete, send. In realtime only the newest joint state is kept and
    answered at once with the newest inputs. In lockstep every state is answered in order,
    each once every input named in `sync` has answered the previous state (shared.sync),
    which makes the run deterministic.
    """

    def __init__(self, session, topics: Topics, params: ControllerParams, timing: str,
                 sync: tuple[str, ...] = (), lockstep_timeout_s: float = 2.0,
                 wait: str = "auto", logger: logging.Logger | None = None) -> None:
        self.log = logger or logging.getLogger(SERVICE)
        self.params, self.timing = params, timing
        self.sync = sync if timing == "lockstep" else ()
        self.lockstep_timeout_s = lockstep_timeout_s
        self.idle = Idle.for_timing(timing, wait)
        self.core = VmcController(params)
        self.limiter = TorqueLimiter()
        self.counters = Counters()
        self.inputs = {"hand_target": StampedInput("hand_target"),
                       "alpha": StampedInput("alpha")}
        self.compute_us = array("d")
        self.send_us = array("d")
        self.armed = False
        self._pending: collections.deque[tuple[float, m.JointState]] = collections.deque()
        self._last: tuple[int, float, bytes] | None = None  # (seq, stamp, command bytes)
        self._prev_stamp: float | None = None
        self._warned_gravity = False
        self._last_state_at = 0.0
        self._target_msg: m.HandTarget | None = None
        self._target: Target | None = None
        self._held: Target | None = None  # the last tracked target

        self.pub_tau = control_publisher(session, topics.torque_command)
        self.pub_diag = Outlet(session, topics.diagnostics)
        self.pub_preview = Outlet(session, topics.grasp_preview)
        self.events = Events(session, topics, SERVICE, self.log)
        self.inbox_state = Inbox(session, topics.joint_state, m.JointState, self.counters,
                                 self.log)
        self.inbox_inputs = {
            "hand_target": Inbox(session, topics.hand_target, m.HandTarget, self.counters,
                                 self.log),
            "alpha": Inbox(session, topics.alpha, m.Alpha, self.counters, self.log),
        }
        self.health = Health(session, topics, SERVICE, self.counters)

    # --- the loop ----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if not self.poll_once():
                self.idle(hot=self._state_due())
            self.health.maybe_publish(self._prev_stamp or 0.0)
        self.health.publish(self._prev_stamp or 0.0)

    def poll_once(self) -> bool:
        """Take in what arrived and compute at most one tick; True if a tick was done."""
        for name, inbox in self.inbox_inputs.items():
            for msg in inbox.drain():
                self.inputs[name].push(msg.stamp, msg)
        if self.timing == "realtime":
            # Only the newest state is worth answering: the robot has moved on.
            states = self.inbox_state.drain()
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

    def handle(self, state: m.JointState) -> None:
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
        inp = self._tick_input(state)
        out = self.core.step(inp)
        if self.limiter.previous is None:
            self.limiter.reset(out.gravity if inp.add_gravity else np.zeros(7))
        tau, clipped = self.limiter.limit(out.tau_request)
        t1 = time.perf_counter()
        payload = m.TorqueCommand(stamp=state.stamp, seq=state.seq, tau=tau).encode()
        self.pub_tau.put(payload)
        # compute: state in hand to torque out of the limiter; send: encode and hand over.
        compute_us = (t1 - t0) * 1e6
        self.compute_us.append(compute_us)
        self.send_us.append((time.perf_counter() - t1) * 1e6)
        self._last = (state.seq, state.stamp, payload)
        self._prev_stamp = state.stamp
        if clipped:
            self.counters.add("torque_clipped")
        self._publish_outputs(state, inp, out, tau, clipped, compute_us)

    def _reset(self) -> None:
        self.core.reset_grasp()
        self.limiter = TorqueLimiter()
        self._last = None
        self._prev_stamp = None
        self.armed = False
        self._held = None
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

    def _tick_input(self, state: m.JointState) -> TickInput:
        add_gravity = self._gravity(state)
        alpha_msg = self._input_for("alpha")
        alpha = self.params.alpha if alpha_msg is None else alpha_msg.alpha
        shift = 0.0 if alpha_msg is None else alpha_msg.shift
        msg = self._input_for("hand_target")
        target, tracking = self._held, False
        if msg is not None:
            fresh = state.stamp - msg.stamp <= self.params.target_timeout_s
            tracking = msg.tracking and fresh
            if msg.tracking:
                target = self._held = self._target_of(msg)
            # Untracked: hold the last tracked target (none yet: no target at all).
            if not fresh:
                self.counters.add("stale_target_ticks")
            if not self.armed and target is not None:
                target = self._arm(state, target, alpha, shift)
        return TickInput(q=state.q, dq=state.dq, width=state.gripper_width, target=target,
                         tracking=tracking, alpha=alpha, add_gravity=add_gravity, shift=shift)

    def _target_of(self, msg: m.HandTarget) -> Target:
        # One Target per message (targets come at ~90 Hz): the core reuses its target-side
        # computations for as long as the same Target object comes back.
        if msg is not self._target_msg:
            self._target_msg = msg
            self._target = Target.from_wire(msg.grasp_pose, msg.twist, msg.palm_pose)
        return self._target

    def _arm(self, state: m.JointState, target: Target, alpha: float,
             shift: float) -> Target | None:
        """Refuse a first target whose stored virtual energy is above the bound."""
        energy = self.core.virtual_energy(state.q, state.gripper_width, target, alpha, shift)
        if energy <= self.params.max_initial_energy:
            self.armed = True
            self.events.emit(state.stamp, "armed", "info", f"initial virtual energy {energy:.2f} J")
            return target
        self.counters.add("refused_target_energy")
        if self.counters.get("refused_target_energy") % 1000 == 1:
            self.events.emit(state.stamp, "target_refused", "warning",
                        f"virtual energy {energy:.1f} J exceeds max_initial_energy "
                        f"{self.params.max_initial_energy:.1f} J: move the target closer")
        return None

    def _gravity(self, state: m.JointState) -> bool:
        add, conflict = add_gravity(self.params.gravity, state.robot_adds_gravity)
        if conflict:
            self.counters.add("gravity_conflict")
            if not self._warned_gravity:
                self._warned_gravity = True
                self.events.emit(state.stamp, "gravity_conflict", "error",
                            "gravity = 'on' but the robot compensates gravity itself: "
                            "not adding it a second time")
        return add

    def _publish_outputs(self, state, inp, out, tau, clipped, compute_us) -> None:
        if not (self.pub_diag.wanted or self.pub_preview.wanted):
            return  # nobody listens: do not build what nobody reads
        summary = self.core.summarize(inp, out)
        diag = m.ControllerDiagnostics(
            stamp=state.stamp, seq=state.seq, pair_distances=summary.pair_distances,
            spring_main=out.spring_main, spring_snap=out.spring_snap, damper=out.damper,
            repulsor_forces=out.repulsor_forces, repulsor_centres=out.repulsor_centres,
            gripper_points=out.gripper_points, target_points=out.target_points,
            joint_damping=out.joint_damping, joint_limit=out.joint_limit,
            gravity=out.gravity, tau_request=out.tau_request, tau=tau,
            energy=summary.energy, alpha=inp.alpha, compute_us=compute_us,
            tracking=inp.tracking, clipped=clipped,
        )
        if self.pub_diag.wanted:
            self.pub_diag.put(diag.encode())
        if summary.grasp_pose is not None and self.pub_preview.wanted:
            preview = m.GraspPreview(
                stamp=state.stamp, grasp_pose=matrix_to_pose(summary.grasp_pose),
                heading_pose=matrix_to_pose(summary.heading_pose), alpha=inp.alpha,
                tracking=inp.tracking,
            )
            self.pub_preview.put(preview.encode())

    def stats(self) -> dict:
        out: dict = {"ticks": len(self.compute_us), "counters": self.counters.snapshot()}
        for name, samples in (("compute_us", self.compute_us), ("send_us", self.send_us)):
            a = np.frombuffer(samples, dtype=float) if len(samples) else np.zeros(1)
            out.update({f"{name}_p50": float(np.percentile(a, 50)),
                        f"{name}_p99": float(np.percentile(a, 99)),
                        f"{name}_max": float(a.max())})
        return out

    def close(self) -> None:
        for inbox in (self.inbox_state, *self.inbox_inputs.values()):
            inbox.close()
        self.health.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover controller", description=__doc__)
    add_bus_arguments(p)
    add_profile_arguments(p)
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--sync", default="", help=f"lockstep inputs to await: {SYNC_CHOICES}")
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
                                          args.timing, sync, wait=args.wait, logger=log),
        log, args.stats_json, f"profile {profile.name}, {args.timing}")


if __name__ == "__main__":
    raise SystemExit(main())

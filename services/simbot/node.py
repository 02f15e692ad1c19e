"""simbot's loop: one thread polls the commands, steps the physics and publishes the state,
in lockstep or in realtime (following another robot's arm, or hosting the controller):
each timing as services/simbot/service.py's docstring (the text `--help` prints) says."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

import numpy as np

from services.simbot.core import SimRobot, Watchdog
from services.simbot.person import SimulatedPerson
from services.simbot.person_link import PersonLink
from shared import clock
from shared import messages as m
from shared.bus import Idle, Periodic, enter_realtime, wait_for_services
from shared.geometry import matrix_to_pose
from shared.node import Node
from shared.pairing import Sealer
from shared.params import SimbotParams
from shared.stats import LatencyStats
from shared.topics import Topics

SERVICE = "simbot"
LATE_S = 0.001  # a command later than one tick is late
# Realtime hybrid wait: spin for the answer up to 0.6 ms after a state, and in the last
# 0.1 ms before the next tick; sleep otherwise.
ANSWER_WINDOW_S, TICK_WARMUP_S = 0.0006, 0.0001
RT_SLEEP_S = 0.00005  # the loop's sleep between looks under SCHED_FIFO
# Following another simulator's arm, a pad within this distance of the object touches it:
# that simulator's fingers stopped on the object by its own contact model.
FOLLOW_CONTACT_MARGIN_M = 0.002
STALL_S = 0.005  # a realtime tick this long after the last one is a stall of the loop
HANDOVER_PAUSE_S = 1.5  # between a verdict and the next handover (--handovers)


def headset_sender(destination: tuple[str, int] | None,
                   make=lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM),
                   tries: int = 8) -> socket.socket:
    """The simulated headset's sending socket, bound now to an ephemeral port that is not
    the bridge's: left to bind on its first send, it could take the bridge's port when
    the bridge is not up yet (a test's free port is an ephemeral one too), and the bridge
    could then not start."""
    for _ in range(tries):
        sock = make()
        sock.bind(("", 0))
        if destination is None or sock.getsockname()[1] != destination[1]:
            return sock
        sock.close()
    raise OSError(f"no sending port other than the headset port {destination[1]}")


class SimbotService(PersonLink, Node):
    """One loop on one thread: poll commands, step the physics, publish the state."""

    NAME = SERVICE

    def __init__(self, session, topics: Topics, params: SimbotParams, timing: str,
                 wait_for: tuple[str, ...] = (), wait: str = "auto",
                 logger: logging.Logger | None = None, robot: SimRobot | None = None,
                 person: SimulatedPerson | None = None,
                 headset_udp: tuple[str, int] | None = None, headset_key: bytes | None = None,
                 headset_sink: Callable[[bytes], None] | None = None, controller=None,
                 rt_priority: int = 0, stats_after_s: float = 0.0,
                 follow: bool = False, handovers: int = 1,
                 between_s: float = HANDOVER_PAUSE_S) -> None:
        Node.__init__(self, session, topics, logger, idle=Idle.for_timing(timing, wait))
        self.params, self.timing, self.wait_for = params, timing, wait_for
        self.person = person
        self.robot = person.robot if person is not None else (robot or SimRobot(params))
        self.headset_udp = headset_udp
        # A paired headset seals its frames with its key (shared/pairing.py).
        self._sealer = Sealer(headset_key) if headset_key is not None else None
        # In process (handover.episode) the headset's datagrams go to the bridge's queue.
        self.headset_sink = headset_sink
        self._udp = headset_sender(headset_udp) if person and headset_sink is None else None
        self._outcome_sent = False
        # Repeated handovers (a session, a soak): after each verdict and a pause, the arm
        # goes back to its start and the person offers the object again.
        self.handovers_left = handovers - 1
        self.between_s = between_s
        self._verdict_t: float | None = None
        self._module_pending: list[m.GripperModuleState] = []
        self._gripper_pending: list[m.GripperCommand] = []
        self.watchdog = Watchdog(params.watchdog_s)
        self.seq = 0
        self._command: m.TorqueCommand | None = None
        self._published_at: dict[int, float] = {}
        self.round_trip_us = LatencyStats()
        # Wall-clock period of the realtime loop (tick start to tick start), with the
        # ticks longer than 1.5 ms counted exactly.
        self.period_us = LatencyStats(thresholds=(1500.0,))
        self.controller = controller  # a hosted controller stack, or None
        self.rt_priority = rt_priority
        self.stats_after_s = stats_after_s  # realtime: the loop's period from then on
        if controller is not None and timing != "realtime":
            raise ValueError("a hosted controller runs in realtime only (lockstep uses "
                             "the standalone controller service)")
        self.last_state: m.JointState | None = None
        self.follow = follow
        if follow and (person is None or controller is not None or timing != "realtime"):
            raise ValueError("--follow needs a person (--human or --replay), realtime "
                             "timing and no hosted controller (the robot's own runs)")
        self.inbox_state = self.inbox("joint_state") if follow else None
        self._followed: m.JointState | None = None
        if follow:
            person.follows_fingers = True  # after the release, where the fingers hold it
            self.robot.sense_finger_contacts_within(FOLLOW_CONTACT_MARGIN_M)
        self.late_ticks = 0
        # Called with the time after each physics step, before the person's judge: an
        # in-process cell's measurements (handover.episode's safety meter).
        self.after_physics: Callable[[float], None] | None = None
        self.answered = 0
        self._hold_reported = False

        self.pub_state = self.publisher("joint_state")
        self.pub_gripper = self.publisher("gripper_state")
        self.inbox_command = self.inbox("torque_command")
        self.inbox_gripper = self.inbox("gripper_command")
        self.inbox_module = self.inbox("gripper_module_state") if person else None
        self.pub_outcome = self.publisher("handover_outcome")
        self.headset_sent = 0
        self.pub_headset_sent = self.publisher("headset_sent") \
            if person is not None and headset_udp is not None and timing == "lockstep" \
            else None
        # Following, the other simulator moves its copy of the object with the hand.
        self.pub_person_hand = self.publisher("person_hand") if follow else None
        self.info = Periodic(session, topics, "robot_info")

    # --- inputs ------------------------------------------------------------------------

    def take_commands(self) -> m.TorqueCommand | None:
        """Newest torque command waiting (None if none), with round-trip bookkeeping."""
        newest = None
        now = time.perf_counter()
        for cmd in self.inbox_command.drain():
            sent = self._published_at.pop(cmd.seq, None)
            if sent is not None:
                rtt = now - sent
                self.round_trip_us.add(rtt * 1e6)
                self.answered += 1
                if rtt > LATE_S:
                    self.late_ticks += 1
            newest = cmd
        if newest is not None:
            self._command = newest
            # On the robot's own clock: the watchdog counts its ticks, as the Franka counts
            # missed packets, so a burst of catch-up ticks after the host descheduled this
            # process cannot run more than 20 of them on one command (and its stall alone
            # never trips it).
            self.watchdog.feed(self.robot.time)
        return newest

    def _apply_gripper_commands(self, upto: float | None = None) -> None:
        """Apply the hand commands received; with `upto`, only those stamped at or before
        it (lockstep: a command acts at the same tick in every run)."""
        self._gripper_pending += self.inbox_gripper.drain()
        if not self._gripper_pending:  # most ticks: no command
            return
        due = [c for c in self._gripper_pending if upto is None or c.stamp <= upto]
        self._gripper_pending = [c for c in self._gripper_pending
                                 if upto is not None and c.stamp > upto]
        for c in due:
            self.robot.gripper(c.action, c.width, c.speed, c.force, c.epsilon_inner,
                               c.epsilon_outer, c.seq)
            self.counters.add(f"gripper_{c.action}")

    # --- outputs -----------------------------------------------------------------------

    def _state(self, stamp: float) -> m.JointState:
        r = self.robot
        return m.JointState(stamp=stamp, seq=self.seq, q=r.q, dq=r.dq, tau=r.applied,
                            tau_ext=r.external,
                            gripper_width=min(max(r.width, 0.0), 0.08),
                            robot_adds_gravity=r.robot_adds_gravity, holding=r.holding)

    def _publish_state(self, stamp: float) -> None:
        # The gripper state goes first: a service that reads both sees, with the joint
        # state of a tick, the gripper state of that tick already (one link, in order).
        if self.seq % self.params.gripper_state_every == 0:
            g = self.robot.gripper_reading()
            self.pub_gripper.put(m.GripperState(
                stamp=stamp, width=g.width, speed=g.speed, grasped=g.grasped,
                action=g.action, command_seq=g.command_seq))
        if self.pub_headset_sent is not None:
            self.pub_headset_sent.put(m.HeadsetSent(stamp=stamp,
                                                    count=self.headset_sent))
        state = self.last_state = self._state(stamp)
        if self.controller is None:  # hosted, no command comes back over the bus
            self._published_at[self.seq] = time.perf_counter()
            if len(self._published_at) > 200:  # unanswered ticks: forget the oldest
                for seq in sorted(self._published_at)[:-100]:
                    del self._published_at[seq]
        self.pub_state.put(state)

    def _step(self, tau: np.ndarray | None, stamp: float, why: str = "",
              report: bool = True) -> None:
        if self.person is not None:
            self._person_before(self.robot.time)  # also applies the module's commands
        else:
            self._apply_gripper_commands()
        if tau is None:
            self.counters.add("held_ticks")
            if report and not self._hold_reported:
                self._hold_reported = True
                self.events.emit(stamp, "watchdog_hold", "warning", f"arm held still: {why}")
        elif self._hold_reported:
            self._hold_reported = False
            self.events.emit(stamp, "watchdog_release", "info", "fresh commands: arm released")
        if self.robot.step(tau):
            self.counters.add("torque_clipped")
            if self.counters.get("torque_clipped") % 1000 == 1:
                self.events.emit(stamp, "torque_clipped", "warning",
                                 "commanded torque beyond the Franka limits was clipped")
        if self.after_physics is not None:
            self.after_physics(self.robot.time)
        if self.person is not None:
            t = self.robot.time  # what the person publishes on the cell's clock
            self._person_after(t, t if self.timing == "lockstep" else clock.now())
        self.seq += 1

    # --- lockstep ------------------------------------------------------------------------

    def _await_command(self, seq: int, timeout_s: float, stop: threading.Event):
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            self.take_commands()
            if self._command is not None and self._command.seq == seq:
                return self._command
            if time.monotonic() > deadline:
                return None
            self.idle()
        return None

    def run_lockstep(self, stop: threading.Event) -> None:
        # Start-up: repeat the first state until a controller answers it.
        while not stop.is_set():
            self.start_lockstep()
            if self._await_command(0, 0.05, stop) is not None:
                break
            self.health.maybe_publish(self.robot.time)
        while not stop.is_set():
            # Once held, pace the clock near real time instead of stalling each tick.
            wait = self.params.timestep if self.robot.holding else \
                self.params.lockstep_timeout_s
            cmd = self._await_command(self.seq, wait, stop)
            if stop.is_set():
                break
            if cmd is None:
                self.lockstep_tick(None, f"no command for tick {self.seq} within {wait:.3f} s")
            else:
                self.lockstep_tick(cmd.tau)

    def start_lockstep(self) -> None:
        """Publish the state the first lockstep tick answers (again, until answered)."""
        self._publish_state(self.robot.time)

    def lockstep_tick(self, tau: np.ndarray | None, why: str = "") -> None:
        """One lockstep tick after the state it answers: the step with `tau` (None: the
        arm held, for `why`), then the next state. Over Zenoh run_lockstep waits for the
        command first; in one process (handover.episode) the cell's nodes have answered."""
        self._step(tau, self.robot.time, why)
        self._publish_state(self.robot.time)
        self.health.maybe_publish(self.robot.time)
        self._publish_info()

    # --- realtime ------------------------------------------------------------------------

    def _publish_info(self) -> None:
        if not self.follow:  # following, the robot it follows says what it is
            self.info.maybe_publish(lambda: m.RobotInfo(
                stamp=max(clock.now(), 0.0), model=self.robot.robot.name, driver=SERVICE,
                mode="running"))

    def _enter_realtime(self) -> None:
        """Run this loop's thread under SCHED_FIFO at rt_priority (shared.bus)."""
        if enter_realtime(self.rt_priority, self.log):
            # Under SCHED_FIFO a yield gives the core to no normal thread (Zenoh's, the
            # controller's): sleep instead, which a realtime thread wakes from promptly.
            self.idle = Idle("sleep", RT_SLEEP_S)

    def run_realtime(self, stop: threading.Event, duration_s: float | None = None) -> None:
        self._enter_realtime()
        # Commands over the network can be lost: hold each within the rate limit of the
        # last applied, as libfranka does, instead of a reflex for a jump nobody made.
        self.robot.rate_limit_commands = self.controller is None
        dt = self.params.timestep
        t_start = time.monotonic()
        t_next = t_start
        last_tick = None
        if self.controller is not None:
            self._publish_state(clock.now())  # the state the first hosted tick answers
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t_start >= duration_s:
                break
            if last_tick is not None and now - t_start >= self.stats_after_s:
                self.period_us.add((now - last_tick) * 1e6)
            if last_tick is not None and now - last_tick > STALL_S:
                self.counters.add("stalls")  # in the health report: a soak watches it
            last_tick = now
            if self.follow:
                self._follow_tick()
            elif self.controller is not None:
                self._hosted_tick()
            else:
                self._commanded_tick()
            self.health.maybe_publish(clock.now())
            self._publish_info()
            t_next += dt
            if time.monotonic() - t_next > 5 * dt:
                self.counters.add("overruns")
                t_next = time.monotonic()
            self._wait_until(t_next)

    def _commanded_tick(self) -> None:
        """Step with the newest command (the brakes if it is stale), publish the state."""
        robot_time = self.robot.time  # the watchdog's clock: the robot's ticks
        if self.watchdog.stale(robot_time):
            # Before the first command the arm simply waits on its brakes; after it, a
            # stale command is a fault that the watchdog reports.
            age = "never" if self.watchdog.last_command is None else \
                f"{(robot_time - self.watchdog.last_command) * 1e3:.1f} ms ago"
            self._step(None, clock.now(), f"last command {age}",
                       report=self.watchdog.tripped(robot_time))
        else:
            held = self.robot.rate_limited
            self._step(self._command.tau, clock.now())
            if self.robot.rate_limited != held:
                self.counters.add("torque_rate_limited")
        self._publish_state(clock.now())

    def _follow_tick(self) -> None:
        """The other robot's newest joint state sets the arm; the person acts around it.
        The clock starts with that robot's first state."""
        for state in self.inbox_state.drain():
            self._followed = state
        if self._followed is None:
            return
        s, t = self._followed, self.robot.time
        self._person_before(t)
        p = self.person
        self.pub_person_hand.put(m.PersonHand(
            stamp=t, palm_pose=matrix_to_pose(p.palm), held=not p.judge.released))
        self.robot.follow(s.q, s.dq, s.gripper_width)
        self._person_after(self.robot.time, t)
        self.seq += 1

    def _hosted_tick(self) -> None:
        """The hosted stack's torque for the newest state, the step, the new state; then
        the stack's own messages, off the torque's path."""
        tau = self.controller.torque(self.last_state)
        self.watchdog.feed(self.robot.time)
        self._step(tau, clock.now())
        self._publish_state(clock.now())
        self.controller.publish()

    def _wait_until(self, t_next: float) -> None:
        """Until the next tick: take commands as they come; spin while an answer is due
        and just before the tick, sleep otherwise."""
        published, answered = time.monotonic(), self.controller is not None
        while (now := time.monotonic()) < t_next:
            if not answered and self.take_commands() is not None \
                    and self._command.seq == self.seq:
                answered = True
            self.idle(hot=(not answered and now - published < ANSWER_WINDOW_S)
                      or t_next - now < TICK_WARMUP_S)
        if self.controller is None:
            self.take_commands()

    def run(self, stop: threading.Event) -> None:
        # In either timing the clock, and with it the person, the headset and the judge,
        # starts once the named services are there: a realtime session's recording then
        # holds its first hand frames (the recorder wanted none before it came up).
        if self.wait_for and not wait_for_services(self.session, self.topics, self.wait_for,
                                                   stop, self.log):
            return
        if self.timing == "lockstep":
            self.run_lockstep(stop)
        else:
            self.run_realtime(stop)
        self.health.publish(self.robot.time if self.timing == "lockstep" else clock.now())

    def stats(self) -> dict:
        published = self.seq
        out = {"ticks": published, "hosted": self.controller is not None,
               "counters": self.counters.snapshot(), **self.period_us.summary("period_us"),
               "period_over_1500us": self.period_us.count_above(1500.0)}
        if self.controller is not None:
            return {**out, "controller": self.controller.stats()}
        missing = max(published - self.answered, 0)
        late = self.late_ticks + missing
        return {**out, "answered": self.answered,
                **self.round_trip_us.summary("round_trip_us"),
                "late_ticks": late, "late_share": late / published if published else 0.0}

    def close(self) -> None:
        if self.controller is not None:
            self.controller.close()
        super().close()

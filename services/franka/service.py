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
import logging
import threading
import time

import numpy as np

from services.franka.core import (
    DriverParams,
    TorqueAge,
    TorqueRamp,
    classify_error,
    hold_torque,
    start_refusal,
)
from shared import clock
from shared import messages as m
from shared.bus import (
    Counters,
    Events,
    Health,
    Inbox,
    Periodic,
    add_bus_arguments,
    bus_from_args,
    enter_realtime,
    publisher,
    run_service,
    setup_logging,
)
from shared.robot import PANDA, RobotModel, add_robot_argument, robot_model
from shared.stats import LatencyStats
from shared.topics import Topics
from shared.torque import TorqueLimiter

SERVICE = "franka"
POLL_S = 0.0001  # between looks at the robot's state while torque control runs
ERROR_POLL_EVERY = 10  # ticks between looks for a reflex or error
REFUSAL_REPEAT_S = 5.0  # the same refusal is reported again after this long
DIAGNOSTICS_FRESH_S = 0.2  # a standalone controller's energy older than this is unknown
# Coulomb friction (Nm per joint) to feed forward. A real Franka's torque commands are
# "without gravity and friction" (libfranka's Torques): the robot compensates both.
# franky-sim's FR3 (mujoco_menagerie's fr3.xml) has joint frictionloss that it does not.
FRICTION_PRESETS = {"none": (0.0,) * 7,
                    "franky-sim": (1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248)}


class FrankaDriver:
    """The driver's loop (see module docstring). `arm` is a services.franka.robot.FrankyArm
    (or anything with its methods), `hand` a FrankyHand or None; `controller` a hosted
    controller stack (services.controller.host.HostedController, built by the composition
    root) or None for a standalone controller's commands."""

    def __init__(self, session, topics: Topics, arm, hand, params: DriverParams,
                 robot: RobotModel = PANDA, controller=None,
                 logger: logging.Logger | None = None, auto_enable: bool = True,
                 rt_priority: int = 0) -> None:
        self.log = logger or logging.getLogger(SERVICE)
        self.arm, self.hand, self.params, self.robot = arm, hand, params, robot
        self.controller = controller
        self.rt_priority = rt_priority
        self.counters = Counters()
        self.events = Events(session, topics, SERVICE, self.log)
        self.health = Health(session, topics, SERVICE, self.counters)
        self.info = Periodic(session, topics, "robot_info")
        # The one exit toward franky, the controller stack's own: the arm's torque
        # limits, 1 Nm per tick, a non-finite request keeps the last torque.
        self.limiter = TorqueLimiter(robot.limits)
        self.ramp = TorqueRamp(params.ramp_s)
        self.age = TorqueAge()
        self.period_us = LatencyStats(thresholds=(1500.0,))
        self.pub_state = publisher(session, topics, "joint_state")
        self.pub_gripper = session.declare_publisher(topics.gripper_state)
        self.inbox_command = Inbox(session, topics, "torque_command",
                                   self.counters, self.log)
        self.inbox_gripper = Inbox(session, topics, "gripper_command",
                                   self.counters, self.log)
        self.inbox_request = Inbox(session, topics, "robot_request",
                                   self.counters, self.log)
        self.inbox_diag = None if controller is not None else \
            Inbox(session, topics, "diagnostics", self.counters,
                  self.log)
        # mode: "waiting" (safe start pending), "running", "fault" (until recovered),
        # "stopped" (a person asked).
        self.mode = "waiting" if auto_enable else "stopped"
        self.seq = 0
        self.last_state: m.JointState | None = None
        self._command: m.TorqueCommand | None = None
        self._command_at = 0.0
        self._seq_tick: dict[int, int] = {}  # JointState seq -> robot tick, standalone
        self._energy: tuple[float, float] | None = None  # (received at, J)
        self._applied_source: int | None = None  # robot tick the torque in force is from
        self._held = False
        self._refusal: tuple[str, float] | None = None
        self.fault: str | None = None
        self.max_sent_ratio = 0.0
        self.max_sent_step = 0.0  # Nm per tick, between torques sent in a row
        self._last_sent: np.ndarray | None = None
        self._set_tick: int | None = None  # robot tick of the last torque sent
        self.watchdog_trips = 0
        self._t0_wall: float | None = None
        self._t0_tick: int | None = None

    # --- inputs ------------------------------------------------------------------------

    def _take_inputs(self) -> None:
        for cmd in self.inbox_command.drain():
            self._command, self._command_at = cmd, time.monotonic()
        for c in self.inbox_gripper.drain():
            self.counters.add(f"gripper_{c.action}")
            if self.hand is not None:
                self.hand.command(c.action, c.width, c.speed, c.force, c.epsilon_inner,
                                  c.epsilon_outer, c.seq)
        if self.inbox_diag is not None:
            for d in self.inbox_diag.drain():
                self._energy = (time.monotonic(), float(d.energy))
        for r in self.inbox_request.drain():
            self._request(r)

    def _request(self, r: m.RobotRequest) -> None:
        stamp = clock.now()
        self.events.emit(stamp, f"request_{r.action}", "info", f"asked by {r.requested_by}")
        if r.action == "stop":
            self.arm.stop()
            self.mode = "stopped"
            self.events.emit(stamp, "torque_disabled", "info", "torque control ended")
            return
        if self.mode == "running":
            return
        if self.mode == "fault":
            try:
                ok, why = self.arm.recover(), "the robot refused to recover"
            except Exception as exc:  # franky's CommandException, NetworkException, ...
                ok, why = False, f"{type(exc).__name__}: {exc}"
            self.events.emit(stamp, "recovered" if ok else "recovery_failed",
                             "info" if ok else "error", f"after {self.fault}" if ok else why)
            if not ok:
                return
        self.fault, self.mode, self._refusal = None, "waiting", None

    # --- the torque ----------------------------------------------------------------------

    def _wanted(self, state: m.JointState) -> tuple[np.ndarray | None, int | None]:
        """(torque the controller wants for this tick, the robot tick it was computed
        from); None if there is none fresh."""
        if self.controller is not None:
            return self.controller.torque(state), self.arm.tick
        if self._command is None or \
                time.monotonic() - self._command_at > self.params.command_timeout_s:
            return None, None
        # Fresh on arrival is not enough: it must answer a recent state of this robot.
        source = self._seq_tick.get(self._command.seq)
        if source is None or (self.arm.tick - source) * 1e-3 > self.params.command_timeout_s:
            self.counters.add("stale_command_state")
            return None, None
        return self._command.tau, source

    def _energy_now(self) -> float | None:
        if self.controller is not None:
            tick = self.controller.last_tick
            return None if tick is None else float(tick.out.energy)
        if self._energy is None or time.monotonic() - self._energy[0] > DIAGNOSTICS_FRESH_S:
            return None
        return self._energy[1]

    def _try_enable(self, wanted: np.ndarray | None, stamp: float) -> None:
        if wanted is None:
            return
        why = start_refusal(self._energy_now(), wanted, self.params)
        if why is not None:
            self.counters.add("start_refused_ticks")
            last = self._refusal
            if last is None or last[0] != why.split(" by ")[0] \
                    or stamp - last[1] > REFUSAL_REPEAT_S:
                self._refusal = (why.split(" by ")[0], stamp)
                self.events.emit(stamp, "start_refused", "warning",
                                 f"torque control not enabled: {why}")
            return
        try:
            self.arm.enable()
        except Exception as exc:  # the robot refuses to start a motion (e.g. in a reflex)
            self.mode, self.fault = "fault", "enable_failed"
            self.events.emit(stamp, "enable_failed", "error",
                             f"{type(exc).__name__}: {exc} (`handover robot recover` tries "
                             "again)")
            return
        self.limiter.reset(np.zeros(7))
        self._last_sent = np.zeros(7)
        self.ramp.start(self.arm.tick * 1e-3)
        self.mode, self._held, self._refusal = "running", False, None
        self._applied_source, self._set_tick = None, None
        self.events.emit(stamp, "torque_enabled", "info",
                         f"ramping in over {self.params.ramp_s:.2f} s")

    def _drive(self, wanted: np.ndarray | None, source: int | None, stamp: float) -> None:
        """Send this tick's torque: the ramped command, or the hold when it is stale."""
        t = self.arm.tick * 1e-3
        if wanted is None:
            tau, source = hold_torque(self.arm.dq, self.params), self.arm.tick
            self.counters.add("held_ticks")
            if not self._held:
                self._held = True
                self.events.emit(stamp, "watchdog_hold", "warning",
                                 "no fresh torque command: the arm is held with damping")
        else:
            if self._held:
                self._held = False
                self.ramp.start(t)
                self.events.emit(stamp, "watchdog_release", "info",
                                 "fresh commands: ramping back in")
            tau = self.ramp.scale(t) * np.asarray(wanted, dtype=float)
        sent, changed = self.limiter.limit(tau)
        if self.limiter.refused:
            self.counters.add("torque_refused_nonfinite")
        elif changed:
            self.counters.add("torque_clipped")
        self.arm.set_torque(sent)
        self._set_tick = self.arm.tick
        self.max_sent_ratio = max(self.max_sent_ratio,
                                  float(np.max(np.abs(sent) / self.limiter.tau_max)))
        if self._last_sent is not None:
            self.max_sent_step = max(self.max_sent_step,
                                     float(np.max(np.abs(sent - self._last_sent))))
        self._last_sent = sent
        self._applied_source = source

    def _check_stall(self, stamp: float) -> None:
        """franky's signal watchdog, checked here too: when this loop stalls (a page-fault
        storm, a stopped process), franky's thread may see the next torque arrive before
        it sees the time jump. The robot ran on one torque for too long: stop, report."""
        stale_ms = self.arm.tick - self._set_tick
        if stale_ms * 1e-3 <= self.params.signal_timeout_s:
            return
        self.arm.halt()
        self.watchdog_trips += 1
        self._fault(stamp, "torque_watchdog", "driver_stall",
                    f"the torque was not updated for {stale_ms} ms of robot time (robot "
                    f"ticks {self._set_tick} to {self.arm.tick}): the driver's loop "
                    f"stalled past the {self.params.signal_timeout_s * 1e3:.0f} ms signal "
                    "timeout")

    def _fault(self, stamp: float, code: str, reason: str, message: str) -> None:
        self.counters.add(f"fault.{code}")
        self.mode, self.fault = "fault", code
        self._applied_source, self._last_sent, self._set_tick = None, None, None
        self.events.emit(stamp, code, "error",
                         f"{reason}: {message} (torque control ended; "
                         "`handover robot recover` restarts it)")

    def _check_errors(self, stamp: float) -> None:
        got = self.arm.poll()
        if got is None:
            return
        kind, message, names = got
        error = classify_error(kind, message, names)
        if error.code == "torque_watchdog":
            self.watchdog_trips += 1
        self._fault(stamp, error.code, ", ".join(error.names) or kind, error.reason)

    # --- the loop ------------------------------------------------------------------------

    def _state(self, stamp: float) -> m.JointState:
        width = self.hand.reading().width if self.hand is not None else 0.0
        return m.JointState(stamp=stamp, seq=self.seq, q=self.arm.q, dq=self.arm.dq,
                            tau=self.arm.applied, gripper_width=min(max(width, 0.0), 0.08),
                            robot_adds_gravity=True,
                            holding=self.mode != "running" or self._held)

    def tick(self, last_tick: int) -> None:
        """One robot tick: the arm's state has just been read (robot tick arm.tick)."""
        stamp = clock.now()
        self.age.cover(last_tick, self.arm.tick, self._applied_source)
        if self.mode == "running" and self._set_tick is not None:
            self._check_stall(stamp)
        self._take_inputs()
        state = self.last_state = self._state(stamp)
        if self.controller is None:
            self._seq_tick[self.seq] = self.arm.tick
            if len(self._seq_tick) > 200:
                for seq in sorted(self._seq_tick)[:-100]:
                    del self._seq_tick[seq]
        wanted, source = self._wanted(state) if self.mode in ("waiting", "running") \
            else (None, None)
        if self.mode == "waiting":
            self._try_enable(wanted, stamp)
        elif self.mode == "running":
            self._drive(wanted, source, stamp)
        self.pub_state.put(state.encode())
        if self.controller is not None:
            self.controller.publish()
        if self.seq % self.params.gripper_state_every == 0 and self.hand is not None:
            g = self.hand.reading()
            self.pub_gripper.put(m.GripperState(
                stamp=stamp, width=min(max(g.width, -0.001), 0.081), speed=g.speed,
                grasped=g.grasped, action=g.action, command_seq=g.command_seq).encode())
        if self.mode == "running" and self.seq % ERROR_POLL_EVERY == 0:
            self._check_errors(stamp)
        self.health.maybe_publish(stamp)
        self.info.maybe_publish(lambda: m.RobotInfo(stamp=stamp, model=self.robot.name,
                                                    driver=SERVICE, mode=self.mode))
        self.seq += 1

    def run(self, stop: threading.Event, duration_s: float | None = None) -> None:
        enter_realtime(self.rt_priority, self.log)
        t_start = time.monotonic()
        last_wall = None
        while not stop.is_set():
            if duration_s is not None and time.monotonic() - t_start > duration_s:
                break
            last = self.arm.tick
            try:
                fresh = self.arm.read()
            except Exception as exc:  # the connection itself: report, keep trying
                self._connection_lost(exc)
                continue
            if not fresh:
                time.sleep(POLL_S)
                continue
            now = time.monotonic()
            if self._t0_wall is None:
                self._t0_wall, self._t0_tick = now, self.arm.tick
            if last_wall is not None:
                self.period_us.add((now - last_wall) * 1e6)
            last_wall = now
            self.tick(last if last >= 0 else self.arm.tick)
        self.arm.stop()

    def _connection_lost(self, exc: Exception) -> None:
        self.counters.add("read_failures")
        if self.counters.get("read_failures") % 1000 == 1:
            self.events.emit(clock.now(), "communication_lost", "error",
                             f"{type(exc).__name__}: {exc}")
        time.sleep(0.01)

    def stats(self) -> dict:
        wall = time.monotonic() - self._t0_wall if self._t0_wall is not None else 0.0
        robot_s = (self.arm.tick - self._t0_tick) * 1e-3 if self._t0_tick is not None else 0.0
        out = {"ticks": self.seq, "mode": self.mode, "fault": self.fault,
               "counters": self.counters.snapshot(), **self.age.summary(),
               **self.period_us.summary("period_us"),
               "real_time_factor": robot_s / wall if wall > 0 else None,
               "watchdog_trips": self.watchdog_trips,
               "max_sent_torque_ratio": self.max_sent_ratio,
               "max_sent_torque_step_nm": self.max_sent_step,
               "hand_failures": self.hand.failures if self.hand is not None else 0}
        if self.controller is not None:
            out["controller"] = self.controller.stats()
        return out

    def close(self) -> None:
        for inbox in (self.inbox_command, self.inbox_gripper, self.inbox_request,
                      self.inbox_diag):
            if inbox is not None:
                inbox.close()
        if self.controller is not None:
            self.controller.close()
        if self.hand is not None:
            self.hand.close()
        self.health.publish(clock.now())
        self.health.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover franka", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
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
    return p


def run(args: argparse.Namespace, controller_factory=None) -> int:
    """The driver from parsed arguments; `controller_factory(session, topics, logger)`
    builds the hosted controller stack (handover.hosted), or None for standalone."""
    from services.franka.robot import FrankyArm, FrankyHand

    log = setup_logging(SERVICE, args.log_level)
    try:
        params = DriverParams(max_start_energy=args.max_start_energy,
                              max_start_torque=args.max_start_torque, ramp_s=args.ramp_s)
    except ValueError as exc:
        raise SystemExit(f"{SERVICE}: {exc}") from None
    robot = robot_model(args.robot)
    bus = bus_from_args(args)

    def build(session) -> FrankaDriver:
        try:
            arm = FrankyArm(args.fci_host, params.signal_timeout_s, realtime=args.realtime,
                            friction=FRICTION_PRESETS[args.friction])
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
        hosted = None if controller_factory is None else \
            controller_factory(session, bus.topics, log)
        return FrankaDriver(session, bus.topics, arm, hand, params, robot, hosted, log,
                            auto_enable=not args.no_auto_enable,
                            rt_priority=args.rt_priority)

    banner = f"{robot.title} at {args.fci_host}" + \
        (", hosting the controller" if controller_factory else "")
    return run_service(SERVICE, bus, build, log, args.stats_json, banner)


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())

"""The Franka driver's loop: one robot tick at a time, the robot's state out, its torque in,
through the safe start, the ramp, the one torque limiter and the watchdogs (each step:
services/franka/service.py's docstring, the text `--help` prints)."""

from __future__ import annotations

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
from shared import components as table
from shared import messages as m
from shared.bus import Periodic, enter_realtime
from shared.node import Node
from shared.robot import PANDA, RobotModel
from shared.stats import LatencyStats
from shared.topics import Topics
from shared.torque import TorqueLimiter

SERVICE = "franka"
POLL_S = 0.0001  # between looks at the robot's state while torque control runs
ERROR_POLL_EVERY = 10  # ticks between looks for a reflex or error
REFUSAL_REPEAT_S = 5.0  # the same refusal is reported again after this long
DIAGNOSTICS_FRESH_S = 0.2  # a standalone controller's energy older than this is unknown


class FrankaDriver(Node):
    """The driver's loop (each step: services/franka/service.py's docstring). `arm` is a
    services.franka.robot.FrankyArm (or anything with its methods), `hand` a FrankyHand
    or None; `controller` a hosted controller stack
    (services.controller.host.HostedController, built by the composition root) or None
    for a standalone controller's commands."""

    NAME = SERVICE

    def __init__(self, session, topics: Topics, arm, hand, params: DriverParams,
                 robot: RobotModel = PANDA, controller=None,
                 logger: logging.Logger | None = None, auto_enable: bool = True,
                 rt_priority: int = 0) -> None:
        super().__init__(session, topics, logger)
        self.arm, self.hand, self.params, self.robot = arm, hand, params, robot
        self.controller = controller
        self.rt_priority = rt_priority
        self.info = Periodic(session, topics, "robot_info")
        # The one exit toward franky, the controller stack's own: the arm's torque
        # limits, 1 Nm per tick, a non-finite request keeps the last torque.
        self.limiter = TorqueLimiter(robot.limits)
        self.ramp = TorqueRamp(params.ramp_s)
        self.age = TorqueAge()
        self.period_us = LatencyStats(thresholds=(1500.0,))
        self.pub_state = self.publisher("joint_state")
        self.pub_gripper = self.publisher("gripper_state")
        self.inbox_command = self.inbox("torque_command")
        self.inbox_gripper = self.inbox("gripper_command")
        self.inbox_request = self.inbox("robot_request")
        self.inbox_diag = None if controller is not None else self.inbox("diagnostics")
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
                self._take_energy(d)
        for r in self.inbox_request.drain():
            self._request(r)

    def _take_energy(self, d: m.ControllerDiagnostics) -> None:
        """The controller's stored virtual energy, for the start-up check."""
        try:
            energy = table.diagnostics_layout(d).view(d.values, "energy")
        except m.MessageError as exc:
            self.counters.error("rejected.diagnostics", str(exc))
            return
        self._energy = (time.monotonic(), energy)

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
                            tau=self.arm.applied, tau_ext=self.arm.external,
                            gripper_width=min(max(width, 0.0), 0.08),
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
        self.pub_state.put(state)
        if self.controller is not None:
            self.controller.publish()
        if self.seq % self.params.gripper_state_every == 0 and self.hand is not None:
            g = self.hand.reading()
            self.pub_gripper.put(m.GripperState(
                stamp=stamp, width=min(max(g.width, -0.001), 0.081), speed=g.speed,
                grasped=g.grasped, action=g.action, command_seq=g.command_seq))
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
        if self.controller is not None:
            self.controller.close()
        if self.hand is not None:
            self.hand.close()
        self.health.publish(clock.now())
        super().close()

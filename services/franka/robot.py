"""A Franka arm and hand over franky-control, behind shared.robot_interface.RobotInterface.

franky runs libfranka's 1 kHz loop in its own C++ thread; Python sets torques with its
SimpleTorqueMotion (the last torque is held between updates, ramped at `max_delta_tau`
per cycle, and a `signal_timeout` watchdog stops the robot when no torque comes). Torques
are added on top of the robot's own gravity compensation (robot_adds_gravity = true).
Errors raised in the control thread come back from poll_motion(); recover_from_errors()
clears them. The hand is a franky.Gripper whose calls block for a network round trip, so
a thread of its own runs the commands and reads its state at 100 Hz.

Only this module imports franky: the driver's decisions are in services.franka.core.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import numpy as np

from shared.robot import FRANKA_HAND
from shared.robot_interface import GripperReading

GRIPPER_PERIOD_S = 0.01


class FrankyArm:
    """The arm: connect, read the newest state, start and stop torque control, set
    torques, poll for errors, recover. `tick` is the robot's own clock in ms."""

    robot_adds_gravity = True

    def __init__(self, host: str, signal_timeout_s: float, realtime: bool = False,
                 friction: tuple[float, ...] = (0.0,) * 7) -> None:
        import franky

        self._franky = franky
        config = franky.RealtimeConfig.Enforce if realtime else franky.RealtimeConfig.Ignore
        self.robot = franky.Robot(host, realtime_config=config)
        self.signal_timeout_s = signal_timeout_s
        self.friction = tuple(float(f) for f in friction)
        self.motion = None
        self._seen_running = False
        self.q = np.zeros(7)
        self.dq = np.zeros(7)
        self.applied = np.zeros(7)
        self.external = np.zeros(7)
        self.tick = -1
        self.error_names: tuple[str, ...] = ()

    @property
    def enabled(self) -> bool:
        return self.motion is not None

    def read(self) -> bool:
        """Take the newest robot state; True if it is a new robot tick. Without a motion
        running this waits for the robot's next state (libfranka's readOnce)."""
        state = self.robot.state
        tick = int(state.time.to_msec())
        if tick == self.tick:
            return False
        self.tick = tick
        self.q = np.array(state.q, dtype=float)
        self.dq = np.array(state.dq, dtype=float)
        self.applied = np.array(state.tau_J_d, dtype=float) if self.motion is not None \
            else np.zeros(7)
        # (franky-sim reports its joints' whole torque here, gravity included: a gripper
        # module on it reads every stop as something pressing, as before this estimate)
        self.external = np.array(state.tau_ext_hat_filtered, dtype=float)
        return True

    def enable(self) -> None:
        """Start torque control at zero torque (the robot floats on its own gravity
        compensation) with franky's 1 Nm per cycle rate limit and signal watchdog."""
        franky = self._franky
        friction = None
        if any(self.friction):  # franky's smooth Coulomb feedforward, clamped per joint
            friction = franky.FrictionCompensationParams(
                coulomb=list(self.friction), max_torque=[max(f, 1e-6) for f in self.friction])
        motion = franky.SimpleTorqueMotion(initial_torque=np.zeros(7),
                                           signal_timeout=self.signal_timeout_s,
                                           max_delta_tau=1.0, friction=friction)
        self.robot.move(motion, asynchronous=True)
        self.motion, self._seen_running = motion, False

    def set_torque(self, tau: np.ndarray) -> None:
        self.motion.set_torque(tau)

    def poll(self) -> tuple[str, str, tuple[str, ...]] | None:
        """None while the motion runs (or none runs); (exception class, message, error
        names) once the robot stopped on an error, which ends torque control."""
        if self.motion is None:
            return None
        try:
            running = self.robot.poll_motion()
        except Exception as exc:  # franky re-raises the control thread's error here
            self.motion = None
            return type(exc).__name__, str(exc), self._error_names()
        if running:
            self._seen_running = True
        elif self._seen_running:  # a motion that has not started yet is not over
            self.motion = None
            return "MotionEnded", "the torque motion ended", self._error_names()
        return None

    def _error_names(self) -> tuple[str, ...]:
        state = self.robot.state
        text = f"{state.current_errors} {state.last_motion_errors}"
        return tuple(n.strip(" []'\"") for n in text.replace(",", " ").split()
                     if "_" in n)

    def halt(self) -> None:
        """End torque control at once, without waiting: franky ramps the last torque into
        joint damping (TorqueStopMotion). An error the motion already died of is taken."""
        self.motion = None
        try:
            self.robot.move(self._franky.TorqueStopMotion(), asynchronous=True)
        except Exception:  # the motion had already stopped on an error: it is reported
            pass

    def recover(self) -> bool:
        """Take any error a motion left behind, then franky's automatic recovery."""
        try:
            self.robot.join_motion(timeout=1.0)
        except Exception:  # already reported when it happened
            pass
        return bool(self.robot.recover_from_errors())

    def stop(self) -> None:
        """End torque control gracefully: franky ramps into damping and finishes."""
        if self.motion is None:
            return
        try:
            self.robot.move(self._franky.TorqueStopMotion(), asynchronous=True)
            self.robot.join_motion(timeout=3.0)
        except Exception as exc:  # stopping anyway: say why it was not graceful
            logging.getLogger("franka").warning("torque stop: %s: %s",
                                                type(exc).__name__, exc)
        self.motion = None


class FrankyHand(threading.Thread):
    """The Franka Hand on its own thread: commands go in through `command(...)` (the
    newest replaces one not yet started), the reading comes out through `reading()`."""

    def __init__(self, host: str, logger: logging.Logger) -> None:
        super().__init__(name="franka-hand", daemon=True)
        import franky

        self.gripper = franky.Gripper(host)
        self.log = logger
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._lock = threading.Lock()
        self._reading = GripperReading(float(self.gripper.width), 0.0, False, "idle", 0)
        self._future = None
        self._action, self._seq = "idle", 0
        self._halt = threading.Event()
        self.failures = 0

    def command(self, action: str, width: float, speed: float, force: float,
                epsilon_inner: float, epsilon_outer: float, seq: int) -> None:
        item = (action, width, speed, force, epsilon_inner, epsilon_outer, seq)
        try:
            self._queue.get_nowait()  # a command not started yet is superseded
        except queue.Empty:
            pass
        self._queue.put_nowait(item)

    def reading(self) -> GripperReading:
        with self._lock:
            return self._reading

    def _start(self, item) -> None:
        action, width, speed, force, eps_in, eps_out, seq = item
        g = self.gripper
        speed = min(speed, FRANKA_HAND.max_speed)
        if action == "move":
            self._future = g.move_async(width, speed)
        elif action == "grasp":
            self._future = g.grasp_async(width, speed, force, eps_in, eps_out)
        else:
            # Synchronous, so that it interrupts a move or grasp under way (franky's
            # asynchronous calls run one after the other); the interrupted call's result
            # is not waited for.
            g.stop()
            self._future = None
            action = "idle"
        self._action, self._seq = action, seq

    def run(self) -> None:
        last_width, last_t = self._reading.width, time.monotonic()
        grasped = False
        while not self._halt.wait(GRIPPER_PERIOD_S):
            try:
                try:
                    self._start(self._queue.get_nowait())
                    grasped = False
                except queue.Empty:
                    pass
                if self._future is not None and self._future.wait(0.0):
                    ok = bool(self._future.get())
                    grasped = ok and self._action == "grasp"
                    self._future, self._action = None, "idle"
                state = self.gripper.state
                now, width = time.monotonic(), float(state.width)
                speed = (width - last_width) / max(now - last_t, 1e-3)
                last_width, last_t = width, now
                with self._lock:  # grasped: the last grasp held, until the next command
                    self._reading = GripperReading(width, speed, grasped, self._action,
                                                   self._seq)
            except Exception as exc:  # a hand error must not end the arm's driver
                self.failures += 1
                self._future, self._action = None, "idle"
                if self.failures % 100 == 1:
                    self.log.warning("franka hand: %s: %s", type(exc).__name__, exc)

    def close(self) -> None:
        self._halt.set()
        self.join(timeout=1.0)

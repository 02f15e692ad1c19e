"""The bridge's headset clients' options and their calibration (the glue, not the math).

The page and Hand Tracking Streamer have no spatial anchor. Each client's anchor is the
stored calibration for (robot, client) in the calibration file (calibration_store.py); a
calibration is made by pinching at known points (calibration.py: the procedures and the
fit; pinch.py: the pinch detector), started from the page (or `--calibrate` for a client
with no screen), and stored when done. The page is told each step, each refusal and the
residual.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from services.headset_bridge.calibration import (
    CalibrationError,
    CalibrationSession,
    CalibrationStatus,
    TouchMarks,
    robot_assisted,
    tcp_target,
    touch_points,
)
from services.headset_bridge.calibration_store import (
    calibration_key,
    load_calibration,
    save_calibration,
)
from services.headset_bridge.pinch import PinchDetector
from services.headset_bridge.web import WebConfig
from services.headset_bridge.webxr import encode_to_page, webxr_point

PAGE_METHODS = {"touch": "touch_points", "robot": "robot_assisted"}
CLIENT_FRAMES = {"web": "webxr", "hts": "hts"}  # the store's client names
CHECK_TOLERANCE_M = 0.02  # a check pinch this far off the mark: the frame has moved


def default_calibration_file() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base) / "vmc-handover" / "calibration.json"


@dataclass(frozen=True)
class ClientOptions:
    """web: the page's server (None: no page). hts_udp / hts_tcp: Hand Tracking
    Streamer's ports (None: not listened on). hand: the hand that holds the object.
    robot: the arm's model (calibrations are per robot). calibration_file: the store."""

    web: WebConfig | None = None
    hts_udp: tuple[str, int] | None = None
    hts_tcp: tuple[str, int] | None = None
    hand: str = "right"
    robot: str = "panda"
    calibration_file: Path | None = None
    calibrate: str | None = None  # start this method at once (a client with no screen)
    pairing_file: Path | None = None  # the paired headsets and the page token
    pair: bool = False  # show a one-time pairing code even if a headset is paired
    hts_from: str | None = None  # the only address HTS datagrams are taken from


class HeadsetCalibration:
    """Per client: its anchor (from the store), and the calibration under way."""

    def __init__(self, options: ClientOptions, log: logging.Logger,
                 emit: Callable[[str, str, str], None] | None = None) -> None:
        self.options = options
        self.log = log
        self.emit = emit or (lambda code, severity, detail: None)
        self.path = options.calibration_file or default_calibration_file()
        self.anchors: dict[str, np.ndarray] = {}
        self.session: CalibrationSession | None = None
        self.session_client = ""
        self.pinch = PinchDetector()
        self.points: list[np.ndarray] = []  # accepted pinches, headset frame (robot axes)
        self.checking: str | None = None  # the client whose calibration is being checked
        self._joints: tuple[np.ndarray, float] | None = None
        self._kinematics = None  # built on the first robot-assisted pinch
        for kind in CLIENT_FRAMES:
            self._load(kind)
        if options.calibrate is not None:
            kind = "hts" if options.hts_udp or options.hts_tcp else "web"
            self.request(kind, "start", options.calibrate)

    def _key(self, kind: str) -> str:
        return calibration_key(self.options.robot, CLIENT_FRAMES[kind])

    def _load(self, kind: str) -> None:
        try:
            stored = load_calibration(self.path, self._key(kind))
        except CalibrationError as exc:
            self.log.error("%s", exc)
            return
        if stored is not None:
            self.anchors[kind] = stored.fit.anchor
            self.log.info("%s: calibrated %s by %s, residual rms %.1f mm", self._key(kind),
                          stored.created.isoformat(timespec="seconds"), stored.method,
                          stored.fit.rms_m * 1000)

    def anchor(self, kind: str) -> np.ndarray | None:
        """The robot base's pose in this client's headset frame (robot axes), if known."""
        return self.anchors.get(kind)

    @property
    def calibrating(self) -> bool:
        return self.session is not None

    def request(self, kind: str, action: str, method: str) -> bytes | None:
        """The person asks to start (again), undo the last point, cancel, or check the
        stored calibration (a frame from an earlier headset session may have moved)."""
        if action == "cancel":
            self.session = self.checking = None
            return self._page(kind, None, "calibration cancelled")
        if action == "check":
            if self.anchor(kind) is None:
                return self._page(kind, None, "Nothing to check: calibrate first")
            self.checking, self.session = kind, None
            self.pinch.reset()
            return self._page(kind, None, "Check: touch the table mark at the front of the "
                                          "base and pinch on it", done=False)
        if action == "undo" and self.session is not None:
            self.points = self.points[:-1]
            return self._page(kind, self.session.undo())
        name = PAGE_METHODS.get(method, method)
        self.session = CalibrationSession(touch_points() if name == "touch_points"
                                          else robot_assisted())
        self.session_client = kind
        self.points = []
        self.pinch.reset()
        self.emit("calibration_started", "info", f"{self._key(kind)}: {name}")
        self.log.info("calibration of %s: %s", self._key(kind), self.session.status().instruction)
        return self._page(kind, self.session.status())

    def on_fingertips(self, kind: str, now: float, thumb, index) -> bytes | None:
        """A frame of the holding hand's fingertips (headset frame, robot axes)."""
        if self.checking == kind:
            event = self.pinch.update(now, thumb, index)
            return None if event is None else self._check(kind, event.index_tip)
        if self.session is None or kind != self.session_client:
            return None
        event = self.pinch.update(now, thumb, index)
        if event is None:
            return None
        measured = None
        if self.session.current_step.measured:
            measured = self.measured_tcp()
            if measured is None:
                return self._page(kind, self.session.status(
                    False, "no joint state from the robot: is the arm on?"))
        status = self.session.on_pinch(event.index_tip, measured)
        if not status.accepted:
            self.log.warning("calibration pinch refused: %s", status.reason)
            return self._page(kind, status)
        self.points.append(event.index_tip)
        if status.done:
            self._finish(kind, status)
        else:
            self.log.info("calibration point %d/%d taken; next: %s", status.step_index,
                          status.steps_total, status.instruction)
        return self._page(kind, status)

    def _check(self, kind: str, tip: np.ndarray) -> bytes | None:
        """How far the stored anchor puts the base-front mark from where it was pinched."""
        self.checking = None
        anchor = self.anchor(kind)
        in_robot = np.linalg.inv(anchor) @ np.append(tip, 1.0)
        error = float(np.linalg.norm(in_robot[:3] - np.asarray(TouchMarks().base_front)))
        off = error > CHECK_TOLERANCE_M
        text = (f"Calibration check: the mark is {error * 1000:.0f} mm from where the "
                f"calibration puts it" + (": recalibrate" if off else ": good"))
        self.emit("calibration_checked", "warning" if off else "info",
                  f"{self._key(kind)}: {text}")
        self.log.info("%s", text)
        return self._page(kind, None, text, check_mm=round(error * 1000, 1))

    # --- the robot-assisted procedure ----------------------------------------------------

    def robot_pose(self) -> np.ndarray | None:
        """The TCP pose (4x4, base frame) the arm is to hold now, during a robot-assisted
        calibration; None otherwise."""
        step = self.session.current_step if self.session is not None else None
        return tcp_target(step) if step is not None and step.measured else None

    def on_joint_state(self, q: np.ndarray, width: float) -> None:
        self._joints = (np.array(q, dtype=float), float(width))

    def measured_tcp(self) -> np.ndarray | None:
        """Where the TCP is, by forward kinematics of the last joint state."""
        if self._joints is None:
            return None
        if self._kinematics is None:
            from shared.kinematics import FrankaKinematics
            from shared.robot import robot_model
            self._kinematics = FrankaKinematics(robot_model(self.options.robot))
        q, width = self._joints
        return self._kinematics.tcp_pose(q, width)[:3, 3]

    def _finish(self, kind: str, status: CalibrationStatus) -> None:
        fit = status.fit
        self.anchors[kind] = fit.anchor
        method = self.session.procedure.method
        self.session = None
        try:
            save_calibration(self.path, self._key(kind), fit, method,
                             datetime.now(timezone.utc))
        except (OSError, CalibrationError) as exc:
            self.log.error("could not store the calibration in %s: %s", self.path, exc)
        detail = (f"{self._key(kind)} by {method}: residual rms {fit.rms_m * 1000:.1f} mm, "
                  f"max {fit.max_m * 1000:.1f} mm" + (f"; {status.warning}"
                                                      if status.warning else ""))
        self.emit("calibrated", "warning" if status.warning else "info", detail)
        self.log.info("calibrated %s", detail)

    def _page(self, kind: str, status: CalibrationStatus | None, text: str = "",
              done: bool = True, check_mm: float | None = None) -> bytes | None:
        """The calibration message for the page (None for a client with no screen)."""
        if kind != "web":
            return None
        if status is None:
            return encode_to_page("calibration", step=0, total=0, text=text, done=done,
                                  accepted=False, residual_mm=None, points=[],
                                  check_mm=check_mm)
        done = status.done
        if done:
            text = (f"Calibrated: residual {status.fit.rms_m * 1000:.1f} mm rms, "
                    f"{status.fit.max_m * 1000:.1f} mm max" +
                    (f"\n{status.warning}" if status.warning else ""))
        else:
            refused = "" if status.accepted else f"Refused: {status.reason}\n"
            text = (f"{refused}Step {status.step_index + 1} of {status.steps_total}: "
                    f"{status.instruction}")
        points = [[float(x) for x in webxr_point(p)] for p in self.points]
        return encode_to_page(
            "calibration", step=status.step_index, total=status.steps_total, text=text,
            done=done, accepted=status.accepted, points=points, check_mm=None,
            residual_mm=None if not done else round(status.fit.rms_m * 1000, 2))

"""Calibration of the headset's anchor: where the robot base is in the headset's frame.

The bridge expresses hand joints relative to an anchor: the robot base frame's pose in the
headset's frame (4x4, robot axes: what `shared.headset.unity_pose_to_matrix` makes of the
anchor a frame carries; `matrix_to_unity_pose(fit.anchor)` is that 7-vector). A headset
that reaches the bridge through WebXR has no spatial anchors, so the anchor comes from
here: the operator pinches, index fingertip first, at points whose robot-frame positions
are known, and `fit_anchor` finds the rigid transform that carries the robot's points onto
the headset's.

Points in the headset's frame are in robot axes throughout (the page's and HTS's hands
enter the bridge in robot axes, hand.py; `pinch.fingertips` converts our protocol's).

Two procedures (data: steps with a robot-frame point and what the person is to do):
- `touch_points`: tape marks on the table around the base; nothing moves.
- `robot_assisted`: the arm holds its hand at points spread in 3-D around where handovers
  happen, and the operator pinches between the gripper's fingertips; the robot-frame point
  is the TCP as forward kinematics measures it at the pinch.
scripts/bench_calibration.py measures both in simulation.

`CalibrationSession` walks a procedure pinch by pinch; `PinchDetector` (pinch.py) turns
fingertip positions into pinch events; `save_calibration` / `load_calibration`
(calibration_store.py) keep one anchor per robot and client in a JSON file. Everything
here is pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.geometry import make_pose, pose_to_matrix

# Three points pin down a rigid transform only if they span a plane: their rms spread
# across the line that fits them best must be at least this (m).
MIN_SPREAD_M = 0.02
METHODS = ("touch_points", "robot_assisted")


class CalibrationError(ValueError):
    """Points, a procedure or a stored calibration that cannot give an anchor; says why."""


# --- the fit -----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class AnchorFit:
    """The fitted anchor: the robot base's pose in the headset frame (4x4, robot axes),
    with points_headset ~ anchor @ points_robot; residuals (N,): how far (m) each robot
    point lands from its headset point once mapped; their rms and max (m)."""

    anchor: np.ndarray
    residuals: np.ndarray
    rms_m: float
    max_m: float


def _points(name: str, points) -> np.ndarray:
    a = np.asarray(points, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise CalibrationError(f"{name}: expected (N, 3) points, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise CalibrationError(f"{name}: contains non-finite values")
    return a


def spread_across_line(points: np.ndarray) -> float:
    """The rms distance (m), along the second principal axis, of points from the line
    through them that fits best: the second singular value of the centred points over
    sqrt(N). Any three points lie in a plane (a zero third value), so this is the one
    that says whether they fix a rotation."""
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    return float(singular[1] / math.sqrt(len(points))) if len(singular) > 1 else 0.0


def _check_spread(points_robot: np.ndarray) -> None:
    if len(points_robot) < 3:
        raise CalibrationError(f"{len(points_robot)} points: a rigid fit needs at least 3")
    spread = spread_across_line(points_robot)
    if spread < MIN_SPREAD_M:
        raise CalibrationError(
            f"the robot points are (nearly) collinear: spread across their line "
            f"{spread * 100:.2f} cm, at least {MIN_SPREAD_M * 100:.0f} cm needed")


def fit_anchor(points_headset, points_robot) -> AnchorFit:
    """Least-squares rigid fit (Kabsch, no scale, a proper rotation) of the anchor T with
    points_headset[i] ~ T @ points_robot[i], both (N, 3) m, N >= 3, the robot points not
    collinear. Three points already overdetermine the six degrees of freedom (nine
    equations), so even three report residuals; a few mm is the sensor, a cm or more a
    point pinched at the wrong place."""
    headset = _points("points_headset", points_headset)
    robot = _points("points_robot", points_robot)
    if headset.shape != robot.shape:
        raise CalibrationError(f"{len(headset)} headset points for {len(robot)} robot points")
    _check_spread(robot)
    c_robot, c_headset = robot.mean(axis=0), headset.mean(axis=0)
    u, _, vt = np.linalg.svd((robot - c_robot).T @ (headset - c_headset))
    # The sign keeps det(R) = +1: noisy or mirrored points would otherwise give a
    # reflection, which no headset pose is.
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    anchor = make_pose(c_headset - rotation @ c_robot, rotation)
    residuals = np.linalg.norm(robot @ rotation.T + anchor[:3, 3] - headset, axis=1)
    return AnchorFit(anchor, residuals, float(np.sqrt(np.mean(residuals ** 2))),
                     float(residuals.max()))


# --- procedures --------------------------------------------------------------------------

Point = tuple[float, float, float]


@dataclass(frozen=True)
class CalibrationStep:
    """One pinch: the point (robot base frame, m) and what the person is told. A step of
    the robot-assisted procedure also has the TCP pose the arm holds first (position,
    quaternion x y z w, base frame); its point is then taken as measured at the pinch."""

    point_robot: Point
    instruction: str
    tcp_pose: tuple[float, ...] | None = None

    @property
    def measured(self) -> bool:
        return self.tcp_pose is not None


@dataclass(frozen=True)
class CalibrationProcedure:
    """The steps of one calibration method ("touch_points" or "robot_assisted")."""

    method: str
    steps: tuple[CalibrationStep, ...]

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise CalibrationError(f"method {self.method!r}: one of {', '.join(METHODS)}")
        _check_spread(_points("procedure points", [s.point_robot for s in self.steps]))


@dataclass(frozen=True)
class TouchMarks:
    """Where the touch-point marks are (robot base frame, m).

    The base origin itself is inside the base (on joint 1's axis, at the base's bottom), so
    nobody can pinch there. The first mark is instead on the table against the front of the
    base, on the x axis: the base's front at table height is at x = 0.071 m (the link0
    meshes of both the Panda and the FR3), and a pinch held against it lands about a
    centimetre ahead, hence 0.08 m. Measure it on your robot and set it here if it differs:
    an error in a mark's coordinates goes straight into the anchor.

    Marking with tape, the base on the table (z = 0 at its bottom; give the table's height
    relative to it if the base stands on a plate): the base is symmetric about its x-z
    plane, so the middle of its front is on the x axis; stretch a tape measure from there
    straight ahead (sight along the arm in its ready pose, joint 1 at 0) and tape a cross
    at 0.40 m from the base origin, i.e. 0.40 - 0.071 m from the base's front. For the
    left mark, square off the x axis at x = 0 (0.071 m behind the base's front, beside the
    base) and tape a cross 0.40 m out on the robot's left (+y: left when looking along
    +x). Or let the arm show each place: move the TCP, pointing down, to just above it and
    tape under the fingertips. Mark the crosses' centres with a pen dot."""

    base_front: Point = (0.08, 0.0, 0.0)
    ahead: Point = (0.40, 0.0, 0.0)
    left: Point = (0.0, 0.40, 0.0)


def touch_points(marks: TouchMarks = TouchMarks()) -> CalibrationProcedure:
    """Pinch on three marks on the table (TouchMarks); the robot may be switched off."""
    hold = "pinch on it with your index fingertip and thumb and hold still"
    return CalibrationProcedure("touch_points", (
        CalibrationStep(marks.base_front, f"Touch the table mark at the front of the base: "
                                          f"{hold}."),
        CalibrationStep(marks.ahead, f"Touch the mark straight ahead of the robot: {hold}."),
        CalibrationStep(marks.left, f"Touch the mark on the robot's left: {hold}."),
    ))


@dataclass(frozen=True)
class RobotAssistedPoses:
    """Where the arm holds its hand for the robot-assisted procedure: TCP positions (base
    frame, m), three or more; the TCP's rotation (quaternion x y z w; the default points
    the gripper down, as in the ready pose) and the opening (m) that leaves room for two
    fingertips.

    The default four are the corners of a tetrahedron around the handover volume (0.5-0.7
    m ahead, 0.2-0.5 m up): three points only ever span a plane, and a fourth off it
    fixes the rotation better (scripts/bench_calibration.py measures both; its figures
    are in docs/performance.md); the fit is best near the points' centroid, which
    is then where the hand is handed over. All are inside the reach of both the Panda and
    the FR3 with the gripper pointing down (tests/test_calibration.py checks it)."""

    positions: tuple[Point, ...] = ((0.40, -0.25, 0.20), (0.40, 0.25, 0.20),
                                    (0.70, 0.0, 0.25), (0.55, 0.0, 0.55))
    tcp_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    gripper_width: float = 0.08


def robot_assisted(poses: RobotAssistedPoses = RobotAssistedPoses()) -> CalibrationProcedure:
    """The arm moves its hand to each position in turn; the operator pinches at the point
    between the gripper's fingertips (the TCP: the middle of the finger pads)."""
    steps = tuple(CalibrationStep(
        tuple(float(x) for x in p),
        f"The arm moves its hand to ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m. When it has "
        "stopped, pinch in the middle between the open gripper's fingertips and hold still.",
        tuple(float(x) for x in p) + tuple(float(x) for x in poses.tcp_quat))
        for p in poses.positions)
    return CalibrationProcedure("robot_assisted", steps)


def tcp_target(step: CalibrationStep) -> np.ndarray:
    """The TCP pose (4x4, base frame) the arm is to hold for a robot-assisted step."""
    if step.tcp_pose is None:
        raise CalibrationError("a touch-point step has no TCP pose")
    return pose_to_matrix(np.array(step.tcp_pose))


# --- the session -------------------------------------------------------------------------

@dataclass(frozen=True)
class SessionParams:
    """double_pinch_m: a pinch this close (m, headset frame) to an accepted one is the same
    pinch twice. arrive_tol_m: a measured TCP this far from the step's position means the
    arm has not arrived. max_residual_m: a fit with a larger residual is reported with a
    warning (the sensor gives a few mm; more is a point pinched at the wrong place)."""

    double_pinch_m: float = 0.01
    arrive_tol_m: float = 0.02
    max_residual_m: float = 0.02


@dataclass(frozen=True, eq=False)
class CalibrationStatus:
    """After a pinch: whether it was accepted, and if not why (reason); the step to do
    next (index, of steps_total) and its instruction; the fit once every step is done,
    with a warning if its residuals say a point is off."""

    accepted: bool
    reason: str
    step_index: int
    steps_total: int
    instruction: str
    fit: AnchorFit | None = None
    warning: str = ""

    @property
    def done(self) -> bool:
        return self.fit is not None


class CalibrationSession:
    """One calibration along a procedure: a pinch per step, then the fit."""

    def __init__(self, procedure: CalibrationProcedure,
                 params: SessionParams = SessionParams()) -> None:
        self.procedure = procedure
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Start again from the first step."""
        self._headset: list[np.ndarray] = []
        self._robot: list[np.ndarray] = []
        self.fit: AnchorFit | None = None

    @property
    def current_step(self) -> CalibrationStep | None:
        """The step to pinch for now; None once every step is done."""
        steps = self.procedure.steps
        return steps[len(self._headset)] if len(self._headset) < len(steps) else None

    def status(self, accepted: bool = True, reason: str = "") -> CalibrationStatus:
        step = self.current_step
        instruction = step.instruction if step else "Calibration done."
        return CalibrationStatus(accepted, reason, len(self._headset),
                                 len(self.procedure.steps), instruction, self.fit,
                                 self._warning())

    def _warning(self) -> str:
        if self.fit is None or self.fit.max_m <= self.params.max_residual_m:
            return ""
        worst = int(np.argmax(self.fit.residuals))
        return (f"residual {self.fit.max_m * 100:.1f} cm at point {worst + 1} exceeds "
                f"{self.params.max_residual_m * 100:.1f} cm: a point was probably pinched "
                "in the wrong place; undo or reset")

    def on_pinch(self, point_headset, point_robot_measured=None) -> CalibrationStatus:
        """A pinch at point_headset (m, headset frame, robot axes). A robot-assisted step
        takes point_robot_measured: the TCP position from forward kinematics at the pinch;
        a touch step takes its mark's coordinates. After the last step, the fit."""
        step = self.current_step
        if step is None:
            return self.status(False, "calibration complete: undo or reset to pinch again")
        try:
            headset = _points("pinch", [point_headset])[0]
            robot = self._robot_point(step, point_robot_measured)
        except CalibrationError as exc:
            return self.status(False, str(exc))
        for i, earlier in enumerate(self._headset):
            gap = float(np.linalg.norm(headset - earlier))
            if gap < self.params.double_pinch_m:
                return self.status(False, f"double pinch: {gap * 100:.1f} cm from point "
                                          f"{i + 1}; pinch at the step's point")
        self._headset.append(headset)
        self._robot.append(robot)
        if self.current_step is None:
            return self._finish()
        return self.status()

    def _robot_point(self, step: CalibrationStep, measured) -> np.ndarray:
        if not step.measured:
            if measured is not None:
                raise CalibrationError("a touch-point step takes its mark's coordinates, "
                                       "not a measured TCP")
            return np.array(step.point_robot)
        if measured is None:
            raise CalibrationError("a robot-assisted step needs the TCP position measured "
                                   "at the pinch")
        point = _points("measured TCP", [measured])[0]
        off = float(np.linalg.norm(point - step.point_robot))
        if off > self.params.arrive_tol_m:
            raise CalibrationError(f"the TCP is {off * 100:.1f} cm from the step's position: "
                                   "wait until the arm has arrived")
        return point

    def _finish(self) -> CalibrationStatus:
        try:
            self.fit = fit_anchor(self._headset, self._robot)
        except CalibrationError as exc:
            self.undo()
            return self.status(False, str(exc))
        return self.status()

    def undo(self) -> CalibrationStatus:
        """Forget the last accepted pinch (and the fit): that step is to be done again."""
        if self._headset:
            self._headset.pop()
            self._robot.pop()
        self.fit = None
        return self.status()

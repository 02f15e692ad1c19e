"""The anchor calibration: the rigid fit, the two procedures, the session, the pinch detector
and the store."""

from __future__ import annotations

import json
import math
from datetime import datetime, timezone

import numpy as np
import pytest

from services.headset_bridge.calibration import (
    CalibrationError,
    CalibrationProcedure,
    CalibrationSession,
    CalibrationStep,
    TouchMarks,
    fit_anchor,
    robot_assisted,
    tcp_target,
    touch_points,
)
from services.headset_bridge.calibration_store import (
    calibration_key,
    load_calibration,
    save_calibration,
)
from services.headset_bridge.pinch import PinchDetector, fingertips
from shared import headset as hs
from shared.geometry import axis_angle_to_matrix, make_pose, rotation_angle
from shared.kinematics import FrankaKinematics, ReachParams, within_reach
from shared.robot import FR3, PANDA, READY_Q

ANCHOR = make_pose(np.array([1.6, -0.7, 0.8]),
                   axis_angle_to_matrix([0, 0, 1], 2.3) @ axis_angle_to_matrix([1, 0, 0], 0.02))
CREATED = datetime(2025, 3, 1, 12, 30, tzinfo=timezone.utc)


def seen(points_robot, anchor=ANCHOR) -> np.ndarray:
    """Where the headset sees robot-frame points (headset frame, robot axes)."""
    return np.asarray(points_robot) @ anchor[:3, :3].T + anchor[:3, 3]


def robot_points(procedure) -> np.ndarray:
    return np.array([s.point_robot for s in procedure.steps])


# --- the fit -----------------------------------------------------------------------------

@pytest.mark.parametrize("procedure", [touch_points(), robot_assisted()],
                         ids=["touch", "robot"])
def test_noise_free_points_give_the_anchor_exactly(procedure):
    robot = robot_points(procedure)
    fit = fit_anchor(seen(robot), robot)
    assert np.allclose(fit.anchor, ANCHOR, atol=1e-9)
    assert fit.residuals.shape == (len(robot),) and fit.max_m < 1e-9
    assert np.isclose(np.linalg.det(fit.anchor[:3, :3]), 1.0)


def test_with_noise_the_error_is_bounded_and_three_points_still_report_residuals():
    rng = np.random.default_rng(3)
    robot = robot_points(robot_assisted())
    rotations, positions = [], []
    for _ in range(200):
        fit = fit_anchor(seen(robot) + rng.normal(0.0, 0.002, robot.shape), robot)
        rotations.append(math.degrees(rotation_angle(fit.anchor[:3, :3].T @ ANCHOR[:3, :3])))
        handover = np.linalg.inv(fit.anchor) @ ANCHOR @ np.array([0.6, 0.0, 0.35, 1.0])
        positions.append(np.linalg.norm(handover[:3] - [0.6, 0.0, 0.35]))
    assert np.percentile(rotations, 95) < 1.5  # 2 mm noise on a 0.3 m lever: ~0.5 deg
    assert np.percentile(positions, 95) < 0.006  # near the points' centroid
    three = robot[:3]
    fit = fit_anchor(seen(three) + rng.normal(0.0, 0.002, three.shape), three)
    assert 0.0 < fit.rms_m < 0.005 and fit.max_m >= fit.rms_m


def test_mirrored_points_still_give_a_proper_rotation():
    robot = robot_points(robot_assisted())
    mirrored = seen(robot) * np.array([1.0, -1.0, 1.0])
    fit = fit_anchor(mirrored, robot)
    assert np.isclose(np.linalg.det(fit.anchor[:3, :3]), 1.0)
    assert fit.max_m > 0.05  # no rotation explains a mirror image


def test_too_few_non_finite_mismatched_and_collinear_points_are_refused():
    robot = robot_points(touch_points())
    with pytest.raises(CalibrationError, match="2 points: a rigid fit needs at least 3"):
        fit_anchor(seen(robot[:2]), robot[:2])
    bad = seen(robot)
    bad[1, 2] = np.nan
    with pytest.raises(CalibrationError, match="points_headset: contains non-finite"):
        fit_anchor(bad, robot)
    with pytest.raises(CalibrationError, match="3 headset points for 2 robot points"):
        fit_anchor(seen(robot), robot[:2])
    line = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.4, 0.01, 0.0], [0.6, 0.0, 0.0]])
    with pytest.raises(CalibrationError, match=r"collinear: spread across their line "
                                               r"0\.42 cm, at least 2 cm"):
        fit_anchor(seen(line), line)


# --- the procedures ----------------------------------------------------------------------

def test_touch_points_are_on_the_table_and_configurable():
    procedure = touch_points()
    assert procedure.method == "touch_points" and not any(s.measured for s in procedure.steps)
    assert robot_points(procedure).tolist() == [[0.08, 0, 0], [0.40, 0, 0], [0, 0.40, 0]]
    assert "front of the base" in procedure.steps[0].instruction
    moved = touch_points(TouchMarks(base_front=(0.09, 0.0, -0.02)))
    assert moved.steps[0].point_robot == (0.09, 0.0, -0.02)
    with pytest.raises(CalibrationError, match="collinear"):
        touch_points(TouchMarks(left=(0.6, 0.0, 0.0)))


def test_a_procedure_needs_three_steps_and_a_known_method():
    steps = touch_points().steps
    with pytest.raises(CalibrationError, match="at least 3"):
        CalibrationProcedure("touch_points", steps[:2])
    with pytest.raises(CalibrationError, match="method 'guess'"):
        CalibrationProcedure("guess", steps)


@pytest.mark.parametrize("robot", [PANDA, FR3], ids=lambda r: r.name)
def test_the_robot_assisted_poses_are_within_reach(robot):
    kin = FrankaKinematics(robot)
    tight = ReachParams(position_tol=0.002, rotation_tol=0.02)
    for step in robot_assisted().steps:
        assert step.measured
        goal = tcp_target(step)
        assert np.allclose(goal[:3, 3], step.point_robot)
        assert np.allclose(goal[:3, 2], [0.0, 0.0, -1.0])  # the gripper points down
        assert within_reach(kin, goal, [READY_Q], tight), step.point_robot


# --- the session -------------------------------------------------------------------------

def test_the_session_walks_the_steps_in_order_and_fits_after_the_last():
    procedure = touch_points()
    session = CalibrationSession(procedure)
    for i, step in enumerate(procedure.steps):
        assert session.current_step is step
        status = session.on_pinch(seen(step.point_robot))
        assert status.accepted and status.step_index == i + 1
    assert session.current_step is None and status.done and status.warning == ""
    assert np.allclose(status.fit.anchor, ANCHOR, atol=1e-9)
    again = session.on_pinch(seen([0.3, 0.3, 0.0]))
    assert not again.accepted and "complete" in again.reason


def test_undo_redoes_the_last_point_and_reset_starts_again():
    procedure = touch_points()
    session = CalibrationSession(procedure)
    session.on_pinch(seen(procedure.steps[0].point_robot))
    session.on_pinch(seen([0.5, 0.5, 0.0]))  # the wrong place for step 2
    status = session.undo()
    assert status.step_index == 1 and session.current_step is procedure.steps[1]
    for step in procedure.steps[1:]:
        status = session.on_pinch(seen(step.point_robot))
    assert status.done and status.fit.max_m < 1e-9
    assert session.undo().step_index == 2 and session.fit is None
    session.reset()
    assert session.current_step is procedure.steps[0] and session.status().step_index == 0


def test_a_double_pinch_is_refused_with_its_reason():
    procedure = touch_points()
    session = CalibrationSession(procedure)
    first = seen(procedure.steps[0].point_robot)
    session.on_pinch(first)
    status = session.on_pinch(first + [0.004, 0.0, 0.0])
    assert not status.accepted and status.step_index == 1
    assert status.reason.startswith("double pinch: 0.4 cm from point 1")


def test_a_wrong_point_is_accepted_but_its_residual_warns():
    procedure = touch_points()
    session = CalibrationSession(procedure)
    for i, step in enumerate(procedure.steps):
        status = session.on_pinch(seen(step.point_robot) + (i == 2) * np.array([0.1, 0, 0]))
    assert status.done and "pinched in the wrong place" in status.warning


def test_robot_assisted_steps_take_the_measured_tcp():
    procedure = robot_assisted()
    session = CalibrationSession(procedure)
    step = procedure.steps[0]
    assert "needs the TCP position" in session.on_pinch(seen(step.point_robot)).reason
    away = np.array(step.point_robot) + [0.05, 0.0, 0.0]
    assert "5.0 cm from the step's position" in session.on_pinch(seen(away), away).reason
    for step in procedure.steps:
        measured = np.array(step.point_robot) + [0.003, -0.002, 0.001]  # where FK says
        status = session.on_pinch(seen(measured), measured)
        assert status.accepted, status.reason
    assert status.done and np.allclose(status.fit.anchor, ANCHOR, atol=1e-9)
    touch = CalibrationSession(touch_points())
    assert "mark's coordinates" in touch.on_pinch(seen([0.08, 0, 0]), [0.08, 0, 0]).reason


def test_a_non_finite_pinch_is_refused():
    status = CalibrationSession(touch_points()).on_pinch([np.nan, 0.0, 0.0])
    assert not status.accepted and "non-finite" in status.reason


# --- the pinch detector ------------------------------------------------------------------

def feed(detector, gaps, dt=1 / 80, start=0.0, index=(0.5, 0.1, 0.3)):
    events = []
    for k, gap in enumerate(gaps):
        tip = np.array(index) + [0.0, 0.0, 0.001 * (k % 2)]  # a finger that trembles
        event = detector.update(start + k * dt, tip + [gap, 0.0, 0.0], tip)
        if event is not None:
            events.append(event)
    return events


def test_one_pinch_gives_one_event_however_it_wavers_inside_the_hysteresis():
    closed = [0.01, 0.02, 0.03, 0.012] * 10  # 0.5 s, never beyond 3.5 cm
    events = feed(PinchDetector(), [0.06] * 5 + closed + [0.06] * 5)
    assert len(events) == 1
    event = events[0]
    assert math.isclose(event.t - event.t_closed, 0.15, abs_tol=1 / 80)
    assert event.samples == 13  # 0.15 s at 80 Hz, both ends
    assert np.allclose(event.index_tip, [0.5, 0.1, 0.3], atol=0.001)


def test_a_brief_touch_gives_none_and_two_pinches_give_two():
    assert feed(PinchDetector(), [0.06, 0.01, 0.01, 0.01, 0.06]) == []  # 37 ms
    twice = [0.06] * 3 + [0.01] * 20 + [0.05] * 3 + [0.01] * 20
    assert len(feed(PinchDetector(), twice)) == 2


def test_the_held_window_is_averaged_and_a_lost_hand_cancels_the_pinch():
    detector = PinchDetector()
    tips = [np.array([0.4 + 0.001 * k, 0.0, 0.2]) for k in range(20)]
    events = [detector.update(k / 80, tip, tip) for k, tip in enumerate(tips)]
    event = next(e for e in events if e is not None)
    assert np.allclose(event.index_tip, np.mean(tips[:event.samples], axis=0))
    detector = PinchDetector()
    detector.update(0.0, tips[0], tips[0])
    detector.update(0.1, [np.nan] * 3, tips[0])
    assert detector.update(0.2, tips[0], tips[0]) is None  # closed again at 0.2 s


def test_fingertips_come_out_in_robot_axes():
    joints = np.zeros((hs.N_JOINTS, 7))
    joints[:, 6] = 1.0
    joints[5, :3], joints[10, :3] = [0.1, 0.2, 0.3], [0.4, 0.5, 0.6]
    frame = hs.HandFrame(0, 0.0, "right", True, np.array([0, 0, 0, 0, 0, 0, 1.0]), joints,
                         np.full(hs.N_JOINTS, 0.01), np.ones(hs.N_JOINTS, bool))
    thumb, index = fingertips(frame)
    assert thumb.tolist() == [0.3, -0.1, 0.2] and index.tolist() == [0.6, -0.4, 0.5]
    lost = hs.HandFrame(0, 0.0, "right", False, frame.anchor, joints, frame.radii, frame.valid)
    assert fingertips(lost) is None


# --- the store ---------------------------------------------------------------------------

def a_fit():
    robot = robot_points(robot_assisted())
    noise = np.random.default_rng(1).normal(0.0, 0.002, robot.shape)
    return fit_anchor(seen(robot) + noise, robot)


def test_the_store_keeps_several_keys_and_gives_back_what_was_saved(tmp_path):
    path = tmp_path / "calibration.json"
    fit = a_fit()
    assert load_calibration(path, "fr3/webxr") is None
    save_calibration(path, calibration_key("fr3", "webxr"), fit, "robot_assisted", CREATED)
    save_calibration(path, "panda/quest", fit_anchor(seen(robot_points(touch_points())),
                                                     robot_points(touch_points())),
                     "touch_points", CREATED)
    stored = load_calibration(path, "fr3/webxr")
    assert stored.key == "fr3/webxr" and stored.method == "robot_assisted"
    assert stored.created == CREATED
    assert np.allclose(stored.fit.anchor, fit.anchor, atol=1e-12)
    assert np.allclose(stored.fit.residuals, fit.residuals)
    assert math.isclose(stored.fit.rms_m, fit.rms_m)
    assert load_calibration(path, "panda/quest").method == "touch_points"
    assert load_calibration(path, "fr3/quest") is None
    assert len(json.loads(path.read_text())["calibrations"]["fr3/webxr"]["anchor"]) == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]  # no tmp left


def test_a_corrupt_or_wrong_shaped_store_names_the_file_and_the_problem(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_text("{not json")
    with pytest.raises(CalibrationError, match="calibration.json: not a readable JSON"):
        load_calibration(path, "fr3/webxr")
    with pytest.raises(CalibrationError, match="not a readable JSON"):
        save_calibration(path, "fr3/webxr", a_fit(), "touch_points", CREATED)
    path.write_text(json.dumps([1, 2]))
    with pytest.raises(CalibrationError, match="not a calibration store"):
        load_calibration(path, "fr3/webxr")
    save_calibration(tmp_path / "good.json", "fr3/webxr", a_fit(), "touch_points", CREATED)
    store = json.loads((tmp_path / "good.json").read_text())
    store["calibrations"]["fr3/webxr"]["anchor"] = [0.0, 1.0, 2.0]
    path.write_text(json.dumps(store))
    with pytest.raises(CalibrationError, match=r"calibration 'fr3/webxr': anchor: expected 7"):
        load_calibration(path, "fr3/webxr")


def test_the_store_refuses_a_naive_time_and_an_unknown_method(tmp_path):
    with pytest.raises(CalibrationError, match="timezone-aware"):
        save_calibration(tmp_path / "c.json", "fr3/webxr", a_fit(), "touch_points",
                         datetime(2025, 3, 1))
    with pytest.raises(CalibrationError, match="method 'guess'"):
        save_calibration(tmp_path / "c.json", "fr3/webxr", a_fit(), "guess", CREATED)


def test_a_step_is_data():
    step = CalibrationStep((0.1, 0.2, 0.0), "touch")
    assert not step.measured
    with pytest.raises(CalibrationError, match="no TCP pose"):
        tcp_target(step)

#!/usr/bin/env python3
"""Benchmark the anchor calibration in simulation: touch points vs robot-assisted.

Monte Carlo over calibration sessions. Each trial draws a true anchor (the headset's frame
origin 1-3 m from the robot, any yaw, a small roll and pitch) and runs the procedures of
services/headset_bridge/calibration.py through a CalibrationSession, every pinch degraded
as ErrorModel says: touch points, robot-assisted (its default four TCP positions in 3-D)
and robot-assisted with three positions in a plane. Prints, per procedure, mean and p95
of: the anchor's position error (at the robot origin) and rotation error; the error of a
hand position mapped through the anchor at typical handover points (the anchor's error
alone: "later session" is a stored anchor used in another headset session, whose own
tracking error of the hand adds to it; "same session" is the session that calibrated,
where the headset's per-session offset is in both the calibration and the hand, and
cancels); and the residual rms and max the fit reports, so a user knows what to expect.

    .venv/bin/python scripts/bench_calibration.py [--trials 2000] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import machine  # noqa: E402
from services.headset_bridge.calibration import (  # noqa: E402
    CalibrationProcedure,
    CalibrationSession,
    RobotAssistedPoses,
    SessionParams,
    robot_assisted,
    spread_across_line,
    touch_points,
)
from services.simbot.headset import HeadsetModel  # noqa: E402
from shared.geometry import axis_angle_to_matrix, make_pose, rotation_angle  # noqa: E402

QUEST = HeadsetModel()
# Three TCP positions in one plane (the first sketch of the procedure), beside the default
# four in 3-D: what the fourth point buys.
THREE_IN_A_PLANE = RobotAssistedPoses(positions=((0.45, -0.20, 0.25), (0.45, 0.20, 0.45),
                                                 (0.65, 0.0, 0.30)))


def procedures() -> dict[str, CalibrationProcedure]:
    return {"touch points": touch_points(), "robot-assisted": robot_assisted(),
            "robot, 3 points": robot_assisted(THREE_IN_A_PLANE)}


@dataclass(frozen=True)
class ErrorModel:
    """Per-pinch errors (m, std per axis).

    offset_std, jitter_std: the Quest's hand tracking as the simulated headset models it
    (HeadsetModel): an offset for the whole session, shared by every pinch, and noise of
    each pinch (the per-frame jitter, kept whole: it is correlated over a 0.15 s hold, so
    averaging the held frames takes little of it away).
    mark_std: where a tape mark really is against its nominal coordinates: found with a
    tape measure and a square from the base's centre line, by eye, to a couple of mm.
    table_touch_std: a fingertip set on a tape cross on the table: the table stops the
    finger and the cross is in sight, so a few mm.
    air_pinch_std: a pinch at the middle between the gripper's fingertips, in the air:
    nothing to rest on and the depth judged by eye, hence more than on the table.
    fk_std: the TCP from forward kinematics against where it really is (URDF geometry,
    joint offsets, the TCP's definition), about a millimetre; Franka's repeatability
    (0.1 mm) is far smaller.
    """

    offset_std: float = QUEST.offset_std
    jitter_std: float = QUEST.jitter_std
    mark_std: float = 0.002
    table_touch_std: float = 0.003
    air_pinch_std: float = 0.005
    fk_std: float = 0.001


@dataclass(frozen=True)
class SceneModel:
    """Where the headset frame is: the robot base 1-3 m from its origin horizontally, at
    a table's height above it (a floor-level origin), any yaw, roll and pitch of a table
    that is not quite level (deg, std). Handover points: a box in front of the robot
    (m, base frame)."""

    distance_m: tuple[float, float] = (1.0, 3.0)
    height_m: tuple[float, float] = (0.6, 0.9)
    tilt_std_deg: float = 1.0
    handover_x: tuple[float, float] = (0.5, 0.7)
    handover_y: tuple[float, float] = (-0.2, 0.2)
    handover_z: tuple[float, float] = (0.2, 0.5)
    handover_points: int = 20  # per trial


def true_anchor(rng: np.random.Generator, scene: SceneModel) -> np.ndarray:
    d, bearing = rng.uniform(*scene.distance_m), rng.uniform(-math.pi, math.pi)
    position = [d * math.cos(bearing), d * math.sin(bearing), rng.uniform(*scene.height_m)]
    tilt = np.radians(rng.normal(0.0, scene.tilt_std_deg, 2))
    rotation = (axis_angle_to_matrix([0, 0, 1], rng.uniform(-math.pi, math.pi))
                @ axis_angle_to_matrix([0, 1, 0], tilt[0])
                @ axis_angle_to_matrix([1, 0, 0], tilt[1]))
    return make_pose(np.array(position), rotation)


def run_session(procedure: CalibrationProcedure, anchor: np.ndarray, offset: np.ndarray,
                errors: ErrorModel, rng: np.random.Generator):
    """One calibration: where each fingertip really is, what the headset reports of it,
    and what the session is told of the robot-frame point."""
    session = CalibrationSession(procedure, SessionParams())
    status = None
    for step in procedure.steps:
        nominal = np.array(step.point_robot)
        if step.measured:
            measured = nominal + rng.normal(0.0, errors.fk_std, 3)
            tip = nominal + rng.normal(0.0, errors.air_pinch_std, 3)
        else:
            measured = None
            mark = nominal + np.append(rng.normal(0.0, errors.mark_std, 2), 0.0)
            tip = mark + rng.normal(0.0, errors.table_touch_std, 3)
        seen = anchor[:3, :3] @ tip + anchor[:3, 3] + offset \
            + rng.normal(0.0, errors.jitter_std, 3)
        status = session.on_pinch(seen, measured)
        if not status.accepted:
            raise RuntimeError(f"{procedure.method}: pinch refused: {status.reason}")
    return status.fit


def handover_points(rng: np.random.Generator, scene: SceneModel) -> np.ndarray:
    n = scene.handover_points
    return np.column_stack([rng.uniform(*scene.handover_x, n), rng.uniform(*scene.handover_y, n),
                            rng.uniform(*scene.handover_z, n)])


def trial_errors(fit, anchor: np.ndarray, offset: np.ndarray, points: np.ndarray) -> dict:
    """Errors (m, deg) of one fit against the true anchor."""
    to_robot = np.linalg.inv(fit.anchor)
    in_headset = points @ anchor[:3, :3].T + anchor[:3, 3]
    later = in_headset @ to_robot[:3, :3].T + to_robot[:3, 3]
    same = (in_headset + offset) @ to_robot[:3, :3].T + to_robot[:3, 3]
    return {
        "origin_mm": [1000 * float(np.linalg.norm(fit.anchor[:3, 3] - anchor[:3, 3]))],
        "rotation_deg": [math.degrees(rotation_angle(fit.anchor[:3, :3].T @ anchor[:3, :3]))],
        "handover_mm": list(1000 * np.linalg.norm(later - points, axis=1)),
        "handover_same_session_mm": list(1000 * np.linalg.norm(same - points, axis=1)),
        "residual_rms_mm": [1000 * fit.rms_m],
        "residual_max_mm": [1000 * fit.max_m],
    }


def run(trials: int, seed: int, errors: ErrorModel, scene: SceneModel) -> dict:
    rng = np.random.default_rng(seed)
    samples = {name: {} for name in procedures()}
    for _ in range(trials):
        anchor = true_anchor(rng, scene)
        offset = rng.normal(0.0, errors.offset_std, 3)  # one headset session, both methods
        points = handover_points(rng, scene)
        for name, procedure in procedures().items():
            fit = run_session(procedure, anchor, offset, errors, rng)
            for key, values in trial_errors(fit, anchor, offset, points).items():
                samples[name].setdefault(key, []).extend(values)
    return {name: {key: {"mean": float(np.mean(v)), "p95": float(np.percentile(v, 95))}
                   for key, v in figures.items()}
            for name, figures in samples.items()}


def spreads(procedure: CalibrationProcedure, scene: SceneModel) -> tuple[float, float, float]:
    """(rms spread of the points across their best line, off their best plane, distance of
    the handover box's centre from their centroid), m: the lever arms a rotation is fixed
    with, and the one its error acts on."""
    points = np.array([s.point_robot for s in procedure.steps])
    centred = points - points.mean(axis=0)
    off_plane = np.linalg.svd(centred, compute_uv=False)[2] / math.sqrt(len(points))
    centre = np.mean([scene.handover_x, scene.handover_y, scene.handover_z], axis=1)
    return (spread_across_line(points), float(off_plane),
            float(np.linalg.norm(centre - points.mean(axis=0))))


ROWS = (("origin_mm", "anchor position error at robot origin", "mm"),
        ("rotation_deg", "anchor rotation error", "deg"),
        ("handover_mm", "at handover points, later session", "mm"),
        ("handover_same_session_mm", "at handover points, same session", "mm"),
        ("residual_rms_mm", "residual rms the fit reports", "mm"),
        ("residual_max_mm", "residual max the fit reports", "mm"))


def print_report(result: dict, args, errors: ErrorModel, scene: SceneModel,
                 wall_s: float) -> None:
    print(f"machine: {machine()}")
    print(f"{args.trials} sessions per procedure, seed {args.seed}, {wall_s:.1f} s")
    print("errors (std per axis, mm): " + ", ".join(
        f"{k.removesuffix('_std')} {1000 * v:.1f}" for k, v in asdict(errors).items()))
    for name, procedure in procedures().items():
        line, plane, lever = spreads(procedure, scene)
        print(f"{name + ':':16s} {len(procedure.steps)} points, spread {100 * line:4.1f} cm "
              f"across their line, {100 * plane:4.1f} cm off their plane; handover box "
              f"centre {100 * lever:2.0f} cm from their centroid")
    names = list(result)
    print(f"\n{'':42s}" + "".join(f" {n:>16s}" for n in names))
    print(f"{'':42s}" + f" {'mean':>7s} {'p95':>8s}" * len(names))
    for key, label, unit in ROWS:
        cells = "".join(f" {result[n][key]['mean']:7.2f} {result[n][key]['p95']:8.2f}"
                        for n in names)
        print(f"{label + ' (' + unit + ')':42s}{cells}")
    best = min(names, key=lambda n: result[n]["handover_same_session_mm"]["p95"])
    print(f"\nmost accurate at the handover points: {best} (p95, same session: " + ", ".join(
        f"{n} {result[n]['handover_same_session_mm']['p95']:.1f} mm" for n in names) + ")")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    errors, scene = ErrorModel(), SceneModel()
    t0 = time.perf_counter()
    result = run(args.trials, args.seed, errors, scene)
    wall_s = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"machine": machine(), "trials": args.trials, "seed": args.seed,
                          "errors_m": asdict(errors), "scene": asdict(scene),
                          "results": result}, indent=2))
    else:
        print_report(result, args, errors, scene, wall_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())

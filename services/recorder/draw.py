"""How the recording draws what it records: the rows of each buffer turned into Rerun
columns in one call (`*_columns`, for `send_columns`), the springs coloured by force, and
the ghost gripper of the grasp preview."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import rerun as rr

# OpenXR hand bones, as one line strip per digit: the thumb from the wrist (joint 1) to
# its tip, each finger from the wrist through its metacarpal to its tip.
_DIGITS = [[1, 2, 3, 4, 5]] + [[1, *range(base, base + 5)] for base in (6, 11, 16, 21)]
_PAIR_COLOURS = [[230, 60, 60], [60, 110, 230], [240, 170, 40]]


def force_colours(forces: np.ndarray, full: float) -> np.ndarray:
    """RGB (n, 3) uint8 from green (no force) to red (`full` N or more)."""
    s = np.clip(np.asarray(forces, dtype=float) / max(full, 1e-9), 0.0, 1.0)[:, None]
    return (np.array([40, 200, 60]) * (1 - s) + np.array([230, 30, 30]) * s).astype(np.uint8)


def ghost_gripper() -> list[np.ndarray]:
    """Line strips of an open Franka Hand in its TCP frame (z toward the fingertips,
    fingers along y): what the headset shows as the grasp preview."""
    half, depth, back = 0.04, 0.05, 0.065
    fingers = np.array([[0, -half, 0], [0, -half, -depth], [0, half, -depth], [0, half, 0]])
    return [fingers, np.array([[0, 0, -depth], [0, 0, -back]]),
            np.array([[-0.01, -0.1, -back], [-0.01, 0.1, -back], [0.01, 0.1, -back],
                      [0.01, -0.1, -back], [-0.01, -0.1, -back]])]


def springs_columns(rows: list, full: float) -> rr.ComponentColumnList:
    """Each spring as an arrow from its gripper point to its target point, coloured by
    the force it pulls with (red at `full` N)."""
    origins = np.concatenate([o for o, _, _ in rows])
    vectors = np.concatenate([v for _, v, _ in rows])
    forces = np.concatenate([f for _, _, f in rows])
    colours = force_colours(np.sqrt((forces * forces).sum(axis=1)), full)
    return rr.Arrows3D.columns(origins=origins, vectors=vectors, colors=colours).partition(
        [3] * len(rows))


def scalar_columns(rows: list) -> rr.ComponentColumnList:
    values = np.array(rows, dtype=float)
    return rr.Scalars.columns(scalars=values)


def points_columns(rows: list) -> rr.ComponentColumnList:
    return rr.Points3D.columns(positions=np.concatenate(rows)).partition([3] * len(rows))


def joint_builder(joint) -> Callable[[list], rr.ComponentColumnList]:
    return lambda values: joint.compute_transform_columns(values, clamp=False)


def norm_columns(rows: list) -> rr.ComponentColumnList:
    v = np.array(rows)
    return rr.Scalars.columns(scalars=np.sqrt((v * v).sum(axis=-1)))


def total_norm_columns(rows: list) -> rr.ComponentColumnList:
    totals = [float(np.sqrt((v * v).sum(axis=-1)).sum()) for v in rows]
    return rr.Scalars.columns(scalars=np.array(totals))


def spheres_columns(rows: list) -> rr.ComponentColumnList:
    lengths = [len(centres) for centres, _ in rows]
    centres = np.concatenate([c for c, _ in rows]) if sum(lengths) else np.zeros((0, 3))
    radii = np.concatenate([r for _, r in rows]) if sum(lengths) else np.zeros(0)
    return rr.Ellipsoids3D.columns(
        centers=centres, half_sizes=np.repeat(radii[:, None], 3, axis=1)).partition(lengths)


def transform_columns(rows: list) -> rr.ComponentColumnList:
    poses = np.array(rows)
    return rr.Transform3D.columns(translation=poses[:, :3], quaternion=poses[:, 3:])


def skeleton_points(rows: list) -> rr.ComponentColumnList:
    pts = np.concatenate([p for p, _ in rows])
    valid = np.concatenate([v for _, v in rows]) > 0.5
    colours = np.where(valid[:, None], [250, 210, 160], [120, 120, 120]).astype(np.uint8)
    return rr.Points3D.columns(positions=pts, colors=colours).partition([26] * len(rows))


def skeleton_bones(rows: list) -> rr.ComponentColumnList:
    strips = [p[digit] for p, _ in rows for digit in _DIGITS]
    return rr.LineStrips3D.columns(strips=strips).partition([len(_DIGITS)] * len(rows))


# What does not change from row to row, logged once (static) for each entity drawn with
# the builders above: a row then carries only what moves (about a third of the bytes).
def pair_points_look() -> rr.Points3D:
    return rr.Points3D.from_fields(colors=np.array(_PAIR_COLOURS, dtype=np.uint8), radii=0.008)


def springs_look() -> rr.Arrows3D:
    return rr.Arrows3D.from_fields(radii=0.003)


def spheres_look() -> rr.Ellipsoids3D:
    return rr.Ellipsoids3D.from_fields(colors=[255, 80, 80, 60],
                                       fill_mode="TransparentFillMajorWireframe")


def skeleton_points_look() -> rr.Points3D:
    return rr.Points3D.from_fields(radii=0.006)


def skeleton_bones_look() -> rr.LineStrips3D:
    return rr.LineStrips3D.from_fields(colors=[230, 190, 140], radii=0.003)
